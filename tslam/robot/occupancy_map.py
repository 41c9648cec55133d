"""Worlds from occupancy maps in the ROS ``map_server`` format: a floor plan as a tactile world.

A map is an image (PGM or PNG) and a YAML file beside it::

    image: intel-lab.pgm        # relative to the YAML file
    resolution: 0.05            # metres per pixel
    origin: [-13.53, -23.72, 0] # the world pose of the lower-left pixel's corner (yaw must be 0)
    negate: 0                   # 0: white is free, black is occupied
    occupied_thresh: 0.65
    free_thresh: 0.196
    tslam_start: [1.0, 2.0, 90] # optional, ours (map_server ignores it): x, y (m), heading (deg)
    tslam_odometry: {model: motion}  # optional, ours: the robot's odometry noise in this world

A pixel's occupancy is ``p = (255 - v) / 255`` (``v / 255`` with ``negate: 1``; a colour pixel
is the mean of its channels); it is occupied when ``p > occupied_thresh``, free when ``p <
free_thresh``, and unknown otherwise, as map_server's trinary mode reads it. For touch, unknown
is solid: a whisker cannot tell it from a wall, and the head must not go where the map has never
seen free floor.

:func:`arena_from_grid` turns the solid cells into an :class:`tslam.robot.arena.Arena`: the
map's outline is the wall and each maximal run of solid cells, merged with identical runs in the
rows above it, is one rectangle. The physics is then the exact geometry of those cell edges, so
contacts lie on the boundary of the occupied cells.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tslam.errors import FormatError, TslamError
from tslam.robot.arena import Arena, Polygon, _odometry_from_dict

#: map_server's usual thresholds, used when writing a map.
OCCUPIED_THRESH = 0.65
FREE_THRESH = 0.196


@dataclass(frozen=True)
class OccupancyMap:
    """A map read from map_server files: ``solid[iy, ix]`` is true where cell ``(ix, iy)`` is
    occupied or unknown, row 0 at the bottom (``origin`` y), cell ``(ix, iy)`` covering
    ``origin + resolution * ([ix, ix + 1), [iy, iy + 1))`` (world metres)."""

    name: str
    solid: np.ndarray  # (rows, cols) bool
    resolution: float  # metres per cell
    origin: np.ndarray  # (2,) metres, the lower-left corner of cell (0, 0)
    start: np.ndarray | None = None  # (3,) x, y (m), theta (rad)
    odometry: dict | None = None
    meta: dict | None = None


def solid_rectangles(solid) -> np.ndarray:
    """Rectangles ``(K, 4)`` ``[ix0, iy0, ix1, iy1]`` (cell indexes, ``ix1``/``iy1`` exclusive)
    covering the true cells of ``solid[iy, ix]`` exactly, without overlap: each row's maximal
    runs, a run extended upwards while the next row has the same run."""
    solid = np.asarray(solid, bool)
    rows, cols = solid.shape
    open_runs: dict[tuple[int, int], int] = {}  # (ix0, ix1) -> the row it started in
    rects = []
    for iy in range(rows + 1):
        runs = set()
        if iy < rows:
            padded = np.concatenate([[False], solid[iy], [False]])
            edges = np.flatnonzero(padded[1:] != padded[:-1])
            runs = {(int(a), int(b)) for a, b in zip(edges[0::2], edges[1::2], strict=True)}
        for run in [r for r in open_runs if r not in runs]:
            rects.append([run[0], open_runs.pop(run), run[1], iy])
        for run in runs:
            open_runs.setdefault(run, iy)
    rects.sort(key=lambda r: (r[1], r[0]))
    return np.array(rects, dtype=np.int64).reshape(-1, 4)


def arena_from_grid(occupancy: OccupancyMap) -> Arena:
    """The tactile world of a map: its outline as the wall, its solid cells as rectangles."""
    res = float(occupancy.resolution)
    x0, y0 = (float(v) for v in occupancy.origin)
    rows, cols = occupancy.solid.shape
    outline = np.array(
        [[x0, y0], [x0 + cols * res, y0], [x0 + cols * res, y0 + rows * res], [x0, y0 + rows * res]]
    )
    boxes = []
    for ix0, iy0, ix1, iy1 in solid_rectangles(occupancy.solid):
        xa, xb = x0 + ix0 * res, x0 + ix1 * res
        ya, yb = y0 + iy0 * res, y0 + iy1 * res
        boxes.append(Polygon(np.array([[xa, ya], [xb, ya], [xb, yb], [xa, yb]])))
    meta = dict(occupancy.meta or {})
    meta.update(map_resolution_m=res, map_cells=[int(rows), int(cols)])
    arena = Arena(
        name=occupancy.name,
        wall=Polygon(outline),
        obstacles=tuple(boxes),
        start=occupancy.start,
        meta=meta,
        odometry=occupancy.odometry,
    )
    if occupancy.start is not None and arena.is_solid(occupancy.start[:2]):
        raise TslamError(f"map {occupancy.name!r}: the start {occupancy.start} is not free")
    return arena


def _read_image(path: Path) -> np.ndarray:
    """The image's grey values ``(rows, cols)`` in 0..255, row 0 at the top."""
    try:
        from PIL import Image
    except ImportError:  # pragma: no cover - Pillow comes with matplotlib
        raise TslamError("reading a map image needs Pillow (pip install pillow)") from None
    try:
        with Image.open(path) as img:
            values = np.asarray(img)
    except OSError as exc:
        raise TslamError(f"cannot read map image {path}: {exc}") from None
    values = values.astype(float)
    if values.ndim == 3:
        values = values[..., : min(3, values.shape[2])].mean(-1)
    return values


