"""2-D scan matching: a likelihood field, a correlative search over (x, y, theta) and ICP.

Everything here is plain numpy/scipy over 2-D point sets (tens to thousands of points): whisker
submaps (contacts of a window of whisks) and laser scans alike.

- :class:`Reference` holds what is built once per reference point set: a likelihood field
  ``exp(-d^2 / (2 sigma^2))`` of the distance ``d`` (m) to the nearest reference point
  (``scipy.ndimage.distance_transform_edt`` on a grid of ``resolution``), a k-d tree and
  per-point normals (principal axis of the neighbours) for ICP.
- :func:`correlative_search` scores candidate poses by the mean field value under the moved
  source points (Olson, ICRA 2009) on a regular grid of x, y (one cell) and theta (about one
  cell of motion at the farthest point), minus ``free_weight`` times the mean under the moved
  free-space points where given. It is exact over that grid, found by branch and bound
  (after Olson 2009 and Hess et al. 2016): per angle, blocks of ``2^l`` x ``2^l`` shifts are
  bounded from above by the score on the field's maximum over the block (for the free points,
  its minimum); blocks are split depth first until no unexplored bound beats both the best
  score and the best *distinct* peak, one at least ``distinct_xy`` m or ``distinct_theta`` rad
  from the best. The branch and bound and the sampled information run as numba kernels.
  ``region="observed"`` (a :class:`Reference` built with ``observed`` points) scores only the
  source points inside what the reference observed, so a source that reaches past the
  reference is not pulled into it (``benchmarks/bench_match_bias.py``).
- :func:`icp` refines a pose: point-to-line (normals of the reference) Gauss-Newton with Huber
  weights, or point-to-point (closed-form :func:`tslam.geometry.align_2d` per iteration).
  ``icp_open3d`` runs open3d's ``registration_icp`` on the same points with z = 0, for
  comparison (``benchmarks/bench_scan_matching.py``).
- :func:`match` is search then ICP; its :class:`MatchResult` carries the pose, the score,
  the overlap (fraction of source points within ``overlap_distance`` of the reference), the
  ambiguity (second distinct peak's score over the best's: near 1 for a featureless wall, where
  sliding along it changes nothing), and an information matrix from the point-to-line
  Hessian, ``H = sum_i J_i^T J_i / point_sigma^2`` (rank-deficient along a featureless
  direction), regularised by ``max_sigma``, with covariance ``inv(H) + diag(min_sigma^2)``.

A pose ``(x, y, theta)`` here maps source points into the reference frame:
``q = R(theta) p + (x, y)``, i.e. it is the pose of the source frame in the reference frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numba
import numpy as np
from scipy import ndimage, spatial

from tslam import geometry
from tslam.errors import TslamError

__all__ = [
    "MatchResult",
    "Reference",
    "SearchResult",
    "correlative_search",
    "icp",
    "icp_open3d",
    "match",
    "voxel_downsample",
]


#: Largest likelihood field :meth:`Reference.build` makes (cells).
MAX_FIELD_CELLS = 4_000_000


def _points(points, name: str) -> np.ndarray:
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
    p = _points(points, "voxel_downsample")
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
        pts = _points(points, "reference")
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
            both = np.concatenate([pts, _points(observed, "observed")])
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
            return np.ones(len(_points(points, "points")), dtype=bool)
        return self._lookup(self.seen, points, 0.0).astype(bool)

    def distance_to(self, points) -> np.ndarray:
        """Distance (m) from points to the nearest reference point (exact, k-d tree)."""
        p = _points(points, "distance_to")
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


@dataclass(frozen=True)
class SearchResult:
    """The best pose of a correlative search and its distinct runner-up."""

    pose: np.ndarray  # (3,) best grid pose
    score: float
    second_pose: np.ndarray  # (3,) best pose at least distinct_* away (nan if none)
    second_score: float
    n_evaluated: int  # fine poses scored
    n_total: int  # fine poses in the search grid


def _score(values_contacts: np.ndarray, values_free: np.ndarray | None, free_weight: float):
    s = values_contacts.mean(-1)
    if values_free is not None and values_free.shape[-1]:
        s = s - free_weight * values_free.mean(-1)
    return s


def correlative_search(
    ref: Reference,
    points,
    initial=(0.0, 0.0, 0.0),
    search_xy: float = 0.2,
    search_theta: float = 0.3,
    theta_step: float | None = None,
    free_points=None,
    free_weight: float = 0.5,
    levels: int = 4,
    distinct_xy: float = 0.05,
    distinct_theta: float = 0.1,
    runner_up: bool = True,
    region: str = "all",
    min_observed: float = 0.5,
) -> SearchResult:
    """Exact grid search of ``initial (+/-) (search_xy, search_xy, search_theta)``.

    ``region="observed"`` (a reference with ``seen``): the contacts' term is the mean field over
    the contacts that fall in what the reference observed, and a pose where fewer than
    ``min_observed`` of them do is not a candidate; so reaching past the reference's extent is
    neither rewarded nor punished (with ``"all"``, the mean over all contacts, which read 0
    there, pulls a partly overlapping source into the reference). Its block bound is the
    bound of the sum over the fewest contacts a block's poses can have inside.

    Translations step by one cell around ``initial[:2]``; angles by ``theta_step`` (default:
    one cell of motion at the farthest source point). Branch and bound over square blocks of
    ``2^level`` x ``2^level`` shifts (``levels`` levels above single cells), per angle: a
    block's bound is the score with the field replaced by its maximum over the block (for
    free points, its minimum), never below the score of any shift in it. See the module doc
    for the score and the distinct runner-up (``runner_up=False``: the best only, which
    prunes far more; the runner-up reported is then the best distinct pose among those that
    happened to be scored).
    """
    pts = _points(points, "source")
    if len(pts) == 0:
        raise TslamError("correlative_search: no source points")
    free = None if free_points is None else _points(free_points, "free points")
    if free is not None and len(free) == 0:
        free = None
    x0, y0, th0 = np.asarray(initial, dtype=float).reshape(3)
    res = ref.resolution
    if theta_step is None:
        reach = max(float(np.max(np.linalg.norm(pts, axis=1))), res)
        theta_step = res / reach
    n_th = int(np.floor(search_theta / theta_step))
    thetas = th0 + theta_step * np.arange(-n_th, n_th + 1)
    n_xy = int(np.ceil(search_xy / res))
    n_shift = 2 * n_xy + 1  # shifts -n_xy .. n_xy, stored as offsets 0 .. n_shift - 1
    top = max(0, int(levels))
    size = 1 << top
    n_blocks = int(np.ceil(n_shift / size))
    width = n_blocks * size

    # Pad so that every shift indexes inside; outside the reference reads 0.
    ny, nx = ref.shape
    pad = width + 2
    fine = np.zeros((ny + 2 * pad + size, nx + 2 * pad + size))
    fine[pad : pad + ny, pad : pad + nx] = ref.field
    # upper[l][iy, ix] = max (lower: min) of fine over [iy, iy + 2^l) x [ix, ix + 2^l)
    inside = np.zeros((0, 1, 1))
    if region == "observed":
        if ref.seen is None:
            raise TslamError("correlative_search: region='observed' needs a reference with seen")
        fine_seen = np.zeros_like(fine)
        fine_seen[pad : pad + ny, pad : pad + nx] = ref.seen
        inside = _pyramid(fine_seen, top, False)  # fewest observed cells under a block
        lower = _pyramid(fine, top, False) if free is not None else fine[None]
        fine = fine * fine_seen  # contacts read the field only where the reference observed
        upper = _pyramid(fine, top, True)
    elif region == "all":
        upper = _pyramid(fine, top, True)
        lower = _pyramid(fine, top, False) if free is not None else upper[:1]
    else:
        raise TslamError(f"correlative_search: unknown region {region!r}: use all or observed")
    hi_y, hi_x = fine.shape[0] - 1, fine.shape[1] - 1
    rot = geometry.rotation_matrix(thetas)  # (T, 2, 2)

    def base_cells(p):
        q = np.einsum("tab,nb->tna", rot, p) + np.array([x0, y0])
        u = np.floor((q - ref.origin) / res).astype(np.int64) + pad - n_xy
        return np.clip(u[..., 0], 0, hi_x - width), np.clip(u[..., 1], 0, hi_y - width)

    bx, by = base_cells(pts)  # (T, P): cell of each point at offset (0, 0)
    if free is not None:
        fx, fy = base_cells(free)
    else:
        fx = fy = np.zeros((len(thetas), 0), dtype=np.int64)
    n_min = max(1.0, float(min_observed) * len(pts))
    leaf_score, leaf_t, leaf_x, leaf_y, n_eval = _branch_and_bound(
        upper, lower, inside, n_min, bx, by, fx, fy, float(free_weight), n_shift, n_blocks, top,
        bool(runner_up), n_xy, res, thetas, float(distinct_xy), float(distinct_theta),
    )  # fmt: skip
    scores = leaf_score[:n_eval]
    all_poses = np.column_stack([
        x0 + (leaf_x[:n_eval] - n_xy) * res, y0 + (leaf_y[:n_eval] - n_xy) * res,
        thetas[leaf_t[:n_eval]],
    ])  # fmt: skip
    k = int(np.argmax(scores))
    best_score, best_pose = float(scores[k]), all_poses[k].copy()
    i2 = _runner_up(scores, all_poses, k, distinct_xy, distinct_theta)
    if i2 is not None:
        second_score, second_pose = float(scores[i2]), all_poses[i2].copy()
    else:
        second_score, second_pose = -np.inf, np.full(3, np.nan)
    best_pose[2] = geometry.wrap_angle(best_pose[2])
    return SearchResult(
        best_pose, best_score, second_pose, second_score, int(n_eval), len(thetas) * n_shift**2
    )


@numba.njit(cache=True)
def _pyramid(fine, top, take_max):
    """``(top + 1, H, W)``: level ``l`` holds the max (or min) of ``fine`` over the
    ``2^l x 2^l`` block starting at each cell (cells past the edge read 0), by doubling."""
    h_, w_ = fine.shape
    out = np.zeros((top + 1, h_, w_))
    out[0] = fine
    for level in range(1, top + 1):
        h = 1 << (level - 1)
        prev = out[level - 1]
        cur = out[level]
        for iy in range(h_):
            for ix in range(w_):
                v = prev[iy, ix]
                for dy, dx in ((0, h), (h, 0), (h, h)):
                    y, x = iy + dy, ix + dx
                    u = prev[y, x] if (y < h_ and x < w_) else 0.0
                    if take_max:
                        v = max(v, u)
                    else:
                        v = min(v, u)
                cur[iy, ix] = v
    return out


@numba.njit(cache=True, inline="always")
def _block_score(upper, lower, inside, n_min, level, bx, by, fx, fy, t, ox, oy, free_weight):
    """Score (level 0) or bound (level > 0) of the block at shift ``(ox, oy)``, angle ``t``.
    With ``inside`` (region="observed"): the contacts' sum over at least ``n_min`` observed
    contacts (a pose with fewer scores -inf; a block's bound divides by its fewest, at least
    ``n_min``)."""
    acc = 0.0
    for p in range(bx.shape[1]):
        acc += upper[level, by[t, p] + oy, bx[t, p] + ox]
    if inside.shape[0]:
        n_in = 0.0
        for p in range(bx.shape[1]):
            n_in += inside[level, by[t, p] + oy, bx[t, p] + ox]
        if level == 0 and n_in < n_min:
            return -np.inf
        v = acc / max(n_in, n_min)
    else:
        v = acc / bx.shape[1]
    if fx.shape[1]:
        acc = 0.0
        for p in range(fx.shape[1]):
            acc += lower[level, fy[t, p] + oy, fx[t, p] + ox]
        v -= free_weight * acc / fx.shape[1]
    return v


@numba.njit(cache=True, inline="always")
def _is_distinct(t, ox, oy, bt, box, boy, n_xy, res, thetas, dxy, dth):
    dx = (ox - box) * res
    dy = (oy - boy) * res
    d = thetas[t] - thetas[bt]
    d = (d + np.pi) % (2.0 * np.pi) - np.pi
    return math.hypot(dx, dy) >= dxy or abs(d) >= dth


@numba.njit(cache=True)
def _branch_and_bound(
    upper, lower, inside, n_min, bx, by, fx, fy, free_weight, n_shift, n_blocks, top, runner_up, n_xy, res,
    thetas, dxy, dth,
):  # fmt: skip
    """Depth-first branch and bound over blocks (best child first). Returns every scored
    shift ``(scores, t, ox, oy, n)``; a block is split only while its bound beats the best
    score (``runner_up``: the smaller of the best and the best distinct score so far)."""
    n_t = bx.shape[0]
    cap = n_t * n_shift * n_shift
    leaf_s = np.empty(cap)
    leaf_t = np.empty(cap, dtype=np.int64)
    leaf_x = np.empty(cap, dtype=np.int64)
    leaf_y = np.empty(cap, dtype=np.int64)
    n_eval = 0
    size = 1 << top
    n_roots = n_t * n_blocks * n_blocks
    root_b = np.empty(n_roots)
    root_k = np.empty((n_roots, 3), dtype=np.int64)
    r = 0
    for t in range(n_t):
        for by_ in range(n_blocks):
            for bx_ in range(n_blocks):
                oy, ox = by_ * size, bx_ * size
                root_b[r] = _block_score(
                    upper, lower, inside, n_min, top, bx, by, fx, fy, t, ox, oy, free_weight
                )
                root_k[r, 0], root_k[r, 1], root_k[r, 2] = t, ox, oy
                r += 1
    if top == 0:
        for i in range(n_roots):
            leaf_s[i] = root_b[i]
            leaf_t[i], leaf_x[i], leaf_y[i] = root_k[i, 0], root_k[i, 1], root_k[i, 2]
        return leaf_s, leaf_t, leaf_x, leaf_y, n_roots
    stack_cap = n_roots + 4 * (top + 2)
    st_l = np.empty(stack_cap, dtype=np.int64)
    st_k = np.empty((stack_cap, 3), dtype=np.int64)
    st_b = np.empty(stack_cap)
    sp = 0
    for i in np.argsort(root_b, kind="mergesort"):  # ascending: the best root is popped first
        st_l[sp], st_b[sp] = top, root_b[i]
        st_k[sp, 0], st_k[sp, 1], st_k[sp, 2] = root_k[i, 0], root_k[i, 1], root_k[i, 2]
        sp += 1
    best, second = -np.inf, -np.inf
    bt = bxo = byo = -1
    kid_b = np.empty(4)
    kid_k = np.empty((4, 3), dtype=np.int64)
    while sp > 0:
        sp -= 1
        level, b = st_l[sp], st_b[sp]
        t, ox, oy = st_k[sp, 0], st_k[sp, 1], st_k[sp, 2]
        threshold = min(best, second) if runner_up else best
        if not b > threshold:
            continue
        half = 1 << (level - 1)
        n_kids = 0
        for dx in (0, half):
            for dy in (0, half):
                kx, ky = ox + dx, oy + dy
                if kx < n_shift and ky < n_shift:
                    kid_b[n_kids] = _block_score(
                        upper, lower, inside, n_min, level - 1, bx, by, fx, fy, t, kx, ky,
                        free_weight,
                    )  # fmt: skip
                    kid_k[n_kids, 0], kid_k[n_kids, 1], kid_k[n_kids, 2] = t, kx, ky
                    n_kids += 1
        if level - 1 == 0:
            for j in range(n_kids):
                v = kid_b[j]
                kt, kx, ky = kid_k[j, 0], kid_k[j, 1], kid_k[j, 2]
                leaf_s[n_eval], leaf_t[n_eval], leaf_x[n_eval], leaf_y[n_eval] = v, kt, kx, ky
                n_eval += 1
                if v > best:
                    best, bt, bxo, byo = v, kt, kx, ky
                    if runner_up:
                        second = -np.inf
                        for q in range(n_eval):
                            if leaf_s[q] > second and _is_distinct(
                                leaf_t[q], leaf_x[q], leaf_y[q], bt, bxo, byo, n_xy, res,
                                thetas, dxy, dth,
                            ):  # fmt: skip
                                second = leaf_s[q]
                elif (
                    runner_up
                    and v > second
                    and _is_distinct(kt, kx, ky, bt, bxo, byo, n_xy, res, thetas, dxy, dth)
                ):
                    second = v
            continue
        threshold = min(best, second) if runner_up else best
        order = np.argsort(kid_b[:n_kids], kind="mergesort")  # ascending: best on top
        for j in order:
            if kid_b[j] > threshold:
                st_l[sp], st_b[sp] = level - 1, kid_b[j]
                st_k[sp, 0], st_k[sp, 1], st_k[sp, 2] = kid_k[j, 0], kid_k[j, 1], kid_k[j, 2]
                sp += 1
    return leaf_s, leaf_t, leaf_x, leaf_y, n_eval


def _distinct_mask(poses, best, dxy, dth) -> np.ndarray:
    d = np.hypot(poses[:, 0] - best[0], poses[:, 1] - best[1])
    return (d >= dxy) | (np.abs(geometry.wrap_angle(poses[:, 2] - best[2])) >= dth)


def _runner_up(scores, poses, best: int, dxy, dth) -> int | None:
    """Index of the best score among the poses distinct from ``poses[best]``, or None."""
    far = _distinct_mask(poses, poses[best], dxy, dth)
    if not far.any():
        return None
    return int(np.flatnonzero(far)[int(np.argmax(scores[far]))])


@dataclass(frozen=True)
class IcpResult:
    pose: np.ndarray  # (3,)
    iterations: int
    converged: bool
    rms: float  # m, of the inlier residuals at the result
    n_inliers: int
    hessian: np.ndarray  # (3, 3) sum of J^T J over inliers (point-to-line), per m^2 of sigma


def icp(
    ref: Reference,
    points,
    initial=(0.0, 0.0, 0.0),
    method: str = "point-to-line",
    max_distance: float = 0.05,
    max_iterations: int = 30,
    tolerance: float = 1e-5,
    huber: float = 0.01,
) -> IcpResult:
    """Refine ``initial`` (source frame in the reference frame) by ICP.

    Correspondences: nearest reference point within ``max_distance`` (m). ``point-to-line``:
    residual ``n . (R p + t - q)`` where the reference point has a normal, ``R p + t - q``
    otherwise; Gauss-Newton steps with Huber weights (``huber`` m). ``point-to-point``: the
    closed-form rigid alignment of the correspondences each iteration. Stops when a step moves
    less than ``tolerance`` (m, rad).
    """
    pts = _points(points, "source")
    pose = np.asarray(initial, dtype=float).reshape(3).copy()
    if method not in ("point-to-line", "point-to-point"):
        raise TslamError(f"unknown ICP method {method!r}: use point-to-line or point-to-point")
    converged = False
    iterations = 0
    for iterations in range(1, max_iterations + 1):  # noqa: B007 (reported after the loop)
        q, nrm, ok, p_ok = _correspond(ref, pts, pose, max_distance)
        if ok.sum() < 3:
            break
        if method == "point-to-point":
            h = geometry.align_2d(geometry.transform_points(pose, p_ok), q)
            new = geometry.compose(h, pose)
            step = np.abs(np.r_[new[:2] - pose[:2], geometry.wrap_angle(new[2] - pose[2])])
            pose = new
        else:
            r, jac = _residuals(pose, p_ok, q, nrm)
            w = _huber_weights(r, huber)
            a = jac.T @ (w[:, None] * jac)
            b = jac.T @ (w * r)
            try:
                delta = -np.linalg.solve(a + 1e-9 * np.eye(3), b)
            except np.linalg.LinAlgError:
                break
            pose = pose + delta
            pose[2] = geometry.wrap_angle(pose[2])
            step = np.abs(delta)
        if step[:2].max() < tolerance and step[2] < tolerance:
            converged = True
            break
    q, nrm, ok, p_ok = _correspond(ref, pts, pose, max_distance)
    if ok.sum() >= 1:
        r, jac = _residuals(pose, p_ok, q, nrm)
        rms = float(np.sqrt(np.mean(r**2)))
        hess = jac.T @ jac
    else:
        rms, hess = float("inf"), np.zeros((3, 3))
    return IcpResult(pose, iterations, converged, rms, int(ok.sum()), hess)


def _correspond(ref, pts, pose, max_distance):
    moved = geometry.transform_points(pose, pts)
    d, j = ref.tree.query(moved, distance_upper_bound=max_distance)
    ok = np.isfinite(d)
    return ref.points[j[ok]], ref.normals[j[ok]], ok, pts[ok]


def _residuals(pose, p, q, nrm):
    """Stacked residuals and Jacobians w.r.t. (x, y, theta): one row per point with a normal
    (point-to-line), two rows per point without (point-to-point)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    rp = np.stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]], -1)
    e = rp + pose[:2] - q
    drp = np.stack([-rp[:, 1], rp[:, 0]], -1)  # d(R p)/d theta
    has = np.any(nrm != 0, axis=1)
    n = nrm[has]
    r_line = np.sum(n * e[has], axis=1)
    j_line = np.column_stack([n[:, 0], n[:, 1], np.sum(n * drp[has], axis=1)])
    e_pt, d_pt = e[~has], drp[~has]
    m = len(e_pt)
    r_pt = e_pt.reshape(-1)
    j_pt = np.zeros((2 * m, 3))
    j_pt[0::2, 0] = 1.0
    j_pt[1::2, 1] = 1.0
    j_pt[0::2, 2] = d_pt[:, 0]
    j_pt[1::2, 2] = d_pt[:, 1]
    return np.concatenate([r_line, r_pt]), np.vstack([j_line, j_pt])


