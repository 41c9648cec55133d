"""The reference side of a match: a likelihood field, a k-d tree and normals of a 2-D point set.

:class:`Reference` holds what is built once per reference point set: a likelihood field
``exp(-d^2 / (2 sigma^2))`` of the distance ``d`` (m) to the nearest reference point
(``scipy.ndimage.distance_transform_edt`` on a grid of ``resolution``), a k-d tree and
per-point normals (principal axis of the neighbours) for ICP. Built with ``observed`` points,
it also knows which cells its sensor observed (for ``region="observed"`` scores).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage, spatial

from tslam.errors import TslamError

__all__ = ["MAX_FIELD_CELLS", "Reference", "as_points", "voxel_downsample"]


#: Largest likelihood field :meth:`Reference.build` makes (cells).
MAX_FIELD_CELLS = 4_000_000


def as_points(points, name: str) -> np.ndarray:
    """``points`` as a finite ``(N, 2)`` float array (``(0, 2)`` if empty); ``name`` goes in the
    error message."""
    p = np.asarray(points, dtype=float)
    if p.size == 0:
        return np.zeros((0, 2))
    if p.ndim != 2 or p.shape[1] != 2:
        raise TslamError(f"{name}: expected points of shape (N, 2), got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise TslamError(f"{name}: points must be finite")
    return p


def voxel_downsample(points, cell: float) -> np.ndarray:
    """One point per occupied ``cell`` x ``cell`` square (the mean of its points), in the order
    of the cells' first points; ``(N, 2)`` -> ``(M, 2)``. ``cell <= 0`` returns the input."""
    p = as_points(points, "voxel_downsample")
    if cell <= 0 or len(p) == 0:
        return p
    keys = np.floor(p / cell).astype(np.int64)
    keys -= keys.min(axis=0)
    flat = keys[:, 0] * (int(keys[:, 1].max()) + 1) + keys[:, 1]  # one integer per cell
    _, first, inverse = np.unique(flat, return_index=True, return_inverse=True)
    counts = np.bincount(inverse, minlength=len(first))
    means = np.column_stack([
        np.bincount(inverse, weights=p[:, 0], minlength=len(first)),
        np.bincount(inverse, weights=p[:, 1], minlength=len(first)),
    ]) / counts[:, None]  # fmt: skip
    return means[np.argsort(first, kind="stable")]


