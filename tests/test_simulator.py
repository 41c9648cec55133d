"""The simulator: same inputs, same bytes; what it logs is consistent with its own truth."""

import hashlib
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from tslam import odometry
from tslam.errors import TslamError, UsageError
from tslam.logs import whisker
from tslam.robot import simulator
from tslam.robot.arena import Arena

SHORT = 80


def digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize(
    "arena, array, behaviour",
    [
        ("shrewbot-arena", "shrewbot", "attention"),
        ("cluttered-arena", "whiskeye", "wall-following"),
    ],
)
def test_same_inputs_give_the_same_bytes_and_another_seed_does_not(
    tmp_path, arena, array, behaviour
):
    def run(seed, name):
        return simulator.simulate_to_file(arena, array, behaviour, SHORT, seed, tmp_path / name)

    a, b, c = run(7, "a.npz"), run(7, "b.npz"), run(8, "c.npz")
    assert digest(a) == digest(b)
    assert digest(a) != digest(c)
    la, lc = whisker.load(a), whisker.load(c)
    assert not np.array_equal(la.pose_gt, lc.pose_gt)
    assert not np.array_equal(la.odom_raw, lc.odom_raw)


def test_a_shorter_run_is_a_prefix_of_a_longer_one_in_its_truth():
    # The head's path and the sensing depend only on what happened before: the first 40 whisks
    # of an 80-whisk run are those of a 40-whisk run (the odometry is drawn after the run, scaled
    # by its RMS, so only the truth and the sensing are compared).
    long = simulator.simulate(n_whisks=SHORT, seed=3)
    short = simulator.simulate(n_whisks=40, seed=3)
    np.testing.assert_array_equal(long.pose_gt[:40], short.pose_gt)
    np.testing.assert_array_equal(long.contact[:40], short.contact)
    np.testing.assert_array_equal(long.sweep_tips[:40], short.sweep_tips)


def test_the_log_is_consistent_with_its_truth():
    run = simulator.simulate(n_whisks=SHORT, seed=11)
    meta = run.meta
    assert meta["simulator"]["seed"] == 11 and meta["simulator"]["n_whisks"] == SHORT
    assert run.contact.shape == (SHORT, 18) and run.sweep_tips.shape == (SHORT, 18, 10, 2)
    # Time: ~1.3 s a whisk.
    assert 1.2 < np.median(np.diff(run.t)) < 1.4
    # Estimates exist exactly where contacts are reported; the last swept tip is the estimate.
    assert (np.isfinite(run.contact_est[..., 0]) == run.contact).all()
    np.testing.assert_array_equal(run.sweep_tips[run.contact][:, -1], run.contact_est[run.contact])
    assert (run.deflection[run.contact] > 0).all() and (run.deflection[~run.contact] == 0).all()
    # Missed contacts are flagged in meta and have no truth; every other true contact lies on a
    # surface of the arena.
    arena = Arena.from_dict(meta["arena"])
    spurious = {tuple(e) for e in meta["sensor_events"]["spurious"]}
    for n, i in zip(*np.nonzero(run.contact), strict=True):
        if (n, i) in spurious:
            continue
        pose = run.pose_gt[n]
        c, s = np.cos(pose[2]), np.sin(pose[2])
        p = pose[:2] + np.array([[c, -s], [s, c]]) @ run.contact_true[n, i]
        assert abs(arena.clearance(p)) < 1e-6
    # The head motion per whisk is within the default limits.
    inc = odometry.increments(run.pose_gt)[1:]
    assert np.hypot(inc[:, 0], inc[:, 1]).max() <= 0.15 + 1e-9
    assert np.abs(inc[:, 2]).max() <= np.radians(60) + 1e-9