def _huber_weights(r, k):
    a = np.abs(r)
    return np.where(a <= k, 1.0, k / np.maximum(a, 1e-12))


def icp_open3d(
    ref: Reference,
    points,
    initial=(0.0, 0.0, 0.0),
    method: str = "point-to-point",
    max_distance: float = 0.05,
    max_iterations: int = 30,
) -> IcpResult:
    """open3d's ``registration_icp`` on the points with z = 0 (for comparison only).

    ``point-to-plane`` uses the reference's 2-D normals with z = 0 (points without one get
    ``(0, 0, 1)``, which constrains nothing in the plane). The 4 x 4 result is projected back
    to ``(x, y, theta)``.
    """
    import open3d as o3d

    reg = o3d.pipelines.registration

    def cloud(p, normals=None):
        pc = o3d.geometry.PointCloud()
        pc.points = o3d.utility.Vector3dVector(np.column_stack([p, np.zeros(len(p))]))
        if normals is not None:
            n3 = np.column_stack([normals, np.zeros(len(normals))])
            n3[~np.any(normals != 0, axis=1)] = (0.0, 0.0, 1.0)
            pc.normals = o3d.utility.Vector3dVector(n3)
        return pc

    pts = _points(points, "source")
    x, y, th = np.asarray(initial, dtype=float).reshape(3)
    init = np.eye(4)
    init[:2, :2] = geometry.rotation_matrix(th)
    init[:2, 3] = (x, y)
    if method == "point-to-plane":
        est = reg.TransformationEstimationPointToPlane()
        target = cloud(ref.points, ref.normals)
    elif method == "point-to-point":
        est = reg.TransformationEstimationPointToPoint()
        target = cloud(ref.points)
    else:
        raise TslamError(f"unknown open3d ICP method {method!r}")
    crit = reg.ICPConvergenceCriteria(max_iteration=int(max_iterations))
    out = reg.registration_icp(cloud(pts), target, max_distance, init, est, crit)
    t = np.asarray(out.transformation)
    pose = np.array([t[0, 3], t[1, 3], np.arctan2(t[1, 0], t[0, 0])])
    return IcpResult(
        pose,
        max_iterations,
        True,
        float(out.inlier_rmse),
        len(out.correspondence_set),
        np.zeros((3, 3)),
    )


