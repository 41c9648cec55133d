"""Whisk physics against geometry worked out by hand; the head never enters an obstacle; the
packaged arenas and arrays load and say what the spec says."""

import json

import numpy as np
import pytest

from tslam import geometry
from tslam.errors import FormatError, TslamError
from tslam.robot import physics, simulator
from tslam.robot.arena import (
    Arena,
    Circle,
    Polygon,
    load_arena,
    packaged_arenas,
    segment_circle_entry,
)
from tslam.robot.array import WhiskerArray, load_array, packaged_arrays

NOISELESS = physics.SensorNoise.noiseless()
BIG_WALL = {"type": "circle", "center": [0.0, 0.0], "radius": 10.0}


def one_whisker(length=0.2, sweep_deg=50.0, rest_deg=0.0, base=(0.0, 0.0)):
    """A single horizontal whisker whose base is at ``base`` (head frame)."""
    return WhiskerArray(
        name="one",
        base=np.array([[base[0], base[1], 0.1]]),
        rest_yaw=np.radians([rest_deg]),
        elevation=np.zeros(1),
        length=np.array([length]),
        sweep=np.radians([sweep_deg]),
    )


def arena_with(*obstacles, wall=BIG_WALL):
    return Arena.from_dict({"name": "t", "wall": wall, "obstacles": list(obstacles)})


def noiseless_whisk(arena, array, pose=(0.0, 0.0, 0.0)):
    return physics.whisk(arena, array, np.array(pose, float), np.random.default_rng(0), NOISELESS)


# A box whose face x = d faces the whisker (it spans y in [-1, 1], x in [d, d + 1]).
def wall_at(d):
    return {"type": "box", "center": [d + 0.5, 0.0], "size": [1.0, 2.0]}


@pytest.mark.parametrize("d", [0.14, 0.17, 0.19])
def test_tip_touches_a_wall_where_geometry_says(d):
    # Sweeping from -50 deg up, the tip (x = L cos a) first reaches x = d at a = -acos(d / L),
    # and it is the tip that touches: the true contact is (d, -sqrt(L^2 - d^2)).
    L = 0.2
    w = noiseless_whisk(arena_with(wall_at(d)), one_whisker(L))
    assert w.contact[0]
    expect = np.array([d, -np.sqrt(L**2 - d**2)])
    np.testing.assert_allclose(w.contact_true[0], expect, atol=2e-4)
    # The estimate is the tip at the measured angle; with no noise it is the same point.
    np.testing.assert_allclose(w.contact_est[0], expect, atol=2e-4)
    np.testing.assert_allclose(w.sweep_tips[0, -1], w.contact_est[0])
    # Ten swept tip points from -50 deg to the contact angle, all on the circle of radius L.
    assert w.sweep_tips.shape == (1, 10, 2)
    np.testing.assert_allclose(np.hypot(*w.sweep_tips[0].T), L)
    angles = np.degrees(np.arctan2(w.sweep_tips[0, :, 1], w.sweep_tips[0, :, 0]))
    np.testing.assert_allclose(angles[0], -50.0, atol=1e-9)
    np.testing.assert_allclose(angles[-1], -np.degrees(np.arccos(d / L)), atol=0.05)
    assert np.all(np.diff(angles) > 0)
    assert w.deflection[0] > 0


def test_wall_too_far_is_not_touched():
    w = noiseless_whisk(arena_with(wall_at(0.2001)), one_whisker(0.2))
    assert not w.contact[0]
    assert np.isnan(w.contact_est[0]).all() and np.isnan(w.contact_true[0]).all()
    assert w.deflection[0] == 0
    # A free whisk sweeps the whole +-50 deg.
    angles = np.degrees(np.arctan2(w.sweep_tips[0, :, 1], w.sweep_tips[0, :, 0]))
    np.testing.assert_allclose(angles[[0, -1]], [-50.0, 50.0], atol=1e-9)