@dataclass
class Reference:
    """A reference point set made ready for matching (see the module doc).

    ``field[iy, ix]`` is the likelihood at the centre of cell ``(ix, iy)``, whose lower-left
    corner is ``origin + resolution * (ix, iy)``; ``distance`` the distance (m) from that centre
    to the nearest reference point (up to one cell of discretisation).
    """

    points: np.ndarray  # (M, 2)
    resolution: float
    sigma: float
    origin: np.ndarray
    field: np.ndarray
    distance: np.ndarray
    normals: np.ndarray  # (M, 2) unit; zero where a point has too few neighbours
    tree: spatial.cKDTree = field(repr=False)
    #: cells the reference observed (within ``observed_radius`` of its points or of the
    #: ``observed`` points given to :meth:`build`), or None: no such knowledge
    seen: np.ndarray | None = field(default=None, repr=False)

    @classmethod
    def build(
        cls,
        points,
        resolution: float = 0.01,
        sigma: float = 0.02,
        margin: float = 0.4,
        normal_radius: float = 0.05,
        min_neighbours: int = 3,
        observed=None,
        observed_radius: float = 0.04,
    ) -> Reference:
        """Field over the points' bounding box plus ``margin`` (m) on every side; normals from
        the neighbours within ``normal_radius`` (at least ``min_neighbours`` of them).

        ``observed``: where else the reference's sensor was (e.g. its swept free points); with
        it, ``seen`` marks the cells within ``observed_radius`` of those or of the points: what
        the reference observed, for the ``region="observed"`` score of :func:`correlative_search`
        and :func:`match`."""
        pts = as_points(points, "reference")
        if len(pts) == 0:
            raise TslamError("reference: no points to match against")
        if resolution <= 0 or sigma <= 0:
            raise TslamError("reference: resolution and sigma must be positive")
        lo = pts.min(0) - margin
        shape = np.ceil((pts.max(0) + margin - lo) / resolution).astype(int) + 1
        nx, ny = int(shape[0]), int(shape[1])
        if nx * ny > MAX_FIELD_CELLS:
            raise TslamError(
                f"reference: a {nx} x {ny} field of {resolution} m cells is too large "
                f"(points span {np.ptp(pts, axis=0).round(2).tolist()} m); use coarser cells "
                "or crop the points"
            )
        ix = np.clip(((pts[:, 0] - lo[0]) / resolution).astype(int), 0, nx - 1)
        iy = np.clip(((pts[:, 1] - lo[1]) / resolution).astype(int), 0, ny - 1)
        empty = np.ones((ny, nx), dtype=bool)
        empty[iy, ix] = False
        dist = ndimage.distance_transform_edt(empty) * resolution
        lik = np.exp(-0.5 * (dist / sigma) ** 2)
        tree = spatial.cKDTree(pts)
        normals = _normals(pts, tree, normal_radius, min_neighbours)
        seen = None
        if observed is not None:
            both = np.concatenate([pts, as_points(observed, "observed")])
            jx = np.floor((both[:, 0] - lo[0]) / resolution).astype(int)
            jy = np.floor((both[:, 1] - lo[1]) / resolution).astype(int)
            ok = (jx >= 0) & (jx < nx) & (jy >= 0) & (jy < ny)
            unseen = np.ones((ny, nx), dtype=bool)
            unseen[jy[ok], jx[ok]] = False
            seen = ndimage.distance_transform_edt(unseen) * resolution <= observed_radius
        return cls(pts, float(resolution), float(sigma), lo, lik, dist, normals, tree, seen)

    @property
    def shape(self) -> tuple[int, int]:
        return self.field.shape

    def cells(self, points) -> tuple[np.ndarray, np.ndarray]:
        """Integer cell indices ``(ix, iy)`` of points (may fall outside the grid)."""
        p = np.asarray(points, dtype=float)
        u = np.floor((p - self.origin) / self.resolution).astype(np.int64)
        return u[..., 0], u[..., 1]

    def _lookup(self, grid: np.ndarray, points, outside: float) -> np.ndarray:
        ix, iy = self.cells(points)
        ny, nx = grid.shape
        ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        out = np.full(ix.shape, outside)
        out[ok] = grid[iy[ok], ix[ok]]
        return out

    def likelihood(self, points) -> np.ndarray:
        """Field values at points (0 outside the grid)."""
        return self._lookup(self.field, points, 0.0)

    def observed(self, points) -> np.ndarray:
        """True where points fall in what the reference observed (all True without ``seen``;
        False off the grid with it)."""
        if self.seen is None:
            return np.ones(len(as_points(points, "points")), dtype=bool)
        return self._lookup(self.seen, points, 0.0).astype(bool)

    def distance_to(self, points) -> np.ndarray:
        """Distance (m) from points to the nearest reference point (exact, k-d tree)."""
        p = as_points(points, "distance_to")
        if len(p) == 0:
            return np.zeros(0)
        d, _ = self.tree.query(p)
        return d


def _normals(pts, tree, radius, min_neighbours, k=8) -> np.ndarray:
    """Unit normals (minor principal axis of the ``k`` nearest points within ``radius``);
    zero where fewer than ``min_neighbours`` are that close or no direction dominates."""
    k = min(k, len(pts))
    d, idx = tree.query(pts, k=k)
    d, idx = d.reshape(len(pts), k), idx.reshape(len(pts), k)
    near = d <= radius
    count = near.sum(1)
    w = near.astype(float)
    nb = pts[np.minimum(idx, len(pts) - 1)]  # (N, k, 2)
    mean = (w[..., None] * nb).sum(1) / np.maximum(count, 1)[:, None]
    q = (nb - mean[:, None, :]) * w[..., None]
    cov = np.einsum("nka,nkb->nab", q, q)
    evals, evecs = np.linalg.eigh(cov)
    ok = (count >= min_neighbours) & (evals[:, 1] > 0) & (evals[:, 0] <= 0.25 * evals[:, 1])
    normals = np.where(ok[:, None], evecs[:, :, 0], 0.0)
    return normals