@dataclass(frozen=True)
class MatchResult:
    """The outcome of :func:`match` (see the module doc)."""

    pose: np.ndarray  # (3,) source frame in the reference frame
    score: float  # correlative score at the refined pose, in [-free_weight, 1]
    overlap: float  # fraction of source points within overlap_distance of the reference
    ambiguity: float  # second distinct peak / best peak (scores), 0 if none
    information: np.ndarray  # (3, 3)
    covariance: np.ndarray  # (3, 3)
    search_pose: np.ndarray  # (3,) the correlative search's best grid pose
    search_score: float
    second_pose: np.ndarray  # (3,)
    icp_rms: float
    icp_iterations: int
    n_points: int
    n_evaluated: int
    #: fraction of the source's contacts inside what the reference observed (1 without ``seen``)
    observed_fraction: float = 1.0

    @property
    def sigmas(self) -> np.ndarray:
        return np.sqrt(np.diag(self.covariance))


def _verify(ref, pts, free, pose, free_weight, overlap_distance, region):
    """``(score, overlap, observed_fraction)`` at ``pose``; with ``region="observed"`` the
    contacts' part of the score and the overlap are of the contacts inside what the reference
    observed (the score is -inf if none is)."""
    moved = geometry.transform_points(pose, pts)
    inside = ref.observed(moved)
    vf = None
    if free is not None and len(free):
        vf = ref.likelihood(geometry.transform_points(pose, free))
    if region == "observed":
        if not inside.any():
            return -np.inf, 0.0, 0.0
        moved = moved[inside]
    score = float(_score(ref.likelihood(moved), vf, free_weight))
    overlap = float(np.mean(ref.distance_to(moved) <= overlap_distance))
    return score, overlap, float(inside.mean())