def test_noiseless_sensor_reports_every_true_contact_and_nothing_else():
    run = simulator.simulate(
        n_whisks=40, seed=2, sensor_noise={"angle_sigma_deg": 0, "p_miss": 0, "p_spurious": 0}
    )
    assert run.meta["sensor_events"] == {"missed": [], "spurious": []}
    np.testing.assert_array_equal(np.isfinite(run.contact_true[..., 0]), run.contact)


def test_bad_settings_are_named():
    with pytest.raises(UsageError, match="unknown simulator settings"):
        simulator.simulate(n_whisks=5, wiskers=3)
    with pytest.raises(UsageError, match="unknown behaviour 'dance'"):
        simulator.simulate(n_whisks=5, behaviour="dance")
    with pytest.raises(UsageError, match="n_whisks must be at least 1"):
        simulator.simulate(n_whisks=0)
    with pytest.raises(TslamError, match="unknown arena 'moon'"):
        simulator.simulate("moon", n_whisks=5)
    with pytest.raises(TslamError, match="not in free space|does not fit"):
        simulator.simulate(n_whisks=5, start=(0.55, 0.55, 0.0))  # inside a box


def test_simulate_and_stats_commands(tmp_path):
    out, png = tmp_path / "run.npz", tmp_path / "run.png"
    args = ["simulate", "--arena", "square-arena", "--whisks", "60", "--seed", "4"]
    res = subprocess.run(
        [sys.executable, "-m", "tslam.cli", *args, "--out", str(out), "--plot", str(png)],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr
    assert out.exists() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size > 20_000
    # Another process, another hash seed: the same bytes.
    again = tmp_path / "again.npz"
    res = subprocess.run(
        [sys.executable, "-m", "tslam.cli", *args, "--out", str(again)],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONHASHSEED": "12345"},
    )
    assert res.returncode == 0, res.stderr
    assert digest(again) == digest(out)
    res = subprocess.run(
        [sys.executable, "-m", "tslam.cli", "stats", str(out), "--json"],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr
    stats = json.loads(res.stdout)
    assert stats["n_whisks"] == 60 and 0 <= stats["contact_fraction"] <= 1
    res = subprocess.run(
        [sys.executable, "-m", "tslam.cli", "simulate", "--arena", "moon", "--out", "x.npz"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert res.returncode != 0 and "unknown arena 'moon'" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1


def test_a_log_without_truth_or_arena_can_still_be_drawn(tmp_path):
    from tslam.robot import plot

    run = simulator.simulate(n_whisks=30, seed=1)
    bare = whisker.WhiskerLog(
        t=run.t,
        odom_raw=run.odom_raw,
        contact=run.contact,
        contact_est=run.contact_est,
        sweep_tips=run.sweep_tips,
        deflection=run.deflection,
        array=run.array,
    )
    png = plot.save_run_figure(bare, tmp_path / "bare.png")
    assert png.read_bytes()[:4] == b"\x89PNG"


#: SHA-256 of 150-whisk logs (seed 2013) made before the motion odometry model existed: the
#: default (per-whisk) model and the original arenas must keep every byte.
GOLDEN_150 = {
    (
        "shrewbot-arena",
        "attention",
    ): "16e217a78291dc98ae3233ec3f5bab293e476e4870b79cc1ada85b5065a69379",
    (
        "square-arena",
        "attention",
    ): "98e3beb8dfcd3e4614780031a476ddfc22e875a7dd7540a81b2af9336902acca",
    (
        "cluttered-arena",
        "attention",
    ): "0d17a009e98febd6961e660f407ebe3eef79f7be412889beb4e1487c54ce7c78",
}


@pytest.mark.parametrize("arena, behaviour", sorted(GOLDEN_150))
def test_the_default_recipes_logs_are_unchanged_byte_for_byte(tmp_path, arena, behaviour):
    path = simulator.simulate_to_file(arena, "shrewbot", behaviour, 150, 2013, tmp_path / "a.npz")
    assert digest(path) == GOLDEN_150[(arena, behaviour)]
    assert "model" not in whisker.load(path).meta["odometry_model"]


def sampled_errors(increment, alpha, n=20000, seed=0):
    """Errors ``(n, 3)`` of the motion model's odometry for one true increment repeated."""
    gt = np.zeros((n + 1, 3))
    gt[1:] = increment
    out = simulator.motion_odometry(gt, (1.0, 1.0, 1.0), alpha, np.random.default_rng(seed))
    return out["odom_raw"][1:] - gt[1:], out


def test_motion_odometry_noise_grows_with_the_distance_and_the_angle_moved():
    # Thrun's model, one term at a time: the standard deviations are known in closed form.
    err, _ = sampled_errors([0.0, 0.0, 0.0], (0.01, 0.01, 0.01, 0.01))
    assert np.all(err == 0)  # no motion, no error
    for turn in (0.5, 1.0):  # a pure turn: rot2 = turn, sd sqrt(alpha1) |turn|
        err, _ = sampled_errors([0.0, 0.0, turn], (0.04, 0.0, 0.0, 0.0))
        assert err[:, 2].std() == pytest.approx(0.2 * turn, rel=0.03)
        assert np.all(err[:, :2] == 0)
    for step in (0.05, 0.10):  # straight ahead: trans sd sqrt(alpha3) d, heading sqrt(alpha2) d
        err, _ = sampled_errors([step, 0.0, 0.0], (0.0, 0.09, 0.01, 0.0))
        assert err[:, 0].std() == pytest.approx(0.1 * step, rel=0.05)
        assert err[:, 2].std() == pytest.approx(0.3 * step * np.sqrt(2), rel=0.03)
    err, _ = sampled_errors([0.0, 0.0, 1.0], (0.0, 0.0, 0.0, 0.0004))  # translation from turning
    assert err[:, 0].std() == pytest.approx(0.02, rel=0.03)


def test_a_small_step_back_is_not_read_as_a_half_turn():
    err, out = sampled_errors([-0.03, 0.0, 0.0], (0.01, 0.0, 0.0, 0.0))
    assert np.abs(err).max() < 1e-12  # no rotation, so alpha1 adds nothing
    assert out["relative_sigma"] == pytest.approx([0.0, 0.0, 0.0])


def test_each_world_chooses_its_odometry_model_and_settings_override_it():
    run = simulator.simulate("l-room", n_whisks=60, seed=1)
    model = run.meta["odometry_model"]
    assert model["model"] == "motion" and model["alpha"] == list(simulator.SHREWBOT_ALPHA)
    assert "odometry_model" not in run.meta["simulator"]["settings"]
    fit = odometry.fit_odometry_model(run.odom_raw, odometry.increments(run.pose_gt))
    np.testing.assert_allclose(fit.gain, simulator.ODOMETRY_GAIN, rtol=0.1)
    plain = simulator.simulate("l-room", n_whisks=60, seed=1, odometry_model="per-whisk")
    assert "model" not in plain.meta["odometry_model"]
    np.testing.assert_array_equal(plain.pose_gt, run.pose_gt)  # only the odometry differs
    assert not np.array_equal(plain.odom_raw, run.odom_raw)
    mine = simulator.simulate(
        n_whisks=60, seed=1, odometry_model="motion", odometry_alpha=[0.0, 0.0, 0.0, 0.0]
    )
    gt = odometry.increments(mine.pose_gt)
    np.testing.assert_allclose(mine.odom_raw * simulator.ODOMETRY_GAIN, gt, atol=1e-12)
    assert mine.meta["simulator"]["settings"]["odometry_alpha"] == [0.0, 0.0, 0.0, 0.0]
    with pytest.raises(UsageError, match="odometry_model 'magic'"):
        simulator.simulate(n_whisks=5, odometry_model="magic")
    with pytest.raises(UsageError, match="four numbers"):
        simulator.simulate(n_whisks=5, odometry_model="motion", odometry_alpha=[1, 2])