def test_both_sides_protract_from_back_to_front_as_mirror_images():
    # Two whiskers at rest +-60 deg from mirrored bases, each with a box ahead of it on its own
    # side (mirrored boxes): both sweeps run from back to front (tip x grows along the sweep),
    # and every observation on the left is the mirror image (y -> -y) of the one on the right.
    pair = WhiskerArray(
        name="pair",
        base=np.array([[-0.02, 0.01, 0.1], [-0.02, -0.01, 0.1]]),
        rest_yaw=np.radians([60.0, -60.0]),
        elevation=np.zeros(2),
        length=np.array([0.15, 0.15]),
        sweep=np.radians([50.0, 50.0]),
    )
    np.testing.assert_array_equal(pair.protraction, [-1.0, 1.0])
    free = noiseless_whisk(arena_with(), pair)
    assert np.all(np.diff(free.sweep_tips[:, :, 0], axis=1) > 0)
    np.testing.assert_allclose(free.sweep_tips[0] * [1, -1], free.sweep_tips[1], atol=1e-12)
    boxes = [
        {"type": "box", "center": [0.08, side * 0.16], "size": [0.04, 0.08], "angle_deg": 0.0}
        for side in (1, -1)
    ]
    w = noiseless_whisk(arena_with(*boxes), pair)
    assert w.contact.all()
    # The first touch on the way forward is on each box's rear face (x = 0.06).
    np.testing.assert_allclose(w.contact_true[:, 0], 0.06, atol=2e-4)
    np.testing.assert_allclose(w.contact_true[0] * [1, -1], w.contact_true[1], atol=2e-4)
    np.testing.assert_allclose(w.contact_est[0] * [1, -1], w.contact_est[1], atol=2e-4)
    np.testing.assert_allclose(w.deflection[0], w.deflection[1])


def test_shaft_already_across_a_wall_touches_at_the_start_of_the_sweep():
    # d < L cos(50 deg): at -50 deg the shaft already crosses x = d, at (d, -d tan 50); the
    # tip estimate lies beyond the wall.
    d, L = 0.1, 0.2
    w = noiseless_whisk(arena_with(wall_at(d)), one_whisker(L))
    a = np.radians(-50.0)
    np.testing.assert_allclose(w.contact_true[0], [d, d * np.tan(a)], atol=1e-9)
    np.testing.assert_allclose(w.contact_est[0], [L * np.cos(a), L * np.sin(a)], atol=1e-9)
    assert w.contact_est[0, 0] > d


def test_shaft_touches_a_cylinder_tangentially():
    # A cylinder of radius r centred at distance D straight ahead, beyond reach of the tip's
    # circle from inside (D + r < L is false, D - r < L): the shaft first grazes it when its
    # distance from the centre, D |sin a|, falls to r, at a = -asin(r / D); the contact is the
    # foot of the perpendicular, D cos a along the shaft.
    D, r, L = 0.15, 0.03, 0.2
    arena = arena_with({"type": "circle", "center": [D, 0.0], "radius": r})
    w = noiseless_whisk(arena, one_whisker(L))
    a = -np.arcsin(r / D)
    foot = D * np.cos(a) * np.array([np.cos(a), np.sin(a)])
    # The angle is found to ~0.01 deg (the tip to 0.1 mm); at a grazing contact that small an
    # overshoot moves the entry point along the shaft by up to sqrt(2 r D da) ~ 1.3 mm.
    np.testing.assert_allclose(w.contact_est[0], L * np.array([np.cos(a), np.sin(a)]), atol=1e-4)
    np.testing.assert_allclose(w.contact_true[0], foot, atol=1.5e-3)
    np.testing.assert_allclose(np.hypot(*(w.contact_true[0] - [D, 0.0])), r, atol=1e-9)