def match(
    ref: Reference,
    points,
    initial=(0.0, 0.0, 0.0),
    *,
    search_xy: float = 0.2,
    search_theta: float = 0.3,
    theta_step: float | None = None,
    free_points=None,
    free_weight: float = 0.5,
    levels: int = 4,
    distinct_xy: float = 0.05,
    distinct_theta: float = 0.1,
    icp_method: str = "point-to-line",
    icp_max_distance: float = 0.04,
    icp_iterations: int = 20,
    overlap_distance: float = 0.02,
    point_sigma: float = 0.02,
    min_sigma=(0.005, 0.005, 0.005),
    max_sigma=(1.0, 1.0, 1.0),
    independent_points: float | None = None,
    covariance: str = "hessian",
    sample_step: int = 2,
    min_search_score: float | None = None,
    region: str = "all",
    min_observed: float = 0.5,
) -> MatchResult:
    """Correlative search around ``initial``, then ICP from its best pose (``icp_method``:
    ``point-to-line``, ``point-to-point``, ``open3d-point-to-point``, ``open3d-point-to-plane``;
    ``"none"`` skips ICP); information from the point-to-line Hessian (module doc).

    ``min_search_score``: if the search's best score is below it, the match stops there (no
    ICP, no information: ``information`` zero, ``covariance`` infinite, ``ambiguity`` NaN,
    ``score`` and ``overlap`` at the search's pose) - early rejection of a hopeless pair.
    ``region="observed"`` (a reference built with ``observed``): search, information, score and
    overlap count only the contacts inside what the reference observed, at least
    ``min_observed`` of them (see :func:`correlative_search`)."""
    pts = _points(points, "source")
    found = correlative_search(
        ref,
        pts,
        initial,
        search_xy,
        search_theta,
        theta_step,
        free_points,
        free_weight,
        levels,
        distinct_xy,
        distinct_theta,
        runner_up=covariance != "sampled",
        region=region,
        min_observed=min_observed,
    )
    pose, rms, iters = found.pose, float("nan"), 0
    if min_search_score is not None and found.score < min_search_score:
        pose = np.asarray(found.pose, dtype=float).copy()
        free = None if free_points is None else _points(free_points, "free points")
        score, overlap, fraction = _verify(
            ref, pts, free, pose, free_weight, overlap_distance, region
        )
        return MatchResult(
            pose=pose,
            score=score,
            overlap=overlap,
            ambiguity=float("nan"),
            information=np.zeros((3, 3)),
            covariance=np.diag(np.full(3, np.inf)),
            search_pose=found.pose,
            search_score=found.score,
            second_pose=np.full(3, np.nan),
            icp_rms=float("nan"),
            icp_iterations=0,
            n_points=len(pts),
            n_evaluated=found.n_evaluated,
            observed_fraction=fraction,
        )
    if icp_method.startswith("open3d-"):
        refined = icp_open3d(
            ref, pts, found.pose, icp_method.removeprefix("open3d-"), icp_max_distance,
            icp_iterations,
        )  # fmt: skip
    elif icp_method != "none":
        refined = icp(ref, pts, found.pose, icp_method, icp_max_distance, icp_iterations)
    if icp_method != "none":
        # ICP must not leave the search's basin: keep the grid pose if it wanders off.
        moved = np.hypot(*(refined.pose[:2] - found.pose[:2]))
        turned = abs(geometry.wrap_angle(refined.pose[2] - found.pose[2]))
        if moved <= 2 * ref.resolution + ref.sigma and turned <= 2 * distinct_theta:
            pose, rms, iters = refined.pose, refined.rms, refined.iterations
    pose = np.asarray(pose, dtype=float).copy()
    pose[2] = geometry.wrap_angle(pose[2])
    free = None if free_points is None else _points(free_points, "free points")
    score, overlap, fraction = _verify(ref, pts, free, pose, free_weight, overlap_distance, region)
    second_pose = found.second_pose
    if covariance == "sampled":
        theta_res = theta_step or ref.resolution / max(np.max(np.linalg.norm(pts, axis=1)), 1e-3)
        info, cov, grid_poses, grid_scores = sampled_information(
            ref, pts, initial, pose, search_xy, search_theta, theta_res * sample_step,
            ref.resolution * sample_step, independent_points or len(pts), min_sigma, max_sigma,
            region, min_observed,
        )  # fmt: skip
        ambiguity, second_pose = _grid_ambiguity(
            grid_poses, grid_scores, distinct_xy, distinct_theta
        )
    elif covariance == "hessian":
        best = max(found.score, 1e-12)
        ambiguity = (
            float(max(found.second_score, 0.0) / best) if np.isfinite(found.second_score) else 0.0
        )
        info, cov = match_information(
            ref, pts, pose, icp_max_distance, point_sigma, min_sigma, max_sigma, independent_points
        )
    else:
        raise TslamError(f"unknown covariance {covariance!r}: use hessian or sampled")
    return MatchResult(
        pose=pose,
        score=score,
        overlap=overlap,
        ambiguity=ambiguity,
        information=info,
        covariance=cov,
        search_pose=found.pose,
        search_score=found.score,
        second_pose=second_pose,
        icp_rms=rms,
        icp_iterations=iters,
        n_points=len(pts),
        n_evaluated=found.n_evaluated,
        observed_fraction=fraction,
    )


