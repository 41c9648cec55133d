"""Arenas as data: a wall and obstacles, as circles and polygons on the floor (world frame, metres).

Obstacles are vertical prisms taller than the head (docs/definitions.md, section 2), so everything is 2-D: a
whisker touches an obstacle exactly when its floor projection crosses the obstacle's footprint.
The wall bounds the free space (its inside is free); each obstacle is solid inside.

File form (JSON, ``tslam/data/arenas/<name>.json``)::

    {"name": "shrewbot-arena",
     "wall": {"type": "circle", "center": [0, 0], "radius": 1.5},
     "obstacles": [
        {"type": "box", "center": [0.5, 0.3], "size": [0.3, 0.2], "angle_deg": 20},
        {"type": "circle", "center": [-0.6, 0.4], "radius": 0.1},
        {"type": "polygon", "vertices": [[0.1, -0.8], [0.5, -0.7], [0.2, -0.4]]}],
     "start": [0.0, 0.0, 90.0],        # optional: x (m), y (m), heading (deg from +x)
     "odometry": {"model": "motion"},  # optional: the robot's odometry noise in this world
     "meta": {...}}                    # optional, free-form

``box`` is a convenience: it is stored as the polygon of its corners, so ``to_dict`` writes only
``circle`` and ``polygon``, and ``Arena.from_dict(arena.to_dict())`` is the same arena. Polygons
are simple (not self-intersecting), in either winding order.

All geometric queries are exact (no raster) and vectorised over arrays of segments or points.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from tslam.errors import FormatError, TslamError
from tslam.robot import datafile

_NO_HIT = np.inf


@dataclass(frozen=True)
class Circle:
    center: np.ndarray  # (2,) metres
    radius: float  # metres

    def to_dict(self) -> dict:
        return {"type": "circle", "center": self.center.tolist(), "radius": float(self.radius)}


@dataclass(frozen=True)
class Polygon:
    vertices: np.ndarray  # (V, 2) metres, V >= 3

    def to_dict(self) -> dict:
        return {"type": "polygon", "vertices": self.vertices.tolist()}

    @property
    def edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Edge starts ``(V, 2)`` and edge vectors ``(V, 2)``."""
        return self.vertices, np.roll(self.vertices, -1, axis=0) - self.vertices


Shape = Circle | Polygon


# ---------------------------------------------------------------- exact primitives
def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def segment_circle_entry(p0, p1, center, radius) -> np.ndarray:
    """First parameter ``t`` in [0, 1] at which ``p0 + t (p1 - p0)`` is inside a solid circle.

    ``p0``, ``p1``: ``(..., 2)``; ``center`` ``(C, 2)``, ``radius`` ``(C,)``. Returns ``(..., C)``,
    ``inf`` where the segment misses the disk; 0 where ``p0`` is already inside.
    """
    p0 = np.asarray(p0, float)[..., None, :]
    d = np.asarray(p1, float)[..., None, :] - p0
    m = p0 - center
    a = np.sum(d * d, -1)
    b = np.sum(d * m, -1)
    c = np.sum(m * m, -1) - radius**2
    disc = b * b - a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (-b - np.sqrt(disc)) / a
    hit = (disc >= 0) & (t >= 0) & (t <= 1)
    out = np.where(hit, t, _NO_HIT)
    return np.where(c <= 0, 0.0, out)


