"""Tests of the range front-end (tslam/laser.py), the scan odometry (tslam/matching/) and
the laser benchmark pipeline on a synthesised CARMEN log unlike the Intel one (ROBOTLASER1,
361 beams, 8 m maximum range, 10 Hz, a laser mounted off the robot's centre)."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from tslam import geometry, laser, odometry, sources
from tslam.backends.base import Step
from tslam.errors import FormatError
from tslam.logs import carmen, relations
from tslam.matching import scan_odometry
from tslam.matching.icp import Submap, _nearest, gate_schedule, icp_to_submap
from tslam.metrics import relation_errors
from tslam.robot.arena import Arena

REPO = Path(__file__).resolve().parents[1]

# A 10 m x 7 m room around a 5 m x 2.5 m block: a corridor loop, with pillars for features.
ROOM = {
    "name": "laser-loop",
    "wall": {"type": "polygon", "vertices": [[0, 0], [10, 0], [10, 7], [0, 7]]},
    "obstacles": [
        {"type": "box", "center": [5.0, 3.5], "size": [5.0, 2.5], "angle_deg": 0.0},
        {"type": "circle", "center": [0.5, 0.6], "radius": 0.2},
        {"type": "circle", "center": [9.4, 6.3], "radius": 0.25},
        {"type": "box", "center": [3.0, 6.6], "size": [0.6, 0.3], "angle_deg": 0.0},
        {"type": "box", "center": [9.6, 1.5], "size": [0.3, 0.8], "angle_deg": 30.0},
        {"type": "polygon", "vertices": [[6.0, 0.0], [6.5, 0.35], [7.0, 0.0]]},
    ],
}


def loop_path(n: int, speed: float, rate_hz: float) -> np.ndarray:
    """``(n, 3)`` poses along a rounded rectangle around the block (counter-clockwise)."""
    cx, cy, hx, hy, r = 5.0, 3.5, 3.6, 2.3, 1.0
    corners = [(hx - r, hy - r, 0.0), (-hx + r, hy - r, 0.5), (-hx + r, -hy + r, 1.0)]
    corners.append((hx - r, -hy + r, 1.5))
    pts = []
    for k, (ax, ay, a0) in enumerate(corners):
        for u in np.linspace(0, 0.5 * math.pi, 60, endpoint=False):
            a = a0 * math.pi + u
            pts.append((cx + ax + r * math.cos(a), cy + ay + r * math.sin(a)))
        nx, ny, _ = corners[(k + 1) % 4]
        b = (a0 + 0.5) * math.pi
        p0 = np.array([cx + ax + r * math.cos(b), cy + ay + r * math.sin(b)])
        p1 = np.array([cx + nx + r * math.cos(b), cy + ny + r * math.sin(b)])
        for u in np.linspace(0, 1, 80, endpoint=False):
            pts.append(tuple(p0 + u * (p1 - p0)))
    pts = np.array(pts + [pts[0]])
    s = np.concatenate([[0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    q = (np.arange(n) * speed / rate_hz + 0.3 * s[-1]) % s[-1]
    x, y = np.interp(q, s, pts[:, 0]), np.interp(q, s, pts[:, 1])
    dq = 0.05
    xa, ya = np.interp((q + dq) % s[-1], s, pts[:, 0]), np.interp((q + dq) % s[-1], s, pts[:, 1])
    return np.stack([x, y, np.arctan2(ya - y, xa - x)], -1)


def synthesise_carmen_log(folder: Path, n_scans: int = 420, seed: int = 7) -> tuple[Path, Path]:
    """Write ``loop.clf`` (ROBOTLASER1 + ODOM lines) and ``loop.relations`` into ``folder``.

    Ranges are ray-cast in :data:`ROOM` with :meth:`Arena.first_hit` from the laser 0.12 m ahead
    of the robot's centre, plus 1 cm of noise; beams that reach 8 m are no-returns (written as
    8 m); 2 % of the beams drop out (no-return). Odometry has a 3 % scale error, a heading drift
    and noise. Relations come from the ground truth (:func:`relations_from_ground_truth`).
    """
    rng = np.random.default_rng(seed)
    rate, speed, max_range, n_beams = 10.0, 0.45, 8.0, 361
    arena = Arena.from_dict(ROOM)
    gt = loop_path(n_scans, speed, rate)
    t = np.round(1.0e6 + np.arange(n_scans) / rate, 6)
    dpsi = odometry.increments(gt)
    noisy = dpsi * [1.03, 1.0, 1.0] + rng.normal(0, [0.004, 0.002, 0.004], dpsi.shape)
    noisy[:, 2] += 0.004 * np.hypot(dpsi[:, 0], dpsi[:, 1]) / 0.045
    noisy[0] = 0.0
    odom = odometry.dead_reckoning(np.array([2.0, -1.0, 0.3]), noisy)
    mount = np.array([0.12, 0.0, 0.0])
    angles = -math.pi / 2 + np.arange(n_beams) * (math.pi / (n_beams - 1))
    lines = ["# synthesised for tests/test_laser.py", "PARAM robot_frontlaser_offset 0.12 x 0"]
    for i in range(n_scans):
        lp = geometry.compose(gt[i], mount)
        a = lp[2] + angles
        p1 = lp[:2] + max_range * np.stack([np.cos(a), np.sin(a)], -1)
        hit = arena.first_hit(np.broadcast_to(lp[:2], p1.shape), p1)
        r = np.minimum(hit * max_range + rng.normal(0, 0.01, n_beams), max_range)
        r[~(hit < 1.0)] = max_range
        r[rng.random(n_beams) < 0.02] = max_range
        lo = geometry.compose(odom[i], mount)
        ro = odom[i]
        head = f"ROBOTLASER1 0 {angles[0]:.6f} {math.pi:.6f} {math.pi / (n_beams - 1):.8f}"
        head += f" {max_range} 0.01 0 {n_beams} "
        tail = f" 0 {lo[0]:.6f} {lo[1]:.6f} {lo[2]:.6f} {ro[0]:.6f} {ro[1]:.6f} {ro[2]:.6f}"
        tail += f" {speed} 0.0 0.5 0.2 0.0 {t[i]:.6f} synth {t[i] - t[0]:.6f}"
        lines.append(f"ODOM {ro[0]:.6f} {ro[1]:.6f} {ro[2]:.6f} {speed} 0 0 {t[i]:.6f} synth 0")
        lines.append(head + " ".join(f"{v:.4f}" for v in r) + tail)
    folder.mkdir(parents=True, exist_ok=True)
    log_path = folder / "loop.clf"
    log_path.write_text("\n".join(lines) + "\n")
    rel = relations.relations_from_ground_truth(t, gt, lags_s=(2.0,), distances_m=(1.0,))
    rel_path = relations.write_relations(folder / "loop.relations", rel)
    np.save(folder / "loop_gt.npy", gt)
    return log_path, rel_path


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    return synthesise_carmen_log(tmp_path_factory.mktemp("synth"))


# ---------------------------------------------------------------- the front-end
def test_free_points_along_a_return_a_no_return_and_a_short_reading():
    s = laser.FrontEndSettings(
        free_beam_stride=1,
        free_spacing_m=0.25,
        free_start_m=0.25,
        free_stop_m=0.2,
        free_max_range_m=1.0,
    )
    ranges = np.array([1.0, 80.0, 0.01, np.nan])
    angles = np.array([0.0, 0.5 * math.pi, math.pi, 0.0])
    returned = np.array([True, False, False, False])
    no_return = np.array([False, True, False, False])
    pts = laser.free_points(ranges, angles, returned, no_return, s)
    # beam 0: 0.25, 0.5, 0.75 (stop 0.2 short of 1.0); beam 1: up to 1.0; beams 2, 3: none
    expected = [[0.25, 0], [0.5, 0], [0.75, 0], [0, 0.25], [0, 0.5], [0, 0.75], [0, 1.0]]
    np.testing.assert_allclose(pts, expected, atol=1e-12)


def test_scan_observations_in_the_robot_frame_with_an_offset_laser(synthetic):
    log = carmen.read_carmen(synthetic[0])
    assert log.message[0] == "ROBOTLASER1" and log.ranges.shape[1] == 361
    s = laser.FrontEndSettings(beam_stride=3, match_beam_stride=1)
    scans = laser.Scans(log, s)
    np.testing.assert_allclose(scans.laser_in_robot[5], [0.12, 0, 0], atol=1e-5)
    contacts, free, points = scans.observations(5)
    ok = scans.returned[5]
    assert len(points) == ok.sum()
    assert len(contacts) == ok[::3].sum()
    # no-returns (8 m) are never contacts; contacts are beam ends moved by the laser mount
    assert not np.any(scans.returned[scans.ranges >= 8.0])
    r, a = scans.ranges[5][::3][ok[::3]], scans.angles[5][::3][ok[::3]]
    np.testing.assert_allclose(contacts[:, 0], 0.12 + r * np.cos(a), atol=1e-9)
    np.testing.assert_allclose(contacts[:, 1], r * np.sin(a), atol=1e-9)
    assert np.all(np.hypot(free[:, 0] - 0.12, free[:, 1]) <= s.free_max_range_m + 1e-9)


def test_packaged_config_loads_and_bad_files_name_the_bad_key(tmp_path):
    cfg = laser.load_config()
    scan_odometry.Settings(**cfg.scan_odometry)
    assert cfg.front_end.beam_stride >= 1
    bad = tmp_path / "bad.yaml"
    bad.write_text("front_end:\n  beam_stride: 0\n")
    with pytest.raises(FormatError, match="beam_stride"):
        laser.load_config(bad)
    bad.write_text("scan_odometry:\n  no_such_setting: 1\n")
    with pytest.raises(FormatError, match="no_such_setting"):
        laser.load_config(bad)
    bad.write_text("front_end: [1, 2\n")
    with pytest.raises(FormatError, match="not YAML"):
        laser.load_config(bad)


# ---------------------------------------------------------------- scan odometry
def test_normals_of_points_on_a_line_and_an_isolated_point():
    pts = np.array([[x, 1.0 + 0.5 * x] for x in np.linspace(0, 1, 6)] + [[5.0, 5.0]])
    n = scan_odometry.scan_normals(pts, 2, 0.5)
    assert np.all(np.isnan(n[-1]))
    expected = np.array([-0.5, 1.0]) / math.hypot(0.5, 1.0)
    np.testing.assert_allclose(np.abs(n[:-1] @ expected), 1.0, atol=1e-9)


def test_submap_nearest_neighbour_agrees_with_brute_force():
    rng = np.random.default_rng(3)
    pts = rng.uniform(-3, 3, (400, 2))
    normals = np.tile([0.0, 1.0], (400, 1))
    sub = Submap(pts, normals, cell_m=0.1, voxel_m=0.0)
    assert len(sub) == 400 and sub.start[-1] == 400
    queries = rng.uniform(-3.5, 3.5, (300, 2))
    for gate in (0.05, 0.2, 0.5):
        for q in queries:
            k = _nearest(
                q[0], q[1], sub.origin[0], sub.origin[1], sub.cell, sub.nx, sub.ny, sub.start,
                sub.points, gate,
            )  # fmt: skip
            d = np.hypot(*(pts - q).T)
            if d.min() < gate:
                assert np.hypot(*(sub.points[k] - q)) == pytest.approx(d.min())
            else:
                assert k == -1
    # thinning keeps the newest of points closer than voxel_m in a cell
    twin = Submap(
        np.array([[0.01, 0.01], [0.02, 0.01]]), np.zeros((2, 2)), cell_m=0.1, voxel_m=0.03
    )
    np.testing.assert_allclose(twin.points, [[0.02, 0.01]])


def room_scan(pose: np.ndarray, n_beams: int = 361, max_range: float = 8.0) -> np.ndarray:
    arena = Arena.from_dict(ROOM)
    a = pose[2] + np.linspace(-math.pi, math.pi, n_beams, endpoint=False)
    p1 = pose[:2] + max_range * np.stack([np.cos(a), np.sin(a)], -1)
    hit = arena.first_hit(np.broadcast_to(pose[:2], p1.shape), p1)
    ok = np.isfinite(hit) & (hit < 1.0)
    world = pose[:2] + (hit[ok, None] * (p1[ok] - pose[:2]))
    return geometry.transform_points(geometry.inverse(pose), world)


def test_match_scan_recovers_a_known_pose_from_an_offset_guess():
    ref_pose = np.array([1.5, 1.2, 0.2])
    so = scan_odometry.ScanOdometry()
    so.pose = ref_pose.copy()
    so._add_keyframe(room_scan(ref_pose))
    true = geometry.compose(ref_pose, [0.15, -0.05, 0.06])
    guess = geometry.compose(true, [0.08, 0.06, -0.04])
    res = scan_odometry.match_scan(
        room_scan(true), guess, so.submap, np.array([1.0, 1.0, 1.0]), so.settings
    )
    assert res.ok and res.n_inliers > 200
    np.testing.assert_allclose(res.pose, true, atol=2e-3)


def test_in_a_featureless_corridor_the_prior_keeps_the_odometry_along_it():
    # two parallel walls y = +-1 (long): x is unobservable, y and theta are not
    xs = np.linspace(-20, 20, 801)
    walls = np.concatenate(
        [np.stack([xs, np.ones_like(xs)], -1), np.stack([xs, -np.ones_like(xs)], -1)]
    )
    so = scan_odometry.ScanOdometry(voxel_m=0.0)
    so.pose = np.zeros(3)
    so._add_keyframe(walls)
    guess = np.array([0.3, 0.05, 0.02])  # truth is x anything, y = 0, theta = 0
    res = scan_odometry.match_scan(walls[::4], guess, so.submap, np.full(3, 0.1), so.settings)
    assert res.ok
    assert abs(res.pose[0] - 0.3) < 0.02  # stays on the odometry along the corridor
    assert abs(res.pose[1]) < 2e-3 and abs(res.pose[2]) < 2e-3


def test_refine_replaces_odometry_and_sigma_and_falls_back_without_points():
    so = scan_odometry.ScanOdometry()
    scan = room_scan(np.array([2.0, 1.0, 0.0]))
    sigma = np.array([0.05, 0.05, 0.02])
    first = so.refine(Step(0, 0.0, np.zeros(3), sigma, contacts=scan))
    assert first.odometry is not None and np.all(first.odometry == 0)
    # the robot did not move; the odometry says it did: the scan pulls it back
    second = so.refine(Step(1, 0.1, np.array([0.05, 0.02, 0.03]), sigma, contacts=scan))
    np.testing.assert_allclose(second.odometry, 0.0, atol=2e-3)
    assert second.odometry_sigma[0] == so.settings.sigma_m
    assert second.extras["scan_match"]["ok"]
    empty = so.refine(Step(2, 0.2, np.array([0.05, 0.0, 0.0]), sigma))
    np.testing.assert_allclose(empty.odometry, [0.05, 0.0, 0.0])
    np.testing.assert_allclose(empty.odometry_sigma, sigma)


def test_icp_to_submap_without_enough_pairs_keeps_its_guess():
    walls = np.stack([np.linspace(-2, 2, 81), np.ones(81)], -1)
    sub = Submap(walls, np.tile([0.0, 1.0], (81, 1)), cell_m=0.1, voxel_m=0.0)
    gates = gate_schedule(0.5, 0.1, 4, 12)
    np.testing.assert_allclose(gates[:4], [0.5, 0.5 * 0.2 ** (1 / 3), 0.5 * 0.2 ** (2 / 3), 0.1])
    assert len(gates) == 12 and np.all(gates[4:] == 0.1)
    guess = np.array([0.3, 0.2, 0.1])
    far = walls[:10] + [0.0, 5.0]  # nothing within any gate
    res = icp_to_submap(sub, far, guess, np.full(3, 0.1), gates, 0.03, 0.03, 5)
    assert not res.ok and not res.converged and res.n_inliers == 0
    np.testing.assert_array_equal(res.pose, guess)
    near = icp_to_submap(
        sub, walls[::2] - [0.0, 0.02], np.zeros(3), np.full(3, 1.0), gates, 0.03, 0.03, 5
    )
    assert near.ok and near.converged and abs(near.pose[1] - 0.02) < 1e-3


def test_scan_matching_back_end_is_built_in_and_chains_the_refined_increments(synthetic):
    """``scan-matching`` through the run pipeline: the poses are the scan odometry's refined
    increments composed from the start, the same as chaining :class:`ScanOdometry` by hand."""
    from tslam import catalog, run

    assert "scan-matching" in {row["name"] for row in catalog.methods()}
    log_path, _ = synthetic
    result = run.run(str(log_path), "scan-matching", max_steps=60)
    src = sources.laser_source(carmen.read_carmen(log_path), "loop", max_steps=60)
    so = scan_odometry.ScanOdometry(**src.context.meta["scan_odometry"])
    inc = np.array([so.refine(step).odometry for step in src.steps()])
    by_hand = odometry.dead_reckoning(np.asarray(src.context.initial_pose, float), inc)
    np.testing.assert_allclose(result.poses, by_hand, atol=1e-12)
    assert result.diagnostics["scan_odometry_refined"] == so.n_refined > 50


def test_scan_odometry_beats_the_odometry_on_the_synthetic_log(synthetic):
    log_path, rel_path = synthetic
    rel = relations.read_relations(rel_path)
    src = sources.laser_source(carmen.read_carmen(log_path), "loop", rel)
    so = scan_odometry.ScanOdometry(**src.context.meta["scan_odometry"])
    inc = np.array([so.refine(step).odometry for step in src.steps()])
    refined = relation_errors(src.t, odometry.dead_reckoning(np.zeros(3), inc), rel)
    raw = relation_errors(src.t, src.input_poses, rel)
    assert raw["relations_trans_abs_mean_m"] > 0.15
    assert refined["relations_trans_abs_mean_m"] < 0.03
    assert refined["relations_rot_abs_mean_rad"] < 0.01
    assert so.n_failed == 0


# ---------------------------------------------------------------- the whole pipeline
def test_the_benchmark_runs_unchanged_on_another_carmen_log(synthetic, tmp_path):
    """benchmarks/sweeps/laser.yaml on a log it was never made for, with its relations beside
    it: every method scored, the tables and the maps written, the pf's seeds all run and the
    deterministic methods once."""
    from tslam import cli

    log_path, rel_path = synthetic
    out = tmp_path / "res"
    sweep_file = REPO / "benchmarks" / "sweeps" / "laser.yaml"
    argv = ["bench", str(sweep_file), "--log", str(log_path), "--out", str(out)]
    assert cli.main([*argv, "--workers", "1", "--quiet"]) == 0
    name = Path(log_path).name.split(".")[0]
    summary = json.loads((out / f"bench_{name}.json").read_text())
    assert list(summary["methods"]) == ["dead-reckoning", "scan-matching", "pf", "graph"]
    assert [x["seed"] for x in summary["methods"]["pf"]["seeds"]] == [0, 1, 2]
    assert len(summary["methods"]["graph"]["seeds"]) == 1
    for method, row in summary["methods"].items():
        assert row["relations_n"] == len(relations.read_relations(rel_path)), method
        for key in (
            "trans_abs_mean_m",
            "trans_abs_std_m",
            "trans_sq_mean_m2",
            "rot_abs_mean_rad",
            "rot_sq_mean_rad2",
            "total_s",
            "cpu_s",
            "peak_rss_mb",
            "contradiction",
        ):
            assert math.isfinite(row[key]), (method, key)
    pf = sorted(x["trans_abs_mean_m"] for x in summary["methods"]["pf"]["seeds"])
    assert summary["methods"]["pf"]["trans_abs_mean_m"] == pf[1]  # the median run
    assert (out / f"bench_{name}.md").read_text().count("|") > 10
    assert (out / f"bench_{name}_maps.png").stat().st_size > 10_000
    assert (out / "bench_laser.md").read_text().count(f"| {name} |") == 4
    dr = summary["methods"]["dead-reckoning"]["trans_abs_mean_m"]
    for method in ("scan-matching", "pf", "graph"):
        assert summary["methods"][method]["trans_abs_mean_m"] < 0.5 * dr, method
