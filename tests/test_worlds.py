"""Worlds: the polygonal rooms, the building, and occupancy maps in the map_server format."""

import numpy as np
import pytest
from scipy import ndimage

from tslam import geometry
from tslam.errors import FormatError, TslamError
from tslam.robot import occupancy_map, physics
from tslam.robot.arena import Arena, load_arena, packaged_maps
from tslam.robot.array import load_array

NEW_WORLDS = ["l-room", "hex-room", "building"]
ALPHA_CHOICE = {"model": "motion", "alpha": [0.001, 0.1, 0.0, 1e-05]}


def free_components(arena: Arena, cell: float, clearance: float) -> tuple[np.ndarray, int]:
    """Labels of the connected free cells whose centres are at least ``clearance`` from solid
    space (where the head's centre can be), and their count."""
    x0, x1, y0, y1 = arena.bounds
    xs = np.arange(x0 + cell / 2, x1, cell)
    ys = np.arange(y0 + cell / 2, y1, cell)
    centres = np.stack(np.meshgrid(xs, ys), -1)
    return ndimage.label(arena.clearance(centres) >= clearance)


@pytest.mark.parametrize("name", NEW_WORLDS)
def test_new_worlds_are_polygonal_with_the_motion_odometry_and_a_free_start(name):
    arena = load_arena(name)
    assert arena.odometry == {"model": "motion"}
    assert hasattr(arena.wall, "vertices")
    if name != "building":  # the rooms are polygons only; the building has round furniture
        assert all(hasattr(o, "vertices") for o in arena.obstacles)
    circles = physics.footprint(load_array("shrewbot"))
    assert physics.pose_is_free(arena, circles, arena.start)
    assert Arena.from_dict(arena.to_dict()).to_dict() == arena.to_dict()


def test_the_building_is_one_connected_floor_of_rooms_off_a_corridor():
    arena = load_arena("building")
    x0, x1, y0, y1 = arena.bounds
    assert x1 - x0 >= 8.0 and y1 - y0 >= 8.0
    # With the head's width (0.07 m either side) every room is reachable through a doorway.
    labels, count = free_components(arena, 0.05, 0.07)
    assert count == 1
    # Without the doorways the floor falls apart into the corridor and the five rooms: close
    # every gap narrower than 1 m by asking for 0.45 m of clearance (the corridor is 0.9 m).
    _, rooms = free_components(arena, 0.05, 0.45)
    assert rooms >= 5
    corridor = [[x, 4.0] for x in np.arange(0.3, 8.8, 0.1)]
    assert not arena.is_solid(np.array(corridor)).any()


def test_solid_rectangles_cover_the_cells_exactly_once():
    rng = np.random.default_rng(3)
    solid = rng.random((23, 31)) < 0.4
    solid[5:15, 4:20] = True  # a big block, which should merge into few rectangles
    count = np.zeros(solid.shape, int)
    rects = occupancy_map.solid_rectangles(solid)
    for ix0, iy0, ix1, iy1 in rects:
        count[iy0:iy1, ix0:ix1] += 1
    np.testing.assert_array_equal(count, solid.astype(int))
    assert len(rects) < solid.sum() / 2


def test_a_map_round_trips_through_its_files(tmp_path):
    arena = load_arena("l-room")
    drawn = occupancy_map.rasterise(arena, 0.02)
    path = occupancy_map.write_map(drawn, tmp_path / "room.yaml")
    again = occupancy_map.read_map(path)
    np.testing.assert_array_equal(again.solid, drawn.solid)
    assert again.resolution == 0.02
    np.testing.assert_allclose(again.origin, drawn.origin)
    np.testing.assert_allclose(again.start, arena.start)
    assert again.odometry == {"model": "motion"}
    with_alpha = occupancy_map.OccupancyMap(**{**drawn.__dict__, "odometry": ALPHA_CHOICE})
    path = occupancy_map.write_map(with_alpha, tmp_path / "alpha.yaml")
    assert occupancy_map.read_map(path).odometry == ALPHA_CHOICE


def test_map_server_semantics_negate_thresholds_and_unknown_as_solid(tmp_path):
    from PIL import Image

    # One row, left to right: white (free), grey 205 (unknown), black (occupied), light grey
    # 230 (p = 0.098: free), dark grey 60 (p = 0.76: occupied).
    row = np.array([[255, 205, 0, 230, 60]], np.uint8)
    Image.fromarray(row).save(tmp_path / "row.png")
    yaml = "image: row.png\nresolution: 0.1\norigin: [1.0, 2.0, 0.0]\n"
    (tmp_path / "plain.yaml").write_text(yaml + "negate: 0\n")
    (tmp_path / "negated.yaml").write_text(yaml + "negate: 1\n")
    plain = occupancy_map.read_map(tmp_path / "plain.yaml")
    np.testing.assert_array_equal(plain.solid[0], [False, True, True, False, True])
    negated = occupancy_map.read_map(tmp_path / "negated.yaml")
    np.testing.assert_array_equal(negated.solid[0], [True, True, False, True, True])
    arena = occupancy_map.arena_from_grid(plain)
    assert arena.bounds == (1.0, 1.5, 2.0, 2.1)
    assert not arena.is_solid(np.array([1.05, 2.05])) and arena.is_solid(np.array([1.15, 2.05]))
    assert not arena.is_solid(np.array([1.35, 2.05]))


