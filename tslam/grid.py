"""Contact-probability grids (the paper's maps, section II-F), stored as shared tiles.

A cell holds the probability that a whisker tip there would report a contact. Cells store it as
quantised log-odds: the int16 ``round(UNITS_PER_NAT * logit(p))``, clamped to ``[l_min, l_max]``
(the map's probability bounds). Updates are integer additions, so two implementations of the
same update agree exactly; the likelihood of an observation is read from a lookup table indexed
by the cell's value (:func:`log_likelihood_tables`).

Geometry (:class:`GridSpec`): cell ``[iy, ix]`` covers ``origin + resolution * ([ix, ix + 1),
[iy, iy + 1))``, world metres; a point falls in cell ``floor((p - origin) / resolution)``.
Points outside the grid read as the background value and are never written.

Shared storage (:class:`SharedGrids`): ``N`` grids (one per particle) are cut into square tiles
of ``tile`` cells. Each grid is a row of tile indexes into one pool of tiles with reference
counts. Tile 0 is the background tile (every cell at the fill value), shared by all and never
written. Copying a grid (resampling) copies its row of indexes and adjusts reference counts;
writing to a tile that another grid also uses copies it first (copy-on-write); a tile whose count
drops to zero goes back on a free list. Memory is then that of the tiles the particles' histories
made different, not ``N`` whole maps.

Rasterised true maps: :func:`rasterise_clearance` samples an arena's signed distance to the
nearest surface at cell centres and :func:`feathered_map` turns it into the localisation map of
the paper's section III-A (surfaces feathered +-50 mm).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from tslam.errors import TslamError

__all__ = [
    "UNITS_PER_NAT",
    "GridSpec",
    "SharedGrids",
    "blob_kernel",
    "feathered_map",
    "log_likelihood_tables",
    "probability_from_units",
    "rasterise_clearance",
    "units_from_probability",
]

#: Quantisation of the stored log-odds: one unit is 0.01 nat.
UNITS_PER_NAT = 100


# ---------------------------------------------------------------- values
def units_from_probability(p) -> np.ndarray:
    """``round(UNITS_PER_NAT * logit(p))`` as int32 (any shape); ``p`` strictly in (0, 1)."""
    p = np.asarray(p, dtype=float)
    if np.any((p <= 0) | (p >= 1)):
        raise TslamError("a cell probability must be strictly between 0 and 1")
    return np.rint(UNITS_PER_NAT * np.log(p / (1.0 - p))).astype(np.int32)


def probability_from_units(units) -> np.ndarray:
    """The cell probability ``sigmoid(units / UNITS_PER_NAT)`` (float64, any shape)."""
    return 1.0 / (1.0 + np.exp(-np.asarray(units, dtype=float) / UNITS_PER_NAT))


def log_likelihood_tables(
    l_min: int, l_max: int, floor: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Per-point log-likelihoods by cell value: ``(log_p, log_1mp)``, each ``(l_max - l_min + 1,)``.

    ``log_p[l - l_min] = log max(p(l), floor)`` is the log-likelihood of a contact sensed in a
    cell of value ``l``; ``log_1mp`` that of a whisker tip passing through it without contact,
    ``log max(1 - p(l), floor)``.
    """
    if l_max < l_min:
        raise TslamError(f"log-likelihood tables: l_max {l_max} < l_min {l_min}")
    p = probability_from_units(np.arange(l_min, l_max + 1))
    floor = max(float(floor), 1e-300)
    return np.log(np.maximum(p, floor)), np.log(np.maximum(1.0 - p, floor))