def test_circular_wall_from_inside_at_a_pose():
    # A head at (x0, 0) facing +x inside a wall of radius R: the tip leaves the circle when
    # x0^2 + 2 x0 L cos a + L^2 = R^2. The whisk is done at a world pose, reported in the head
    # frame.
    R, L, x0 = 1.5, 0.2, 1.33  # a = -34 deg, inside the sweep
    arena = Arena.from_dict(
        {"name": "c", "wall": {"type": "circle", "center": [0, 0], "radius": R}}
    )
    pose = np.array([x0, 0.0, 0.0])
    w = noiseless_whisk(arena, one_whisker(L), pose)
    a = -np.arccos((R**2 - x0**2 - L**2) / (2 * x0 * L))
    expect = L * np.array([np.cos(a), np.sin(a)])
    np.testing.assert_allclose(w.contact_true[0], expect, atol=3e-4)
    world = geometry.transform_points(pose, w.contact_true[0])
    np.testing.assert_allclose(np.hypot(*world), R, atol=1e-9)
    # Rotating the whole scene (arena and pose) leaves the head-frame observation unchanged.
    turned = np.array([0.0, x0, np.pi / 2])
    w2 = noiseless_whisk(arena, one_whisker(L), turned)
    np.testing.assert_allclose(w2.contact_true[0], w.contact_true[0], atol=3e-4)


def test_no_contact_through_an_obstacle():
    # Alone, a wall at x = 0.15 is touched by the tip at -acos(0.75) = -41.4 deg. A small
    # cylinder (r = 1 cm) 8 cm out along -40 deg lies across the shaft at that angle: the
    # whisker now stops on the cylinder (grazing it at -40 - asin(1/8) = -47.2 deg) and never
    # reports the wall behind it.
    wall = noiseless_whisk(arena_with(wall_at(0.15)), one_whisker(0.2))
    np.testing.assert_allclose(wall.contact_true[0, 0], 0.15, atol=1e-9)
    centre = 0.08 * np.array([np.cos(np.radians(-40)), np.sin(np.radians(-40))])
    cylinder = {"type": "circle", "center": centre.tolist(), "radius": 0.01}
    w = noiseless_whisk(arena_with(wall_at(0.15), cylinder), one_whisker(0.2))
    c = w.contact_true[0]
    np.testing.assert_allclose(np.hypot(*(c - centre)), 0.01, atol=1e-9)  # on the cylinder
    angle = np.degrees(np.arctan2(*w.contact_est[0][::-1]))
    np.testing.assert_allclose(angle, -40.0 - np.degrees(np.arcsin(1 / 8)), atol=0.02)


def test_protraction_stops_at_first_contact_and_the_shaft_is_free_until_then():
    # In the cluttered arena at many poses: the shaft just before each contact angle is free,
    # and the segment from the base to the true contact meets nothing before the contact.
    arena = load_arena("cluttered-arena")
    array = load_array("shrewbot")
    rng = np.random.default_rng(1)
    circles = physics.footprint(array)
    x0, x1, y0, y1 = arena.bounds
    checked = 0
    while checked < 30:
        pose = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(-np.pi, np.pi)])
        if not physics.pose_is_free(arena, circles, pose):
            continue
        angle, point = physics.contact_angles(arena, array, pose)
        hit = np.isfinite(angle)
        if not hit.any():
            continue
        checked += 1
        before = np.where(angle > -array.sweep + 1e-3, angle - np.radians(0.05), np.nan)
        ok = hit & np.isfinite(before)
        p0, p1 = physics._shafts(array, pose, np.nan_to_num(before))
        assert np.all(np.isinf(arena.first_hit(p0[ok], p1[ok])))
        base = geometry.transform_points(pose, array.base[:, :2])
        t = arena.first_hit(base[hit], point[hit])
        assert np.all(t >= 1.0 - 1e-6)
        assert np.all(np.abs(arena.clearance(point[hit])) < 1e-6)  # on a surface