def match_information(
    ref, pts, pose, max_distance, point_sigma, min_sigma, max_sigma, independent_points=None
):
    """``(information, covariance)`` of a match at ``pose`` (module doc).

    Only point-to-line rows count (points at a reference point without a normal constrain no
    direction reliably); with none, point-to-point rows. Points of a submap are not
    independent (one surface, one odometry error), so the Hessian is scaled to
    ``independent_points`` rows where given.
    """
    q, nrm, ok, p_ok = _correspond(ref, pts, pose, max_distance)
    h = np.zeros((3, 3))
    if ok.sum():
        has = np.any(nrm != 0, axis=1)
        if has.sum() >= 3:
            p_ok, q, nrm = p_ok[has], q[has], nrm[has]
        _, jac = _residuals(pose, p_ok, q, nrm)
        h = jac.T @ jac / point_sigma**2
        if independent_points is not None and len(jac) > independent_points:
            h *= independent_points / len(jac)
    h = h + np.diag(1.0 / np.asarray(max_sigma, dtype=float) ** 2)
    cov = np.linalg.inv(h) + np.diag(np.asarray(min_sigma, dtype=float) ** 2)
    cov = 0.5 * (cov + cov.T)
    return np.linalg.inv(cov), cov


def sampled_information(
    ref, pts, initial, pose, search_xy, search_theta, theta_step, xy_step, n_independent,
    min_sigma, max_sigma, region="all", min_observed=0.5,
):  # fmt: skip
    """``(information, covariance)`` from the score over the whole search window (after Olson
    2009): poses on a grid of ``xy_step`` and ``theta_step`` weighted by the likelihood
    ``exp(n_independent * (mean_p log F_p - best))`` (``F`` the field, floored at 3 sigma),
    their covariance about ``pose``. A featureless direction (a wall, along which the match
    slides, turning with its curvature) stays as wide as the window allows, with its coupling
    of turn and slide; ``max_sigma`` bounds it, ``min_sigma`` is added. ``region="observed"``:
    means over the contacts inside what the reference observed; a pose with fewer than
    ``min_observed`` of them inside gets no weight."""
    x0, y0, th0 = np.asarray(initial, dtype=float).reshape(3)
    gx = np.arange(-search_xy, search_xy + 1e-12, xy_step)
    gt = np.arange(-search_theta, search_theta + 1e-12, theta_step)
    th = th0 + gt
    rot = geometry.rotation_matrix(th)
    q = np.einsum("tab,nb->tna", rot, pts)  # (T, P, 2)
    xs, ys = x0 + gx, y0 + gx
    log_field = np.log(np.maximum(ref.field, np.exp(-4.5)))
    seen = np.ones((1, 1), dtype=bool)  # unused unless region="observed"
    if region == "observed":
        if ref.seen is None:
            raise TslamError("sampled_information: region='observed' needs a reference with seen")
        seen = ref.seen
    ell, lik_mean = _window_scores(
        ref.field, log_field, float(ref.origin[0]), float(ref.origin[1]), float(ref.resolution),
        np.ascontiguousarray(q[..., 0]), np.ascontiguousarray(q[..., 1]), xs, ys,
        float(n_independent), -4.5, seen, region == "observed",
        max(1.0, float(min_observed) * len(pts)),
    )  # fmt: skip
    if not np.isfinite(ell).any():  # no pose sees enough of the reference: uniform weights
        ell = np.zeros_like(ell)
    w = np.exp(ell - ell.max())
    w /= w.sum()
    d = np.stack(
        np.broadcast_arrays(
            (xs[None, None, :] - pose[0]),
            (ys[None, :, None] - pose[1]),
            geometry.wrap_angle(th[:, None, None] - pose[2]),
        ),
        -1,
    ).reshape(-1, 3)
    cov = np.einsum("n,na,nb->ab", w.reshape(-1), d, d)
    cov = cov + np.diag(np.asarray(min_sigma, dtype=float) ** 2)
    cap = np.asarray(max_sigma, dtype=float) ** 2
    cov = np.linalg.inv(np.linalg.inv(cov) + np.diag(1.0 / cap))
    cov = 0.5 * (cov + cov.T)
    return np.linalg.inv(cov), cov, d + pose, lik_mean.reshape(-1)