def segment_circle_exit(p0, p1, center, radius) -> np.ndarray:
    """First ``t`` in [0, 1] at which the segment is outside a circle whose inside is free.

    Shapes as :func:`segment_circle_entry`; ``inf`` where the segment stays inside, 0 where
    ``p0`` is outside.
    """
    p0 = np.asarray(p0, float)[..., None, :]
    d = np.asarray(p1, float)[..., None, :] - p0
    m = p0 - center
    a = np.sum(d * d, -1)
    b = np.sum(d * m, -1)
    c = np.sum(m * m, -1) - radius**2
    disc = np.maximum(b * b - a * c, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (-b + np.sqrt(disc)) / a
    out = np.where((t >= 0) & (t <= 1) & (a > 0), t, _NO_HIT)
    return np.where(c > 0, 0.0, out)


def segment_edges_hit(p0, p1, q0, e) -> np.ndarray:
    """Parameters ``t`` where segments ``p0 -> p1`` ``(..., 2)`` cross edges ``q0 -> q0 + e``
    ``(M, 2)``: ``(..., M)``, ``inf`` where they do not cross (parallel edges never cross)."""
    p0 = np.asarray(p0, float)[..., None, :]
    d = np.asarray(p1, float)[..., None, :] - p0
    w = q0 - p0
    denom = _cross(d, e)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = _cross(w, e) / denom
        u = _cross(w, d) / denom
    hit = (denom != 0) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    return np.where(hit, t, _NO_HIT)


def points_in_polygon(points, q0, e, polygon_index, n_polygons) -> np.ndarray:
    """Even-odd rule: ``(..., n_polygons)`` bool, point inside each polygon.

    ``q0``, ``e``: the stacked edges of all polygons ``(M, 2)``; ``polygon_index`` ``(M,)`` says
    which polygon each edge belongs to.
    """
    pts = np.asarray(points, float)[..., None, :]
    y0, y1 = q0[:, 1], q0[:, 1] + e[:, 1]
    if len(q0) and np.all(np.diff(polygon_index) >= 0):
        # Each edge ends exactly where the next one starts (q0 + e can differ in the last bit),
        # so that a point level with a vertex counts one straddling edge there, not two.
        k = np.arange(len(q0))
        last = np.append(polygon_index[1:] != polygon_index[:-1], True)
        y1 = q0[np.where(last, np.searchsorted(polygon_index, polygon_index), k + 1), 1]
    straddle = (y0 > pts[..., 1]) != (y1 > pts[..., 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        x_cross = q0[:, 0] + (pts[..., 1] - y0) / e[:, 1] * e[:, 0]
    crossing = straddle & (pts[..., 0] < x_cross)
    if n_polygons > 64 and np.all(np.diff(polygon_index) >= 0):
        # Many polygons (a map's cells): sum each polygon's run of edges, not a one-hot product.
        starts = np.searchsorted(polygon_index, np.arange(n_polygons))
        counts = np.add.reduceat(crossing.astype(np.int64), starts, axis=-1)
        return (counts % 2 == 1).reshape(pts.shape[:-2] + (n_polygons,))
    onehot = (polygon_index[:, None] == np.arange(n_polygons)[None, :]).astype(float)
    counts = crossing.astype(float) @ onehot
    return (np.rint(counts).astype(np.int64) % 2 == 1).reshape(pts.shape[:-2] + (n_polygons,))


def point_segment_distance(points, q0, e) -> np.ndarray:
    """Distances ``(..., M)`` from points ``(..., 2)`` to segments ``q0 -> q0 + e`` ``(M, 2)``."""
    pts = np.asarray(points, float)[..., None, :]
    w = pts - q0
    ee = np.sum(e * e, -1)
    s = np.clip(np.sum(w * e, -1) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
    diff = w - s[..., None] * e
    return np.sqrt(np.sum(diff * diff, -1))


#: Beyond this many polygons (an occupancy map's rectangles), point queries over many points go
#: tile by tile (``_TILE_M`` squares), each against the obstacles near its tile only.
_TILED_ABOVE = 256
_TILE_M = 1.0


# ---------------------------------------------------------------- solid space as arrays
class Solids:
    """Solid space as stacked arrays: a wall (free inside; a circle or a polygon, or none) and
    solid circles and polygons. Built by :class:`Arena`; :meth:`Arena.near` gives the subset
    that matters near a point, which makes the queries of one whisk several times faster."""

    def __init__(self, wall, circles, polygons):
        self.wall_circle = wall if isinstance(wall, Circle) else None
        self.wall_polygon = wall if isinstance(wall, Polygon) else None
        self.circles = list(circles)
        self.polygons = list(polygons)
        self.c_center = np.array([c.center for c in circles], float).reshape(-1, 2)
        self.c_radius = np.array([c.radius for c in circles], float)
        edges = [p.edges for p in polygons]
        self.p_q0 = np.concatenate([q for q, _ in edges]) if edges else np.zeros((0, 2))
        self.p_e = np.concatenate([e for _, e in edges]) if edges else np.zeros((0, 2))
        self.p_index = (
            np.concatenate([np.full(len(p.vertices), j) for j, p in enumerate(polygons)])
            if polygons
            else np.zeros(0, dtype=int)
        )
        self.n_polys = len(polygons)
        # Bounding circle of each polygon, for culling.
        self.p_center = np.array([p.vertices.mean(0) for p in polygons]).reshape(-1, 2)
        self.p_radius = np.array(
            [np.hypot(*(p.vertices - p.vertices.mean(0)).T).max() for p in polygons], float
        )
        if self.wall_polygon is not None:
            self.w_q0, self.w_e = self.wall_polygon.edges
            self.w_index = np.zeros(len(self.w_q0), dtype=int)

    @property
    def empty(self) -> bool:
        return (
            self.wall_circle is None
            and self.wall_polygon is None
            and not (self.circles or self.polygons)
        )

    def near(self, point, radius: float) -> Solids:
        """The shapes that may lie within ``radius`` of ``point`` (``(2,)``, in free space)."""
        point = np.asarray(point, float)
        wall = None
        if self.wall_circle is not None:
            far = np.hypot(*(point - self.wall_circle.center)) + radius
            wall = self.wall_circle if far >= self.wall_circle.radius else None
        elif self.wall_polygon is not None:
            d = point_segment_distance(point, self.w_q0, self.w_e).min()
            wall = self.wall_polygon if d <= radius else None
        return Solids(wall, *self._obstacles_near(point, radius))

    def _obstacles_near(self, point, radius: float) -> tuple[list, list]:
        """The circles and polygons whose bounding circles come within ``radius`` of ``point``."""
        dc = np.hypot(*(self.c_center - point).T) - self.c_radius
        dp = np.hypot(*(self.p_center - point).T) - self.p_radius
        circles = [self.circles[i] for i in np.flatnonzero(dc <= radius)]
        polys = [self.polygons[i] for i in np.flatnonzero(dp <= radius)]
        return circles, polys

    def _tiled_is_solid(self, pts) -> np.ndarray:
        """:meth:`is_solid` tile by tile: a point can only be inside an obstacle whose bounding
        circle reaches its tile, so each tile's points are tested against those alone."""
        flat = pts.reshape(-1, 2)
        wall = self.wall_circle if self.wall_circle is not None else self.wall_polygon
        solid = Solids(wall, [], []).is_solid(flat)
        keys = np.floor(flat / _TILE_M).astype(np.int64)
        tiles, which = np.unique(keys, axis=0, return_inverse=True)
        order = np.argsort(which.ravel(), kind="stable")
        bounds = np.cumsum(np.bincount(which.ravel(), minlength=len(tiles)))[:-1]
        for tile, idx in zip(tiles, np.split(order, bounds), strict=True):
            centre = (tile + 0.5) * _TILE_M
            near = Solids(None, *self._obstacles_near(centre, _TILE_M * np.sqrt(0.5)))
            if not near.empty:
                solid[idx] |= near.is_solid(flat[idx])
        return solid.reshape(pts.shape[:-1])

    def first_hit(self, p0, p1) -> np.ndarray:
        """First ``t`` in [0, 1] at which ``p0 + t (p1 - p0)`` enters solid space (an obstacle or
        beyond the wall); ``(...)`` for ``p0``, ``p1`` of shape ``(..., 2)``; ``inf`` if none.

        Exact: segment-circle roots and segment-edge crossings, the smallest over all shapes.
        A segment starting in solid space hits at ``t = 0``.
        """
        p0 = np.asarray(p0, float)
        p1 = np.asarray(p1, float)
        shape = np.broadcast_shapes(p0.shape, p1.shape)[:-1]
        best = np.full(shape, _NO_HIT)
        if self.wall_circle is not None:
            w = self.wall_circle
            t = segment_circle_exit(p0, p1, w.center, np.array([w.radius]))
            best = np.minimum(best, t[..., 0])
        elif self.wall_polygon is not None:
            t = segment_edges_hit(p0, p1, self.w_q0, self.w_e)
            best = np.minimum(best, t.min(-1))
            outside = ~points_in_polygon(p0, self.w_q0, self.w_e, self.w_index, 1)[..., 0]
            best = np.where(outside, 0.0, best)
        if len(self.c_radius):
            t = segment_circle_entry(p0, p1, self.c_center, self.c_radius)
            best = np.minimum(best, t.min(-1))
        if self.n_polys:
            t = segment_edges_hit(p0, p1, self.p_q0, self.p_e)
            best = np.minimum(best, t.min(-1))
            inside = points_in_polygon(p0, self.p_q0, self.p_e, self.p_index, self.n_polys)
            best = np.where(inside.any(-1), 0.0, best)
        return best

    def is_solid(self, points) -> np.ndarray:
        """``(...)`` bool: the point is inside an obstacle or outside the wall (not free)."""
        pts = np.asarray(points, float)
        if self.n_polys > _TILED_ABOVE and pts.size > 32:
            return self._tiled_is_solid(pts)
        solid = np.zeros(pts.shape[:-1], dtype=bool)
        if self.wall_circle is not None:
            w = self.wall_circle
            solid |= np.sum((pts - w.center) ** 2, -1) > w.radius**2
        elif self.wall_polygon is not None:
            solid |= ~points_in_polygon(pts, self.w_q0, self.w_e, self.w_index, 1)[..., 0]
        if len(self.c_radius):
            d2 = np.sum((pts[..., None, :] - self.c_center) ** 2, -1)
            solid |= (d2 < self.c_radius**2).any(-1)
        if self.n_polys:
            inside = points_in_polygon(pts, self.p_q0, self.p_e, self.p_index, self.n_polys)
            solid |= inside.any(-1)
        return solid

    def clearance(self, points) -> np.ndarray:
        """Signed distance ``(...)`` from each point to the boundary of solid space: positive in
        free space, negative inside an obstacle or beyond the wall (metres); ``inf`` with no
        shapes."""
        pts = np.asarray(points, float)
        dist = np.full(pts.shape[:-1], np.inf)
        if self.wall_circle is not None:
            w = self.wall_circle
            dist = np.abs(w.radius - np.sqrt(np.sum((pts - w.center) ** 2, -1)))
        elif self.wall_polygon is not None:
            dist = point_segment_distance(pts, self.w_q0, self.w_e).min(-1)
        if len(self.c_radius):
            d = np.sqrt(np.sum((pts[..., None, :] - self.c_center) ** 2, -1)) - self.c_radius
            dist = np.minimum(dist, np.abs(d).min(-1))
        if self.n_polys:
            d = point_segment_distance(pts, self.p_q0, self.p_e)
            dist = np.minimum(dist, d.min(-1))
        return np.where(self.is_solid(pts), -dist, dist)


# ---------------------------------------------------------------- the arena
@dataclass(frozen=True)
class Arena:
    """A wall (free inside) and solid obstacles. Query methods take arrays of any leading shape;
    :meth:`near` gives the same queries restricted to the shapes near a point."""

    name: str
    wall: Shape
    obstacles: tuple[Shape, ...] = ()
    start: np.ndarray | None = None  # (3,) x, y (m), theta (rad), or None
    meta: dict = field(default_factory=dict)
    odometry: dict | None = None  # the robot's odometry noise in this world; None: per-whisk

    def __post_init__(self):
        circles = [o for o in self.obstacles if isinstance(o, Circle)]
        polys = [o for o in self.obstacles if isinstance(o, Polygon)]
        object.__setattr__(self, "solids", Solids(self.wall, circles, polys))

    def near(self, point, radius: float) -> Solids:
        """Solid space within ``radius`` of ``point`` (a free point): its ``first_hit``,
        ``is_solid`` and ``clearance`` agree with the arena's for segments and points within
        ``radius`` of ``point`` (``clearance`` where it is below ``radius``)."""
        return self.solids.near(point, radius)

    def first_hit(self, p0, p1) -> np.ndarray:
        """See :meth:`Solids.first_hit`."""
        return self.solids.first_hit(p0, p1)

    def is_solid(self, points) -> np.ndarray:
        """See :meth:`Solids.is_solid`."""
        return self.solids.is_solid(points)

    def clearance(self, points) -> np.ndarray:
        """See :meth:`Solids.clearance`."""
        return self.solids.clearance(points)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(xmin, xmax, ymin, ymax)`` of the wall."""
        if isinstance(self.wall, Circle):
            (cx, cy), r = self.wall.center, self.wall.radius
            return (cx - r, cx + r, cy - r, cy + r)
        v = self.wall.vertices
        return (v[:, 0].min(), v[:, 0].max(), v[:, 1].min(), v[:, 1].max())

    def free_cells(self, cell: float) -> np.ndarray:
        """Centres ``(K, 2)`` of the ``cell``-metre grid cells (aligned at the bounds' corner)
        whose centre is free."""
        x0, x1, y0, y1 = self.bounds
        xs = np.arange(x0 + cell / 2, x1, cell)
        ys = np.arange(y0 + cell / 2, y1, cell)
        grid = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
        return grid[~self.is_solid(grid)]

    def part(self, which: str) -> Arena:
        """One part of the arena on its own: ``"wall"`` (the wall, no obstacles), or
        ``"circles"`` / ``"polygons"`` (only those obstacles, the wall moved 1 km away), so that
        its :meth:`clearance` is the distance to that part alone."""
        if which == "wall":
            return Arena(f"{self.name}:wall", self.wall)
        if which not in ("circles", "polygons"):
            raise TslamError(f"arena part {which!r}: use wall, circles or polygons")
        keep = tuple(o for o in self.obstacles if isinstance(o, Circle) == (which == "circles"))
        return Arena(f"{self.name}:{which}", Circle(np.zeros(2), 1e3), keep)

    # ------------------------------------------------------------ file form
    def to_dict(self) -> dict:
        d = {
            "name": self.name,
            "wall": self.wall.to_dict(),
            "obstacles": [o.to_dict() for o in self.obstacles],
            "meta": self.meta,
        }
        if self.start is not None:
            d["start"] = [
                float(self.start[0]),
                float(self.start[1]),
                float(np.degrees(self.start[2])),
            ]
        if self.odometry is not None:
            d["odometry"] = dict(self.odometry)
        return d

    @classmethod
    def from_dict(cls, d: dict, source: str = "<dict>") -> Arena:
        """Build an arena from its file form; a missing or bad field names itself."""
        if not isinstance(d, dict):
            raise FormatError(source, "an arena must be a JSON object")
        if not isinstance(d.get("name"), str):
            raise FormatError(source, "field 'name' (a string) is missing")
        if "wall" not in d:
            raise FormatError(source, "field 'wall' is missing")
        wall = _shape_from_dict(d["wall"], source, "wall")
        obstacles = d.get("obstacles", [])
        if not isinstance(obstacles, list):
            raise FormatError(source, "field 'obstacles' must be a list")
        shapes = tuple(
            _shape_from_dict(o, source, f"obstacles[{i}]") for i, o in enumerate(obstacles)
        )
        start = d.get("start")
        if start is not None:
            if not _numbers(start, 3):
                raise FormatError(source, f"start must be [x_m, y_m, heading_deg], got {start!r}")
            start = np.array([start[0], start[1], np.radians(start[2])], float)
        meta = d.get("meta", {})
        if not isinstance(meta, dict):
            raise FormatError(source, "field 'meta' must be an object")
        odometry = _odometry_from_dict(d.get("odometry"), source)
        arena = cls(
            name=d["name"],
            wall=wall,
            obstacles=shapes,
            start=start,
            meta=dict(meta),
            odometry=odometry,
        )
        if start is not None and arena.is_solid(start[:2]):
            raise FormatError(source, f"start {d['start']!r} is not in free space")
        return arena


def _odometry_from_dict(d, source: str) -> dict | None:
    """The optional ``odometry`` field: ``{"model": "per-whisk"}`` or ``{"model": "motion",
    "alpha": [a1, a2, a3, a4]}`` (alpha optional: the simulator's Shrewbot calibration)."""
    if d is None:
        return None
    if not isinstance(d, dict) or d.get("model") not in ("per-whisk", "motion"):
        raise FormatError(
            source, f"odometry must be {{'model': 'per-whisk' or 'motion', ...}}, got {d!r}"
        )
    unknown = set(d) - {"model", "alpha", "note"}
    if unknown:
        raise FormatError(source, f"odometry: unknown fields {sorted(unknown)}")
    if "alpha" in d and not (_numbers(d["alpha"], 4) and min(d["alpha"]) >= 0):
        raise FormatError(
            source, f"odometry.alpha must be four numbers >= 0 (alpha1..alpha4), got {d['alpha']!r}"
        )
    return dict(d)


def _numbers(value, n=None) -> bool:
    return (
        isinstance(value, list)
        and (n is None or len(value) == n)
        and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        and all(np.isfinite(v) for v in value)
    )


def _positive(value) -> bool:
    return (
        isinstance(value, int | float)
        and not isinstance(value, bool)
        and np.isfinite(value)
        and value > 0
    )


def _shape_from_dict(d, source: str, where: str) -> Shape:
    if not isinstance(d, dict):
        raise FormatError(source, f"{where} must be an object")
    kind = d.get("type")
    if kind == "circle":
        if not _numbers(d.get("center"), 2):
            raise FormatError(
                source, f"{where}.center must be [x, y] in metres, got {d.get('center')!r}"
            )
        if not _positive(d.get("radius")):
            raise FormatError(
                source, f"{where}.radius must be a positive number, got {d.get('radius')!r}"
            )
        return Circle(np.array(d["center"], float), float(d["radius"]))
    if kind == "box":
        if not _numbers(d.get("center"), 2):
            raise FormatError(
                source, f"{where}.center must be [x, y] in metres, got {d.get('center')!r}"
            )
        size = d.get("size")
        if not (_numbers(size, 2) and all(s > 0 for s in size)):
            raise FormatError(
                source, f"{where}.size must be [width, height] > 0 in metres, got {size!r}"
            )
        angle = d.get("angle_deg", 0.0)
        if not _numbers([angle], 1):
            raise FormatError(source, f"{where}.angle_deg must be a number, got {angle!r}")
        hw, hh = size[0] / 2, size[1] / 2
        corners = np.array([[-hw, -hh], [hw, -hh], [hw, hh], [-hw, hh]])
        c, s = np.cos(np.radians(angle)), np.sin(np.radians(angle))
        rot = np.array([[c, -s], [s, c]])
        return Polygon(corners @ rot.T + np.array(d["center"], float))
    if kind == "polygon":
        verts = d.get("vertices")
        if not (isinstance(verts, list) and len(verts) >= 3 and all(_numbers(v, 2) for v in verts)):
            raise FormatError(
                source, f"{where}.vertices must be a list of at least 3 [x, y] points in metres"
            )
        v = np.array(verts, float)
        area = 0.5 * np.sum(_cross(v, np.roll(v, -1, 0)))
        if abs(area) < 1e-12:
            raise FormatError(source, f"{where}.vertices enclose no area")
        return Polygon(v)
    raise FormatError(source, f"{where}.type must be 'circle', 'box' or 'polygon', got {kind!r}")


def load_arena(name_or_path) -> Arena:
    """A packaged arena by name (``shrewbot-arena``, ``square-arena``, ... see
    :func:`packaged_arenas`), a packaged occupancy map by name (``tslam/data/maps/<name>.yaml``),
    an arena JSON file or a map_server YAML file by path, or an :class:`Arena` (returned as is)."""
    if isinstance(name_or_path, Arena):
        return name_or_path
    from tslam.robot import occupancy_map

    path = Path(str(name_or_path))
    packaged_map = resources.files("tslam") / "data" / "maps" / f"{name_or_path}.yaml"
    if path.suffix in (".yaml", ".yml"):
        return occupancy_map.load_map_arena(path)
    if path.suffix != ".json" and not path.exists() and packaged_map.is_file():
        with resources.as_file(packaged_map) as map_path:
            return occupancy_map.load_map_arena(map_path)
    data, source = datafile.read_json(name_or_path, "arenas", "arena")
    return Arena.from_dict(data, source)


def packaged_arenas() -> list[str]:
    return datafile.packaged("arenas")


def packaged_maps() -> list[str]:
    """The names of the packaged occupancy maps (``tslam/data/maps/*.yaml``), sorted."""
    where = resources.files("tslam") / "data" / "maps"
    if not where.is_dir():
        return []
    return sorted(p.name[:-5] for p in where.iterdir() if p.name.endswith(".yaml"))