def test_segment_circle_entry_matches_sampling():
    rng = np.random.default_rng(3)
    p0, p1 = rng.uniform(-1, 1, (200, 2)), rng.uniform(-1, 1, (200, 2))
    c, r = np.array([[0.1, -0.2]]), np.array([0.4])
    t = segment_circle_entry(p0, p1, c, r)[:, 0]
    s = np.linspace(0, 1, 20001)
    pts = p0[:, None, :] + s[None, :, None] * (p1 - p0)[:, None, :]
    inside = np.hypot(*(pts - c[0]).transpose(2, 0, 1)) <= r[0]
    first = np.where(inside.any(1), s[inside.argmax(1)], np.inf)
    np.testing.assert_allclose(
        np.where(np.isinf(t), -1, t), np.where(np.isinf(first), -1, first), atol=1e-4
    )


def test_clearance_of_a_circle_wall_and_a_box():
    arena = Arena.from_dict(
        {
            "name": "c",
            "wall": {"type": "circle", "center": [0, 0], "radius": 1.0},
            "obstacles": [{"type": "box", "center": [0.5, 0.0], "size": [0.2, 0.2]}],
        }
    )
    pts = np.array([[0.0, 0.0], [-0.5, 0.0], [0.5, 0.0], [0.5, 0.3], [-1.2, 0.0]])
    np.testing.assert_allclose(arena.clearance(pts), [0.4, 0.5, -0.1, 0.2, -0.2], atol=1e-12)
    assert arena.is_solid(pts).tolist() == [False, False, True, False, True]


def test_an_arena_part_is_the_distance_to_that_part_alone():
    arena = Arena.from_dict(
        {
            "name": "c",
            "wall": {"type": "circle", "center": [0, 0], "radius": 1.0},
            "obstacles": [
                {"type": "box", "center": [0.5, 0.0], "size": [0.2, 0.2]},
                {"type": "circle", "center": [-0.5, 0.0], "radius": 0.1},
            ],
        }
    )
    pts = np.array([[0.0, 0.0], [0.5, 0.3], [-0.5, 0.3]])
    r = np.hypot(0.5, 0.3)
    wall, polygons, circles = (
        arena.part(w).clearance(pts) for w in ("wall", "polygons", "circles")
    )
    np.testing.assert_allclose(wall, [1.0, 1 - r, 1 - r], atol=1e-12)
    np.testing.assert_allclose(polygons, [0.4, 0.2, np.hypot(0.9, 0.2)], atol=1e-12)
    np.testing.assert_allclose(circles, [0.4, np.hypot(1.0, 0.3) - 0.1, 0.2], atol=1e-12)
    # together they are the arena: its clearance is the least of the three
    np.testing.assert_allclose(
        arena.clearance(pts), np.minimum(wall, np.minimum(polygons, circles))
    )
    with pytest.raises(TslamError, match="arena part"):
        arena.part("boxes")


@pytest.mark.parametrize(
    "arena_name, behaviour", [("cluttered-arena", "attention"), ("square-arena", "wall-following")]
)
def test_the_head_never_enters_an_obstacle(arena_name, behaviour):
    run = simulator.simulate(arena_name, "shrewbot", behaviour, n_whisks=150, seed=5)
    arena = Arena.from_dict(run.meta["arena"])
    circles = physics.footprint(run.array)
    # At every whisk pose, and densely along every motion between them (1 mm, 0.2 deg).
    assert physics.pose_is_free(arena, circles, run.pose_gt).all()
    for a, b in zip(run.pose_gt[:-1], run.pose_gt[1:], strict=True):
        path = physics.interpolate_motion(a, geometry.ominus(b, a), 0.001, np.radians(0.2))
        centres = geometry.transform_points(path[:, None, :], circles[:, :2])
        assert (arena.clearance(centres) >= circles[:, 2]).all()
    # The nose moves: the run is not stuck in one place.
    assert np.ptp(run.pose_gt[:, 0]) + np.ptp(run.pose_gt[:, 1]) > 0.3