@numba.njit(cache=True)
def _window_scores(
    field, log_field, x0, y0, res, qx, qy, xs, ys, n_independent, log_floor, seen, observed, n_min
):  # fmt: skip
    """For every angle ``t`` (rotated points ``qx[t], qy[t]``) and shift ``(xs[i], ys[j])``:
    ``n_independent`` times the mean of ``log_field`` (the log of the field floored at
    ``exp(log_floor)``; ``log_floor`` off the grid) under the points, and the mean field (0 off
    the grid). Both ``(T, len(ys), len(xs))``. ``observed``: both means over the points inside
    ``seen`` only; fewer than ``n_min`` inside gives ``-inf`` and 0."""
    n_t, n_p = qx.shape
    ny, nx = field.shape
    ell = np.empty((n_t, len(ys), len(xs)))
    mean = np.empty((n_t, len(ys), len(xs)))
    for t in range(n_t):
        for j in range(len(ys)):
            for i in range(len(xs)):
                acc_log = 0.0
                acc = 0.0
                n_in = 0
                for p in range(n_p):
                    ix = int(math.floor((qx[t, p] + xs[i] - x0) / res))
                    iy = int(math.floor((qy[t, p] + ys[j] - y0) / res))
                    if 0 <= ix < nx and 0 <= iy < ny:
                        if observed and not seen[iy, ix]:
                            continue
                        acc += field[iy, ix]
                        acc_log += log_field[iy, ix]
                        n_in += 1
                    elif not observed:
                        acc_log += log_floor
                if not observed:
                    ell[t, j, i] = n_independent * acc_log / n_p
                    mean[t, j, i] = acc / n_p
                elif n_in >= n_min:
                    ell[t, j, i] = n_independent * acc_log / n_in
                    mean[t, j, i] = acc / n_in
                else:
                    ell[t, j, i] = -np.inf
                    mean[t, j, i] = 0.0
    return ell, mean


def _grid_ambiguity(poses, scores, dxy, dth) -> tuple[float, np.ndarray]:
    """Best distinct score over the best score on a sampled grid, and the runner-up pose."""
    k = int(np.argmax(scores))
    i = _runner_up(scores, poses, k, dxy, dth)
    if i is None or scores[k] <= 0:
        return 0.0, np.full(3, np.nan)
    return float(max(scores[i], 0.0) / scores[k]), poses[i].copy()