def blob_kernel(
    r_blob: float, resolution: float, cutoff: float, peak_units: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Gaussian contact blob as cell offsets and integer log-odds increments.

    Cell offset ``(dy, dx)`` from the contact's cell, at distance ``d = resolution * |(dx, dy)|``
    between cell centres, gets ``round(peak_units * exp(-d^2 / (2 r_blob^2)))`` for
    ``d <= cutoff * r_blob`` (``r_blob`` is the Gaussian's standard deviation, metres). Offsets
    whose increment rounds to zero are dropped. Returns ``(dy, dx, value)``, int64, row-major.
    """
    if r_blob <= 0 or resolution <= 0 or cutoff < 0:
        raise TslamError("blob kernel: r_blob and resolution must be positive, cutoff >= 0")
    reach = int(math.floor(cutoff * r_blob / resolution + 1e-9))
    off = np.arange(-reach, reach + 1)
    dy, dx = np.meshgrid(off, off, indexing="ij")
    d2 = (dx * dx + dy * dy) * resolution**2
    value = np.rint(peak_units * np.exp(-d2 / (2.0 * r_blob**2))).astype(np.int64)
    keep = (d2 <= (cutoff * r_blob) ** 2 * (1 + 1e-9)) & (value != 0)
    return dy[keep].astype(np.int64), dx[keep].astype(np.int64), value[keep]


# ---------------------------------------------------------------- geometry
@dataclass(frozen=True)
class GridSpec:
    """A grid's placement: ``nx`` by ``ny`` cells of ``resolution`` metres, cell ``[0, 0]``'s
    lower-left corner at ``origin`` (world metres), stored in square tiles of ``tile`` cells."""

    origin: tuple[float, float]
    resolution: float
    nx: int
    ny: int
    tile: int = 16

    def __post_init__(self):
        if self.nx < 1 or self.ny < 1 or self.tile < 1 or not self.resolution > 0:
            raise TslamError(f"bad grid: {self}")
        if self.tile & (self.tile - 1):
            raise TslamError(f"grid tile side {self.tile} is not a power of two")
        object.__setattr__(self, "origin", (float(self.origin[0]), float(self.origin[1])))

    @classmethod
    def centred(cls, centre, extent_m: float, resolution_m: float, tile: int = 16) -> GridSpec:
        """A square grid ``extent_m`` a side (rounded to whole cells) centred on ``centre``."""
        n = int(round(extent_m / resolution_m))
        if n < 1:
            raise TslamError(f"map extent {extent_m} m is less than one cell of {resolution_m} m")
        half = n * resolution_m / 2.0
        return cls((centre[0] - half, centre[1] - half), resolution_m, n, n, tile)

    @property
    def ntx(self) -> int:
        return -(-self.nx // self.tile)

    @property
    def nty(self) -> int:
        return -(-self.ny // self.tile)

    @property
    def n_tiles(self) -> int:
        return self.ntx * self.nty

    @property
    def tile_shift(self) -> int:
        """``log2(tile)``: the kernels find a cell's tile by shifts and masks."""
        return self.tile.bit_length() - 1

    @property
    def tile_m(self) -> float:
        return self.tile * self.resolution

    def cell_index(self, points) -> tuple[np.ndarray, np.ndarray]:
        """``(ix, iy)`` int64 cell indexes of world points ``(..., 2)`` (may be out of range)."""
        pts = np.asarray(points, dtype=float)
        ix = np.floor((pts[..., 0] - self.origin[0]) / self.resolution).astype(np.int64)
        iy = np.floor((pts[..., 1] - self.origin[1]) / self.resolution).astype(np.int64)
        return ix, iy

    def inside(self, ix, iy) -> np.ndarray:
        return (ix >= 0) & (ix < self.nx) & (iy >= 0) & (iy < self.ny)

    def cell_centres(self) -> np.ndarray:
        """World coordinates ``(ny, nx, 2)`` of every cell's centre."""
        xs = self.origin[0] + (np.arange(self.nx) + 0.5) * self.resolution
        ys = self.origin[1] + (np.arange(self.ny) + 0.5) * self.resolution
        return np.stack(np.meshgrid(xs, ys), -1)

    def covering(self, lo, hi) -> tuple[GridSpec, int, int]:
        """``(spec, kx, ky)``: this grid extended by whole tiles to cover the box ``lo .. hi``
        (world m), its old tile ``(tx, ty)`` the new one's ``(tx + kx, ty + ky)``. Each side
        that falls short grows by at least half the grid's extent, so that a path leaving the
        map regrows it a few times, not at every step. ``self`` when it covers the box."""
        t_m = self.tile_m
        x0, y0 = self.origin
        box = (x0, y0, x0 + self.ntx * t_m, y0 + self.nty * t_m)

        def grow(short_m: float, n_tiles: int) -> int:
            return 0 if short_m <= 0 else max(math.ceil(short_m / t_m), -(-n_tiles // 2))

        left, down = grow(x0 - lo[0], self.ntx), grow(y0 - lo[1], self.nty)
        right, up = grow(hi[0] - box[2], self.ntx), grow(hi[1] - box[3], self.nty)
        if not (left or down or right or up):
            return self, 0, 0
        spec = GridSpec(
            (x0 - left * t_m, y0 - down * t_m), self.resolution,
            (self.ntx + left + right) * self.tile, (self.nty + down + up) * self.tile, self.tile,
        )  # fmt: skip
        return spec, left, down

    def tiles_within(self, radius_m: float) -> int:
        """The most tiles a disc of ``radius_m`` can overlap (a bound, at most ``n_tiles``)."""
        per_axis = int(math.ceil(2.0 * radius_m / self.tile_m)) + 1
        return min(per_axis * per_axis, self.n_tiles)


# ---------------------------------------------------------------- rasterised true maps
def rasterise_clearance(arena, spec: GridSpec) -> np.ndarray:
    """Signed distance (metres) from each cell centre to the nearest true surface, ``(ny, nx)``:
    positive in free space, negative inside obstacles or beyond the wall.

    ``arena`` is anything with ``clearance(points (..., 2)) -> (...)`` (a
    :class:`tslam.robot.arena.Arena`) or such a function itself.
    """
    clearance = getattr(arena, "clearance", arena)
    if not callable(clearance):
        raise TslamError("rasterise_clearance: the arena has no clearance(points) function")
    centres = spec.cell_centres()
    out = np.empty((spec.ny, spec.nx))
    for iy in range(spec.ny):  # a row at a time bounds the memory of the distance queries
        out[iy] = clearance(centres[iy])
    return out


def feathered_map(
    clearance: np.ndarray,
    feather_m: float,
    p_solid: float,
    p_free_space: float,
    depth_m: float | None = None,
) -> np.ndarray:
    """The localisation map (paper III-A): the true geometry with edges feathered +-``feather_m``.

    A cell is the probability that a tip there reports a contact: ``p_solid`` inside obstacles
    (and beyond the wall), ``p_free_space`` in free space, and across each surface a linear
    ramp from one to the other over ``feather_m`` either side (the midpoint on the surface):
    ``p = p_free_space + (p_solid - p_free_space) * clip(1/2 - clearance / (2 feather_m), 0, 1)``.
    ``clearance`` as from :func:`rasterise_clearance` (positive in free space).

    ``depth_m`` (optional): solid space deeper than this below the surface, where no whisker tip
    can be, goes back to ``p_free_space`` through the mirror-image ramp (centred at
    ``-depth_m``), so the map is a band around each surface instead of solid to infinity
    beyond the arena's wall.
    """
    if not feather_m > 0:
        raise TslamError("feather_m must be positive")
    c = np.asarray(clearance, dtype=float)
    ramp = np.clip(0.5 - c / (2.0 * feather_m), 0.0, 1.0)
    if depth_m is not None:
        if not depth_m > 0:
            raise TslamError("depth_m must be positive")
        ramp = np.minimum(ramp, np.clip(0.5 + (c + depth_m) / (2.0 * feather_m), 0.0, 1.0))
    return p_free_space + (p_solid - p_free_space) * ramp


# ---------------------------------------------------------------- shared storage
class SharedGrids:
    """``n_grids`` grids of quantised log-odds sharing copy-on-write tiles.

    ``fill`` is the background value (units); ``base`` an optional ``(ny, nx)`` initial grid every
    grid starts from (the localisation map); ``l_min``/``l_max`` the clamp bounds of updates.
    """

    def __init__(
        self,
        spec: GridSpec,
        n_grids: int,
        fill: int,
        l_min: int,
        l_max: int,
        base: np.ndarray | None = None,
    ):
        if not l_min <= fill <= l_max:
            raise TslamError(f"fill {fill} outside the clamp bounds [{l_min}, {l_max}]")
        if not (-32768 <= l_min and l_max <= 32767):
            raise TslamError("clamp bounds must fit in int16")
        self.spec = spec
        self.fill = int(fill)
        self.l_min = int(l_min)
        self.l_max = int(l_max)
        t = spec.tile
        tiles = []
        if base is not None:
            base = np.asarray(base)
            if base.shape != (spec.ny, spec.nx):
                raise TslamError(f"base map has shape {base.shape}, expected {(spec.ny, spec.nx)}")
            padded = np.full((spec.nty * t, spec.ntx * t), self.fill, dtype=np.int16)
            padded[: spec.ny, : spec.nx] = np.clip(base, self.l_min, self.l_max)
            tiles = padded.reshape(spec.nty, t, spec.ntx, t).swapaxes(1, 2).reshape(-1, t, t)
        row = np.zeros(spec.n_tiles, dtype=np.int32)
        capacity = 1 + max(64, 2 * len(tiles))
        self.pool = np.empty((capacity, t, t), dtype=np.int16)
        self.pool[0] = self.fill
        self.refcount = np.zeros(capacity, dtype=np.int64)
        n_used = 1
        for s, tile in enumerate(tiles):
            if np.any(tile != self.fill):
                self.pool[n_used] = tile
                self.refcount[n_used] = n_grids
                row[s] = n_used
                n_used += 1
        self.free_stack = np.zeros(capacity, dtype=np.int64)
        self.free_stack[: capacity - n_used] = np.arange(capacity - 1, n_used - 1, -1)
        self.n_free = np.array([capacity - n_used], dtype=np.int64)
        self.tables = np.tile(row, (n_grids, 1))
        self._touched = np.empty(spec.n_tiles, dtype=np.int64)
        self._mark = np.zeros(spec.n_tiles, dtype=np.bool_)
        self.peak_live_tiles = self.live_tiles

    @property
    def n_grids(self) -> int:
        return len(self.tables)

    @property
    def capacity(self) -> int:
        return len(self.pool)

    @property
    def live_tiles(self) -> int:
        """Tiles in use, the background tile included."""
        return self.capacity - int(self.n_free[0])

    @property
    def tile_bytes(self) -> int:
        return self.pool[0].nbytes

    def storage_bytes(self) -> int:
        """Bytes of map storage in use: live tiles, their counts and the index tables."""
        return self.live_tiles * (self.tile_bytes + 8) + self.tables.nbytes

    def reserve(self, n_tiles: int) -> None:
        """Make sure ``n_tiles`` tiles can be allocated without growing (grows the pool)."""
        if self.n_free[0] >= n_tiles:
            return
        old = self.capacity
        new = max(2 * old, self.live_tiles + n_tiles + 64)
        pool = np.empty((new,) + self.pool.shape[1:], dtype=np.int16)
        pool[:old] = self.pool
        refcount = np.zeros(new, dtype=np.int64)
        refcount[:old] = self.refcount
        stack = np.empty(new, dtype=np.int64)
        k = int(self.n_free[0])
        stack[:k] = self.free_stack[:k]
        stack[k : k + new - old] = np.arange(new - 1, old - 1, -1)
        self.pool, self.refcount, self.free_stack = pool, refcount, stack
        self.n_free[0] = k + new - old

    def log_likelihood(
        self,
        poses: np.ndarray,
        contacts: np.ndarray,
        free: np.ndarray,
        log_p: np.ndarray,
        log_1mp: np.ndarray,
        trig: tuple[np.ndarray, np.ndarray] | None = None,
        free_group: int = 1,
        p_miss: float = 0.0,
    ) -> np.ndarray:
        """``(N,)``: for each grid ``i`` seen from pose ``poses[i]``, the sum over ``contacts``
        ``(K, 2)`` of ``log_p[l - l_min]`` and over ``free`` ``(M, 2)`` of ``log_1mp[l - l_min]``,
        ``l`` the value of the cell the point falls in (points in the head frame).
        ``trig``: ``(cos, sin)`` of the headings if already computed.

        With ``p_miss > 0`` the free points are taken in consecutive groups of ``free_group``
        (one whisker's swept arc each; ``M`` must be a multiple) and a group whose sum is ``s``
        contributes ``log(p_miss + (1 - p_miss) exp(s))`` instead of ``s``: the sensor misses a
        contact with probability ``p_miss`` whatever the map says (a robust mixture)."""
        poses = np.asarray(poses, dtype=float)
        cos_t, sin_t = _trig(poses, trig)
        out = np.empty(len(poses))
        s = self.spec
        free = _points(free)
        group = int(free_group) if p_miss > 0 else 1
        if group < 1 or len(free) % group:
            raise TslamError(f"log_likelihood: {len(free)} free points in groups of {group}")
        if not 0.0 <= p_miss < 1.0:
            raise TslamError(f"log_likelihood: p_miss {p_miss} outside [0, 1)")
        _log_likelihood(
            self.tables, self.pool, self.fill, cos_t, sin_t,
            np.ascontiguousarray(poses[:, 0]), np.ascontiguousarray(poses[:, 1]),
            _points(contacts), free, s.origin[0], s.origin[1], s.resolution,
            s.nx, s.ny, s.tile_shift, s.ntx, self.l_min, log_p, log_1mp, group, float(p_miss), out,
        )  # fmt: skip
        return out

    def resample(self, indexes: np.ndarray) -> None:
        """Grid ``j`` becomes a copy of old grid ``indexes[j]`` (index rows only)."""
        indexes = np.asarray(indexes, dtype=np.int64)
        if indexes.shape != (self.n_grids,):
            raise TslamError(f"resample: {indexes.shape} indexes for {self.n_grids} grids")
        counts = np.bincount(indexes, minlength=self.n_grids)
        new = self.tables[indexes]
        _adjust_counts(self.tables, counts, self.refcount, self.free_stack, self.n_free)
        self.tables = new

    def fuse(
        self,
        poses: np.ndarray,
        group_start: np.ndarray,
        contacts: np.ndarray,
        free: np.ndarray,
        free_delta: int,
        kernel: tuple[np.ndarray, np.ndarray, np.ndarray],
        reach_m: float,
        trig: tuple[np.ndarray, np.ndarray] | None = None,
        directions: np.ndarray | None = None,
        free_last: bool = False,
    ) -> None:
        """Fuse one whisk's observations into the grids.

        Grids ``group_start[g] .. group_start[g + 1] - 1`` (the last group runs to the end) are
        identical copies seen from one pose, ``poses[group_start[g]]``: the update is made once
        in the first and shared by the others. Each point of ``free`` ``(M, 2)`` adds
        ``free_delta`` to its cell (clamped below at ``l_min``); then each contact ``(K, 2)``
        adds the ``kernel`` (``(dy, dx, value)`` from :func:`blob_kernel`) around its cell
        (clamped above at ``l_max``). Points in the head frame; ``reach_m`` bounds the distance
        of any updated cell centre from the pose (sizes the tile reservation). ``trig`` as for
        :meth:`log_likelihood`. ``directions`` ``(K, 2)`` (head frame, optional): the blob of
        contact ``k`` is then one-sided, only the offsets ``(dx, dy)`` with
        ``dx u_x + dy u_y >= 0`` for ``u`` the direction rotated into the world (cells at and
        beyond the contact along ``u``); a zero direction keeps the whole blob. ``free_last``:
        the free points are fused after the contacts instead of before (free space then has the
        last word in a cell both touch).
        """
        poses = np.asarray(poses, dtype=float)
        cos_t, sin_t = _trig(poses, trig)
        group_start = np.asarray(group_start, dtype=np.int64)
        self.reserve(len(group_start) * self.spec.tiles_within(reach_m + self.spec.resolution))
        s = self.spec
        dy, dx, val = kernel
        contacts = _points(contacts)
        if directions is None:
            directions = np.zeros_like(contacts)
        directions = _points(directions)
        if directions.shape != contacts.shape:
            raise TslamError(f"fuse: {len(directions)} directions for {len(contacts)} contacts")
        _fuse_groups(
            self.tables, self.pool, self.refcount, self.free_stack, self.n_free, group_start,
            cos_t, sin_t, np.ascontiguousarray(poses[:, 0]),
            np.ascontiguousarray(poses[:, 1]), contacts, directions, _points(free), s.origin[0],
            s.origin[1], s.resolution, s.nx, s.ny, s.tile_shift, s.ntx, int(free_delta), dy, dx, val,
            self.l_min, self.l_max, self._touched, self._mark, bool(free_last),
        )  # fmt: skip
        self.peak_live_tiles = max(self.peak_live_tiles, self.live_tiles)

    def grow_to_cover(self, lo, hi) -> bool:
        """Extend every grid with background tiles so that it covers the box ``lo .. hi``
        (world m; :meth:`GridSpec.covering`); every cell keeps its value. Returns whether the
        grids grew. Not with a ``base`` map: that covers what it covers."""
        spec, kx, ky = self.spec.covering(lo, hi)
        if spec is self.spec:
            return False
        old = self.spec
        tables = np.zeros((self.n_grids, spec.nty, spec.ntx), dtype=self.tables.dtype)
        tables[:, ky : ky + old.nty, kx : kx + old.ntx] = self.tables.reshape(-1, old.nty, old.ntx)
        self.tables = tables.reshape(self.n_grids, spec.n_tiles)
        self._touched = np.empty(spec.n_tiles, dtype=np.int64)
        self._mark = np.zeros(spec.n_tiles, dtype=np.bool_)
        self.spec = spec
        return True

    def dense(self, i: int) -> np.ndarray:
        """Grid ``i`` as an ``(ny, nx)`` int16 array of log-odds units."""
        s = self.spec
        t = s.tile
        tiles = self.pool[self.tables[i]].reshape(s.nty, s.ntx, t, t)
        return tiles.swapaxes(1, 2).reshape(s.nty * t, s.ntx * t)[: s.ny, : s.nx].copy()

    def check(self) -> None:
        """Verify the reference counts and the free list against the tables (for tests)."""
        counts = np.bincount(self.tables.ravel(), minlength=self.capacity)
        counts[0] = 0
        k = int(self.n_free[0])
        free = self.free_stack[:k]
        if len(np.unique(free)) != k or np.any(free == 0):
            raise TslamError("shared grids: the free list has duplicates or the background tile")
        if np.any(counts[free] != 0):
            raise TslamError("shared grids: a tile on the free list is still referenced")
        live = np.ones(self.capacity, dtype=bool)
        live[free] = False
        live[0] = False
        if not np.array_equal(counts[live], self.refcount[live]):
            raise TslamError("shared grids: reference counts disagree with the tables")
        if np.any(counts[live] == 0):
            raise TslamError("shared grids: a live tile is not referenced (leak)")
        if np.any(self.pool[0] != self.fill):
            raise TslamError("shared grids: the background tile was written")


def _trig(poses: np.ndarray, trig) -> tuple[np.ndarray, np.ndarray]:
    if trig is None:
        return np.cos(poses[:, 2]), np.sin(poses[:, 2])
    return np.ascontiguousarray(trig[0], dtype=float), np.ascontiguousarray(trig[1], dtype=float)


def _points(points) -> np.ndarray:
    pts = np.ascontiguousarray(np.asarray(points, dtype=float).reshape(-1, 2))
    return pts


# ---------------------------------------------------------------- kernels
@numba.njit(cache=True, inline="always")
def _cell_value(tables, pool, fill, i, wx, wy, x0, y0, res, nx, ny, sh, ntx):
    """The value of grid ``i``'s cell under world point ``(wx, wy)``; ``fill`` off the grid."""
    ix = int(math.floor((wx - x0) / res))
    iy = int(math.floor((wy - y0) / res))
    if ix < 0 or ix >= nx or iy < 0 or iy >= ny:
        return fill
    mask = (1 << sh) - 1
    return pool[tables[i, (iy >> sh) * ntx + (ix >> sh)], iy & mask, ix & mask]


@numba.njit(cache=True)
def _log_likelihood(
    tables, pool, fill, cos_t, sin_t, px, py, contacts, free, x0, y0, res, nx, ny, sh, ntx,
    l_min, log_p, log_1mp, group, p_miss, out,
):  # fmt: skip
    n = tables.shape[0]
    n_groups = free.shape[0] // group
    for i in range(n):
        c = cos_t[i]
        s = sin_t[i]
        acc = 0.0
        for k in range(contacts.shape[0]):
            hx = contacts[k, 0]
            hy = contacts[k, 1]
            v = _cell_value(
                tables, pool, fill, i, px[i] + c * hx - s * hy, py[i] + s * hx + c * hy,
                x0, y0, res, nx, ny, sh, ntx,
            )  # fmt: skip
            acc += log_p[v - l_min]
        for g in range(n_groups):
            part = 0.0
            for k in range(g * group, (g + 1) * group):
                hx = free[k, 0]
                hy = free[k, 1]
                v = _cell_value(
                    tables, pool, fill, i, px[i] + c * hx - s * hy, py[i] + s * hx + c * hy,
                    x0, y0, res, nx, ny, sh, ntx,
                )  # fmt: skip
                part += log_1mp[v - l_min]
            if p_miss > 0.0:
                part = math.log(p_miss + (1.0 - p_miss) * math.exp(part))
            acc += part
        out[i] = acc


@numba.njit(cache=True, inline="always")
def _release(t, refcount, free_stack, n_free):
    if t != 0:
        refcount[t] -= 1
        if refcount[t] == 0:
            free_stack[n_free[0]] = t
            n_free[0] += 1


@numba.njit(cache=True)
def _adjust_counts(tables, counts, refcount, free_stack, n_free):
    """Reference counts after row ``i`` of ``tables`` was copied ``counts[i]`` times."""
    n, m = tables.shape
    for i in range(n):
        c = counts[i]
        if c == 1:
            continue
        for s in range(m):
            t = tables[i, s]
            if t == 0:
                continue
            if c == 0:
                _release(t, refcount, free_stack, n_free)
            else:
                refcount[t] += c - 1


@numba.njit(cache=True, inline="always")
def _writable(j, slot, tables, pool, refcount, free_stack, n_free, touched, n_touched, mark):
    """The tile at ``slot`` of grid ``j``, copied first if it is shared or the background."""
    t = tables[j, slot]
    if t == 0 or refcount[t] > 1:
        n_free[0] -= 1
        new = free_stack[n_free[0]]
        for a in range(pool.shape[1]):  # an explicit loop: a slice copy would allocate
            for b in range(pool.shape[2]):
                pool[new, a, b] = pool[t, a, b]
        refcount[new] = 1
        if t != 0:
            refcount[t] -= 1
        tables[j, slot] = new
        t = new
    if not mark[slot]:
        mark[slot] = True
        touched[n_touched] = slot
        n_touched += 1
    return t, n_touched


@numba.njit(cache=True, inline="always")
def _fuse_free(
    j, c, s, px, py, free, x0, y0, res, nx, ny, sh, ntx, free_delta, l_min,
    tables, pool, refcount, free_stack, n_free, touched, n_touched, mark, t, last_slot,
):  # fmt: skip
    """Lower grid ``j``'s cells under the free points by ``free_delta`` (clamped at ``l_min``);
    returns the state of the tile cursor ``(t, n_touched, last_slot)``."""
    mask = (1 << sh) - 1
    for k in range(free.shape[0]):
        hx = free[k, 0]
        hy = free[k, 1]
        ix = int(math.floor((px[j] + c * hx - s * hy - x0) / res))
        iy = int(math.floor((py[j] + s * hx + c * hy - y0) / res))
        if ix < 0 or ix >= nx or iy < 0 or iy >= ny:
            continue
        slot = (iy >> sh) * ntx + (ix >> sh)
        if slot != last_slot:
            t, n_touched = _writable(
                j, slot, tables, pool, refcount, free_stack, n_free, touched, n_touched, mark
            )
            last_slot = slot
        v = pool[t, iy & mask, ix & mask] + free_delta
        pool[t, iy & mask, ix & mask] = l_min if v < l_min else v
    return t, n_touched, last_slot


@numba.njit(cache=True)
def _fuse_groups(
    tables, pool, refcount, free_stack, n_free, group_start, cos_t, sin_t, px, py, contacts,
    directions, free, x0, y0, res, nx, ny, sh, ntx, free_delta, kdy, kdx, kval, l_min, l_max,
    touched, mark, free_last,
):  # fmt: skip
    n = tables.shape[0]
    n_groups = group_start.shape[0]
    mask = (1 << sh) - 1
    for g in range(n_groups):
        j = group_start[g]
        end = group_start[g + 1] if g + 1 < n_groups else n
        c = cos_t[j]
        s = sin_t[j]
        n_touched = 0
        last_slot = -1
        t = 0
        if not free_last:
            t, n_touched, last_slot = _fuse_free(
                j, c, s, px, py, free, x0, y0, res, nx, ny, sh, ntx, free_delta, l_min,
                tables, pool, refcount, free_stack, n_free, touched, n_touched, mark, t, last_slot,
            )  # fmt: skip
        for k in range(contacts.shape[0]):
            hx = contacts[k, 0]
            hy = contacts[k, 1]
            wx = px[j] + c * hx - s * hy
            wy = py[j] + s * hx + c * hy
            cx = int(math.floor((wx - x0) / res))
            cy = int(math.floor((wy - y0) / res))
            ux = c * directions[k, 0] - s * directions[k, 1]
            uy = s * directions[k, 0] + c * directions[k, 1]
            for b in range(kval.shape[0]):
                if kdx[b] * ux + kdy[b] * uy < 0.0:
                    continue
                ix = cx + kdx[b]
                iy = cy + kdy[b]
                if ix < 0 or ix >= nx or iy < 0 or iy >= ny:
                    continue
                slot = (iy >> sh) * ntx + (ix >> sh)
                if slot != last_slot:
                    t, n_touched = _writable(
                        j, slot, tables, pool, refcount, free_stack, n_free, touched, n_touched,
                        mark,
                    )  # fmt: skip
                    last_slot = slot
                v = pool[t, iy & mask, ix & mask] + kval[b]
                pool[t, iy & mask, ix & mask] = l_max if v > l_max else v
        if free_last:
            t, n_touched, last_slot = _fuse_free(
                j, c, s, px, py, free, x0, y0, res, nx, ny, sh, ntx, free_delta, l_min,
                tables, pool, refcount, free_stack, n_free, touched, n_touched, mark, t, last_slot,
            )  # fmt: skip
        # the group's other copies take the updated tiles
        for q in range(j + 1, end):
            for r in range(n_touched):
                slot = touched[r]
                new = tables[j, slot]
                old = tables[q, slot]
                if new != old:
                    tables[q, slot] = new
                    refcount[new] += 1
                    _release(old, refcount, free_stack, n_free)
        for r in range(n_touched):
            mark[touched[r]] = False