def test_bad_map_files_are_named(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("image: none.pgm\nresolution: 0.05\n")
    with pytest.raises(FormatError, match="'origin' is missing"):
        occupancy_map.read_map(bad)
    bad.write_text("image: none.pgm\nresolution: 0.05\norigin: [0, 0, 0.5]\n")
    with pytest.raises(FormatError, match="yaw must be 0"):
        occupancy_map.read_map(bad)
    bad.write_text("image: none.pgm\nresolution: -1\norigin: [0, 0, 0]\n")
    with pytest.raises(FormatError, match="resolution must be a number > 0"):
        occupancy_map.read_map(bad)
    bad.write_text("image: none.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    with pytest.raises(TslamError, match="cannot read map image"):
        occupancy_map.read_map(bad)
    bad.write_text("image: none.pgm\nresolution: 0.05\norigin: [0, 0, 0]\ntslam_odometry: gps\n")
    with pytest.raises(FormatError, match="odometry must be"):
        occupancy_map.read_map(bad)


@pytest.mark.parametrize("resolution", [0.01, 0.005])
def test_a_map_drawn_from_a_polygon_arena_gives_its_contacts_to_the_map_resolution(resolution):
    arena = load_arena("l-room")
    world = occupancy_map.arena_from_grid(occupancy_map.rasterise(arena, resolution))
    array = load_array("shrewbot")
    circles = physics.footprint(array)
    rng = np.random.default_rng(11)
    noiseless = physics.SensorNoise.noiseless()
    agree = both = 0
    worst = 0.0
    for _ in range(60):
        while True:  # a free pose near a surface, so that most whiskers touch
            x0, x1, y0, y1 = arena.bounds
            pose = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(-np.pi, np.pi)])
            if physics.pose_is_free(arena, circles, pose, gap=2 * resolution) and (
                arena.clearance(pose[:2]) < 0.10
            ):
                break
        a = physics.whisk(arena, array, pose, np.random.default_rng(0), noiseless)
        m = physics.whisk(world, array, pose, np.random.default_rng(0), noiseless)
        agree += int((a.contact == m.contact).sum())
        hit = a.contact & m.contact
        both += int(hit.sum())
        if hit.any():
            # Each contact of the map world lies on the polygon arena's surface, to within the
            # map's resolution.
            pts = geometry.transform_points(pose, m.contact_true[hit])
            worst = max(worst, float(np.abs(arena.clearance(pts)).max()))
    n = 60 * array.n_whiskers
    assert both > n / 4
    assert agree >= 0.98 * n  # measured: 99.4 % at 10 mm, 100 % at 5 mm
    # A map cell is solid when its centre is, so its edges lie within half a diagonal of the
    # true surface (measured: 6.3 mm at 10 mm, 3.0 mm at 5 mm).
    assert worst <= resolution / np.sqrt(2)


def test_the_packaged_intel_map_is_a_world_the_head_fits_in():
    assert "intel-lab" in packaged_maps()
    arena = load_arena("intel-lab")
    assert arena.odometry == {"model": "motion"}
    circles = physics.footprint(load_array("shrewbot"))
    assert physics.pose_is_free(arena, circles, arena.start)
    x0, x1, y0, y1 = arena.bounds
    assert x1 - x0 > 25 and y1 - y0 > 25


def test_a_bad_odometry_choice_in_an_arena_file_is_named():
    d = load_arena("l-room").to_dict()
    with pytest.raises(FormatError, match="odometry must be"):
        Arena.from_dict({**d, "odometry": {"model": "gps"}})
    with pytest.raises(FormatError, match="odometry.alpha must be four numbers"):
        Arena.from_dict({**d, "odometry": {"model": "motion", "alpha": [0.1, -1, 0, 0]}})


def winding_inside(point, vertices) -> bool:
    """A plain-loop oracle: the winding number of a polygon about a point is not zero."""
    angle = 0.0
    for a, b in zip(vertices, np.roll(vertices, -1, 0), strict=True):
        u, v = a - point, b - point
        angle += np.arctan2(u[0] * v[1] - u[1] * v[0], u @ v)
    return abs(angle) > np.pi


@pytest.mark.parametrize("name", ["hex-room", "l-room", "building"])
def test_points_level_with_a_vertex_are_inside_exactly_when_the_oracle_says(name):
    arena = load_arena(name)
    wall = arena.wall.vertices
    rng = np.random.default_rng(1)
    x0, x1, y0, y1 = arena.bounds
    # Every vertex height of every shape (where q0 + e rounding used to count two crossings),
    # and random heights.
    polygons = [o.vertices for o in arena.obstacles if hasattr(o, "vertices")]
    circles = [o for o in arena.obstacles if not hasattr(o, "vertices")]
    heights = np.concatenate([wall[:, 1], *[v[:, 1] for v in polygons], rng.uniform(y0, y1, 20)])
    xs = rng.uniform(x0 - 0.2, x1 + 0.2, size=(len(heights), 15))
    points = np.stack([xs, np.repeat(heights[:, None], 15, 1)], -1).reshape(-1, 2)
    solid = arena.is_solid(points)
    for p, s in zip(points, solid, strict=True):
        inside_obstacle = any(winding_inside(p, v) for v in polygons) or any(
            np.hypot(*(p - c.center)) < c.radius for c in circles
        )
        on_edge = np.abs(arena.clearance(p)) < 1e-9
        assert on_edge or s == (not winding_inside(p, wall) or inside_obstacle), p
