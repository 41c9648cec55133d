"""Loop closure on laser logs with known answers: a synthetic building (a 40 m square corridor
loop) whose odometry is about 2 m and 15 degrees off by the time the robot is back, the same
building with a look-alike corridor, and a 120 m loop whose corridors nearly look alike
(tests/synthetic_building.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from synthetic_building import corridor_log, irregular_building_log

from tslam import geometry, laser, sources
from tslam.backends.pose_graph import PoseGraph
from tslam.logs import carmen
from tslam.logs import relations as relations_io


def run_graph(log_path, rel_path, **override):
    """``graph`` with the packaged laser settings (and ``override``) over the whole log:
    ``(back-end, smoothed poses (N, 3))``."""
    config = laser.load_config()
    src = sources.laser_source(
        carmen.read_carmen(log_path), str(log_path), relations_io.read_relations(rel_path),
        config=config,
    )  # fmt: skip
    settings = {**config.backend_settings("graph"), **override}
    backend = PoseGraph(src.context, np.random.default_rng(0), **settings)
    for step in src.steps():
        backend.step(step)
    return backend, backend.smoothed()


def position_errors(poses, truth):
    """Position error of every pose after the rigid 2-D alignment of the paths."""
    h = geometry.align_2d(poses[:, :2], truth[:, :2])
    return np.hypot(*(geometry.transform_points(h, poses[:, :2]) - truth[:, :2]).T)


def loop_errors(backend, truth):
    """``(span in steps, position error m, heading error rad)`` of every added loop against
    the true relative pose."""
    out = []
    for lp in backend.loops():
        if lp.status != "added":
            continue
        e = geometry.ominus(np.asarray(lp.z), geometry.ominus(truth[lp.k], truth[lp.j]))
        out.append((lp.k - lp.j, math.hypot(e[0], e[1]), abs(e[2])))
    return np.array(out).reshape(-1, 3)


@pytest.fixture(scope="module")
def building(tmp_path_factory):
    folder = tmp_path_factory.mktemp("building")
    log_path, rel_path = corridor_log(folder)
    return log_path, rel_path, np.load(folder / "building_truth.npy")


@pytest.fixture(scope="module")
def look_alike(tmp_path_factory):
    folder = tmp_path_factory.mktemp("look-alike")
    log_path, rel_path = corridor_log(folder, look_alike=True)
    return log_path, rel_path, np.load(folder / "look-alike_truth.npy")


@pytest.fixture(scope="module")
def irregular(tmp_path_factory):
    folder = tmp_path_factory.mktemp("irregular")
    log_path, rel_path = irregular_building_log(folder)
    return log_path, rel_path, np.load(folder / "irregular_truth.npy")


def test_the_synthetic_odometry_drifts_two_metres_and_fifteen_degrees(building):
    log_path, _, truth = building
    odom = carmen.read_carmen(log_path).odom_pose
    back = int(round(len(truth) / 1.25))  # one lap
    drift = geometry.ominus(odom[back], truth[back])
    assert 1.8 < math.hypot(drift[0], drift[1]) < 2.3
    assert 13.0 < abs(math.degrees(drift[2])) < 17.0


def test_graph_closes_the_corridor_loop_within_five_centimetres(building):
    backend, poses = run_graph(*building[:2])
    truth = building[2]
    loops = loop_errors(backend, truth)
    lap = 0.75 * len(truth) / 1.25
    assert np.any(loops[:, 0] > lap), "the loop round the building was not closed"
    assert np.all(loops[:, 1] < 0.05) and np.all(loops[:, 2] < 0.02)
    assert position_errors(poses, truth).max() < 0.05


def test_the_search_window_follows_the_uncertainty_of_raw_odometry(building):
    """On raw odometry (no scan matching) the robot comes back 2 m and 15 degrees off: a
    window sized from the estimate's covariance finds the loop, the old one clipped at 0.6 m
    and 0.2 rad cannot. Scored over the whole source (``match_region="all"``): over only what
    the reference observed, a corridor's runner-up one slide along nearly ties the best, and
    raw odometry (5 cm a step) is too loose for another loop to single the best out."""
    truth = building[2]
    dead_reckoning = carmen.read_carmen(building[0]).odom_pose
    lap = 0.75 * len(truth) / 1.25
    raw = {"odometry_source": "odometry", "match_region": "all", "ambiguous_loops": "refuse"}
    wide, poses = run_graph(*building[:2], **raw)
    loops = loop_errors(wide, truth)
    assert np.any(loops[:, 0] > lap)
    assert np.all(loops[:, 1] < 0.05) and np.all(loops[:, 2] < 0.02)
    assert position_errors(poses, truth).max() < 0.3 * position_errors(dead_reckoning, truth).max()
    clipped, _ = run_graph(*building[:2], **raw, search_xy_max_m=0.6, search_theta_max=0.2)
    assert not np.any(loop_errors(clipped, truth)[:, 0] > lap)


@pytest.mark.parametrize("odometry_source", ["scan-match", "odometry"])
def test_a_look_alike_corridor_gives_no_false_loop(look_alike, odometry_source):
    """Recesses every 1.8 m on both walls of one corridor: within a window of metres the
    matcher finds peaks one period apart; every such match is refused (its runner-up is as
    good), and every loop that is added is true."""
    backend, _ = run_graph(*look_alike[:2], odometry_source=odometry_source)
    truth = look_alike[2]
    loops = loop_errors(backend, truth)
    assert len(loops) > 0
    assert np.all(loops[:, 1] < 0.05) and np.all(loops[:, 2] < 0.02)
    if odometry_source == "odometry":
        refused = [lp for lp in backend.loops() if lp.reason == "ambiguity"]
        true_z = [geometry.ominus(truth[lp.k], truth[lp.j]) for lp in refused]
        wrong = [np.hypot(*(lp.z[:2] - z[:2])) > 1.0 for lp, z in zip(refused, true_z, strict=True)]
        assert any(wrong), "the look-alike peaks were never tried"


def test_a_loop_whose_matches_all_nearly_tie_is_closed_where_they_agree(irregular):
    """Doors at random along a 30 m square: on the way back every match's runner-up nearly
    ties its best, so refusing every ambiguous match closes nothing. Held until another
    keyframe's loop agrees with its best peak and with no other pairing of peaks (the
    packaged rule), the true ones are added, each within 5 cm, and the path straightens."""
    log_path, rel_path, truth = irregular
    lap = 0.75 * len(truth) / 1.15
    refused, refused_poses = run_graph(log_path, rel_path, ambiguous_loops="refuse")
    assert not [lp for lp in refused.loops() if lp.status == "added"]
    assert sum(lp.reason == "ambiguity" for lp in refused.loops()) >= 3
    grouped, poses = run_graph(log_path, rel_path)
    loops = loop_errors(grouped, truth)
    assert len(loops) >= 3 and np.any(loops[:, 0] > lap)
    assert np.all(loops[:, 1] < 0.05) and np.all(loops[:, 2] < 0.01)
    assert {lp.reason for lp in grouped.loops() if lp.status == "added"} >= {"agreed"}
    before = position_errors(refused_poses, truth).max()
    assert position_errors(poses, truth).max() < 0.5 * before


def test_corridor_matches_whose_runner_ups_are_the_same_slide_close_the_loop(tmp_path):
    """A 35 m square (doors of seed 12): on the way back every held match's runner-up is its
    best slid 0.3 m along the corridor, the same slide in each, so two matches agree runner-up
    with runner-up as well as best with best. Taking such runner-ups as rival hypotheses
    (``runner_up_shoulders="alternative"``) adds nothing; as the best peak's shoulder (the
    packaged rule) the loop closes, every loop within 5 cm of the truth."""
    log_path, rel_path = irregular_building_log(tmp_path, side=35.0, seed=12)
    truth = np.load(tmp_path / "irregular_truth.npy")
    rivals, _ = run_graph(log_path, rel_path, runner_up_shoulders="alternative")
    assert not [lp for lp in rivals.loops() if lp.status == "added"]
    assert sum(lp.reason == "ambiguity" for lp in rivals.loops()) >= 3
    shoulders, _ = run_graph(log_path, rel_path)
    loops = loop_errors(shoulders, truth)
    assert len(loops) >= 3
    assert np.all(loops[:, 1] < 0.05) and np.all(loops[:, 2] < 0.01)