def read_map(yaml_path) -> OccupancyMap:
    """An :class:`OccupancyMap` from a map_server YAML file and the image it names."""
    import yaml

    path = Path(yaml_path)
    try:
        spec = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise TslamError(f"cannot read map {path}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise FormatError(str(path), f"not valid YAML ({exc})") from None
    if not isinstance(spec, dict):
        raise FormatError(str(path), "a map YAML must be a mapping")
    for key in ("image", "resolution", "origin"):
        if key not in spec:
            raise FormatError(str(path), f"field {key!r} is missing")
    res = spec["resolution"]
    if not (isinstance(res, int | float) and res > 0):
        raise FormatError(str(path), f"resolution must be a number > 0, got {res!r}")
    origin = spec["origin"]
    if not (isinstance(origin, list) and len(origin) == 3):
        raise FormatError(str(path), f"origin must be [x, y, yaw], got {origin!r}")
    if float(origin[2]) != 0.0:
        raise FormatError(str(path), f"origin yaw must be 0 (a rotated map), got {origin[2]!r}")
    occupied_thresh = float(spec.get("occupied_thresh", OCCUPIED_THRESH))
    free_thresh = float(spec.get("free_thresh", FREE_THRESH))
    if not 0.0 <= free_thresh <= occupied_thresh <= 1.0:
        raise FormatError(
            str(path),
            f"need 0 <= free_thresh <= occupied_thresh <= 1, got {free_thresh}, {occupied_thresh}",
        )
    negate = int(spec.get("negate", 0))
    if negate not in (0, 1):
        raise FormatError(str(path), f"negate must be 0 or 1, got {spec.get('negate')!r}")
    odometry = _odometry_from_dict(spec.get("tslam_odometry"), str(path))
    values = _read_image(path.parent / str(spec["image"]))
    p = values / 255.0 if negate else (255.0 - values) / 255.0
    free = p < free_thresh
    start = spec.get("tslam_start")
    if start is not None:
        numbers = isinstance(start, list) and all(isinstance(v, int | float) for v in start)
        if not (numbers and len(start) == 3):
            raise FormatError(str(path), f"tslam_start must be [x, y, heading_deg], got {start!r}")
        start = np.array([start[0], start[1], np.radians(start[2])], float)
    return OccupancyMap(
        name=path.stem,
        solid=~free[::-1],
        resolution=float(res),
        origin=np.array(origin[:2], float),
        start=start,
        odometry=odometry,
        meta={"source": f"map_server map {path.name}", **dict(spec.get("tslam_meta") or {})},
    )


def load_map_arena(yaml_path) -> Arena:
    """The tactile world of a map_server map (see the module docstring)."""
    return arena_from_grid(read_map(yaml_path))


def rasterise(arena: Arena, resolution: float, margin_cells: int = 1) -> OccupancyMap:
    """An arena drawn as a map: a cell is solid when its centre is solid; the map covers the
    wall's bounds and ``margin_cells`` more on each side (outside the wall: solid)."""
    x0, x1, y0, y1 = arena.bounds
    origin = np.array([x0, y0]) - margin_cells * resolution
    cols = int(np.ceil((x1 - x0) / resolution)) + 2 * margin_cells
    rows = int(np.ceil((y1 - y0) / resolution)) + 2 * margin_cells
    xs = origin[0] + (np.arange(cols) + 0.5) * resolution
    ys = origin[1] + (np.arange(rows) + 0.5) * resolution
    centres = np.stack(np.meshgrid(xs, ys), -1)
    return OccupancyMap(
        name=f"{arena.name}-map",
        solid=arena.is_solid(centres),
        resolution=float(resolution),
        origin=origin,
        start=arena.start,
        odometry=arena.odometry,
    )


def write_map(occupancy: OccupancyMap, yaml_path, unknown=None, meta: dict | None = None) -> Path:
    """Write ``occupancy`` as map_server files: ``yaml_path`` and a PGM beside it (free 254,
    occupied 0, and 205, unknown, where ``unknown[iy, ix]`` is true). Returns the YAML path."""
    path = Path(yaml_path)
    solid = np.asarray(occupancy.solid, bool)
    grey = np.where(solid, 0, 254).astype(np.uint8)
    if unknown is not None:
        grey[np.asarray(unknown, bool)] = 205
    image = path.with_suffix(".pgm")
    rows, cols = grey.shape
    image.write_bytes(f"P5\n{cols} {rows}\n255\n".encode() + grey[::-1].tobytes())
    lines = [
        f"image: {image.name}",
        f"resolution: {occupancy.resolution!r}",
        f"origin: [{float(occupancy.origin[0])!r}, {float(occupancy.origin[1])!r}, 0.0]",
        "negate: 0",
        f"occupied_thresh: {OCCUPIED_THRESH}",
        f"free_thresh: {FREE_THRESH}",
    ]
    if occupancy.start is not None:
        s = occupancy.start
        x, y, heading = float(s[0]), float(s[1]), float(np.degrees(s[2]))
        lines.append(f"tslam_start: [{x!r}, {y!r}, {heading!r}]")
    import yaml

    if occupancy.odometry is not None:
        odometry = {"tslam_odometry": dict(occupancy.odometry)}
        lines.append(yaml.safe_dump(odometry, default_flow_style=None, sort_keys=True).rstrip())
    if meta:
        lines.append(yaml.safe_dump({"tslam_meta": meta}, sort_keys=True).rstrip())
    path.write_text("\n".join(lines) + "\n")
    return path