def test_packaged_arenas_load_and_round_trip():
    assert {"shrewbot-arena", "square-arena", "cluttered-arena"} <= set(packaged_arenas())
    for name in packaged_arenas():
        arena = load_arena(name)
        again = Arena.from_dict(json.loads(json.dumps(arena.to_dict())))
        assert again.to_dict() == arena.to_dict()
        assert arena.start is None or not arena.is_solid(arena.start[:2])
        assert len(arena.free_cells(0.1)) > 100
    default = load_arena("shrewbot-arena")
    assert isinstance(default.wall, Circle) and default.wall.radius == 1.5
    kinds = {type(o) for o in default.obstacles}
    assert kinds == {Circle, Polygon}
    assert any(len(o.vertices) == 3 for o in default.obstacles if isinstance(o, Polygon))


def test_packaged_arrays_load_with_the_spec_geometry():
    assert {"shrewbot", "whiskeye"} <= set(packaged_arrays())
    shrew = load_array("shrewbot")
    assert shrew.n_whiskers == 18
    # Disk radius: distance of each base from the column's axis (y = 0, z = head height).
    height = np.median(shrew.base[:, 2])
    radius = np.hypot(shrew.base[:, 1], shrew.base[:, 2] - height)
    lengths = {}
    for r, x, length in zip(radius, shrew.base[:, 0], shrew.length, strict=True):
        lengths.setdefault((round(r, 4), round(x, 4)), set()).add(round(length, 4))
    assert sorted(lengths) == [(0.02, -0.02), (0.04, -0.04), (0.06, -0.06)]  # 20 mm apart
    assert [lengths[k] for k in sorted(lengths)] == [{0.06}, {0.115}, {0.16}]
    assert np.bincount(np.round(radius * 100).astype(int))[[2, 4, 6]].tolist() == [6, 6, 6]
    np.testing.assert_allclose(np.degrees(shrew.sweep), 50.0)
    eye = load_array("whiskeye")
    assert eye.n_whiskers == 24
    rows = {(np.sign(b[1]), round(b[2], 4)) for b in eye.base}
    assert len(rows) == 6
    for arr in (shrew, eye):
        again = WhiskerArray.from_dict(json.loads(json.dumps(arr.to_dict())))
        np.testing.assert_allclose(again.base, arr.base)
        np.testing.assert_allclose(again.rest_yaw, arr.rest_yaw)
        # The head's footprint lies behind the nose and holds every whisker base.
        fp = physics.footprint(arr)
        assert fp.shape[1] == 3 and (fp[:, 2] > 0).all()


def test_bad_files_are_rejected_with_what_is_wrong(tmp_path):
    bad = tmp_path / "a.json"
    bad.write_text(json.dumps({"name": "x", "wall": {"type": "circle", "center": [0, 0]}}))
    with pytest.raises(FormatError, match="wall.radius"):
        load_arena(bad)
    bad.write_text('{"name": "x",\n "wall": ')
    with pytest.raises(FormatError, match="not valid JSON"):
        load_arena(bad)
    arr = tmp_path / "w.json"
    arr.write_text(json.dumps({"name": "w", "whiskers": [{"base_m": [0, 0, 0]}]}))
    with pytest.raises(FormatError, match=r"whiskers\[0\].rest_yaw_deg is missing"):
        load_array(arr)
    # arenas and arrays are read by one helper: the same errors name the file, the line, or
    # what is packaged
    arr.write_text('{"name": "w",\n\n "whiskers": [,]}')
    with pytest.raises(FormatError, match=r"w\.json:3: not valid JSON"):
        load_array(arr)
    with pytest.raises(TslamError, match=r"unknown whisker array 'moon' \(packaged: .*shrewbot"):
        load_array("moon")
    with pytest.raises(TslamError, match=r"unknown arena 'moon' \(packaged: .*square-arena"):
        load_arena("moon")
    (tmp_path / "folder.json").mkdir()
    with pytest.raises(TslamError, match="cannot read whisker array .*folder.json"):
        load_array(tmp_path / "folder.json")
    with pytest.raises(TslamError, match="cannot read arena .*folder.json"):
        load_arena(tmp_path / "folder.json")
