"""Known answers for every figure tslam publishes, derived by hand from the definitions
(docs/definitions.md section 7), not from the code's own output.

Each case is small enough to check on paper, and is built so that the readings of a definition
that the paper leaves open give different numbers: a ratio of sums against a mean (or a sum)
of ratios for zeta, a ratio of medians against a median of ratios for Omega. A test that fails
here says which definition changed.
"""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from tslam import evo_adapter, metrics, run
from tslam.logs.relations import read_relations
from tslam.logs.tum import write_tum


def _line(xs, ys=None, headings=None):
    xs = np.asarray(xs, dtype=float)
    ys = np.zeros_like(xs) if ys is None else np.asarray(ys, dtype=float)
    th = np.zeros_like(xs) if headings is None else np.asarray(headings, dtype=float)
    return np.column_stack([xs, ys, th])


# ---------------------------------------------------------------- zeta, eqs. (2)-(3)
# The truth drives 1 m per step along +x. The input's 1-step changes are 2, 1.5, 3 and 1.5 m
# (errors q_in = 1, 0.5, 2, 0.5); the estimate's are 1.5, 1, 1, 1.5 m (q_x = 0.5, 0, 0, 0.5).
ZETA_GT = _line([0, 1, 2, 3, 4])
ZETA_IN = _line(np.cumsum([0, 2, 1.5, 3, 1.5]))
ZETA_EST = _line(np.cumsum([0, 1.5, 1, 1, 1.5]))


def test_zeta_is_the_ratio_of_sums_not_a_mean_or_sum_of_ratios():
    np.testing.assert_allclose(
        metrics.pose_change_errors(ZETA_IN, ZETA_GT, 1), [1, 0.5, 2, 0.5], atol=1e-12
    )
    np.testing.assert_allclose(
        metrics.pose_change_errors(ZETA_EST, ZETA_GT, 1), [0.5, 0, 0, 0.5], atol=1e-12
    )
    # ratio of sums: 1 / 4. The other readings of eq. (2) would give a mean of per-interval
    # ratios (0.5 + 0 + 0 + 1) / 4 = 0.375, or their sum 1.5.
    value = metrics.zeta(ZETA_EST, ZETA_IN, ZETA_GT, 1)
    assert value != pytest.approx(0.375), "zeta is the mean of per-interval ratios"
    assert value != pytest.approx(1.5), "zeta is the sum of per-interval ratios"
    assert value == pytest.approx(0.25, abs=1e-12), "zeta is not sum(q_x) / sum(q_in)"


def test_zeta_over_two_steps_by_hand():
    # L = 2: the truth moves 2 m per pair; the input 3.5, 4.5, 4.5 m (q_in = 1.5, 2.5, 2.5), the
    # estimate 2.5, 2, 2.5 m (q_x = 0.5, 0, 0.5): zeta = 1 / 6.5; a mean of ratios would be
    # (1/3 + 0 + 1/5) / 3 = 0.1778.
    assert metrics.zeta(ZETA_EST, ZETA_IN, ZETA_GT, 2) == pytest.approx(1.0 / 6.5, abs=1e-12)


def test_zeta_sees_a_heading_error_through_the_frame_of_the_first_pose():
    # The estimate has the truth's positions, but at pose 1 it faces +y instead of +x: its
    # change from pose 1 to 2 is (1, 0) in the world, (0, -1) in its own frame, against the
    # truth's (1, 0): q_1 = sqrt(2). From pose 0 and into pose 2 nothing else differs in
    # position, so q = 0, sqrt(2), 0. The input is 1 m short every step: q_in = 1, 1, 1.
    gt = _line([0, 1, 2, 3])
    est = _line([0, 1, 2, 3], headings=[0, np.pi / 2, 0, 0])
    inp = _line([0, 2, 4, 6])
    np.testing.assert_allclose(
        metrics.pose_change_errors(est, gt, 1), [0, math.sqrt(2), 0], atol=1e-12
    )
    assert metrics.zeta(est, inp, gt, 1) == pytest.approx(math.sqrt(2) / 3, abs=1e-12)


def test_zeta_is_one_when_the_estimate_is_the_input():
    assert metrics.zeta(ZETA_IN, ZETA_IN, ZETA_GT, 1) == 1.0


def test_interval_steps_is_t_zeta_over_the_mean_period():
    # 31 poses over 60 s: T = 2 s; T_zeta = 9 s gives L = 4.5, rounded half up to 5
    t = np.linspace(0.0, 60.0, 31)
    assert metrics.interval_steps(t, 9.0) == 5
    assert metrics.interval_steps(t, 8.9) == 4


# ------------------------------------------------------------ E, omega_n and Omega, eqs. (4)-(7)
# Six true positions in opposite pairs about the origin; each method's error is radial and the
# same within a pair, so the least-squares rigid alignment is the identity (the centroid does
# not move and every error is parallel to its point) and the errors are those put in.
PAIRS = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
E_X = np.array([0.1, 0.2, 0.3])  # per pair
E_IN = np.array([0.4, 0.1, 0.8])


def _radial(errors):
    pts, err = np.r_[PAIRS, -PAIRS], np.r_[errors, errors]
    unit = pts / np.linalg.norm(pts, axis=1)[:, None]
    return _line(*(pts + err[:, None] * unit).T), err


OMEGA_GT = _line(*np.r_[PAIRS, -PAIRS].T)
OMEGA_EST, OMEGA_E_X = _radial(E_X)
OMEGA_IN, OMEGA_E_IN = _radial(E_IN)


def test_absolute_errors_after_alignment_by_hand():
    e, h = metrics.absolute_errors(OMEGA_EST, OMEGA_GT)
    np.testing.assert_allclose(h, [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(e, OMEGA_E_X, atol=1e-12)
    # E = median of 0.1, 0.2, 0.3, 0.1, 0.2, 0.3 = 0.2
    assert metrics.median_error(e) == pytest.approx(0.2, abs=1e-12)


def test_omega_n_is_the_per_sample_ratio():
    e_x, _ = metrics.absolute_errors(OMEGA_EST, OMEGA_GT)
    e_in, _ = metrics.absolute_errors(OMEGA_IN, OMEGA_GT)
    np.testing.assert_allclose(
        metrics.omega_n(e_x, e_in), np.r_[E_X / E_IN, E_X / E_IN], atol=1e-12
    )


def test_omega_is_the_ratio_of_medians_not_the_median_of_ratios():
    e_x, _ = metrics.absolute_errors(OMEGA_EST, OMEGA_GT)
    e_in, _ = metrics.absolute_errors(OMEGA_IN, OMEGA_GT)
    # E^X = 0.2, E^IN = median(0.4, 0.1, 0.8) = 0.4: Omega = 0.5. The per-sample ratios are
    # 0.25, 2, 0.375 (twice each): their median is 0.375, their mean 0.875.
    value = metrics.big_omega(e_x, e_in)
    assert value != pytest.approx(0.375), "Omega is the median of per-sample ratios"
    assert value != pytest.approx(0.875), "Omega is the mean of per-sample ratios"
    assert value == pytest.approx(0.5, abs=1e-12), "Omega is not E^X / E^IN"


def test_evaluate_publishes_the_hand_values():
    t = np.arange(6) * 1.5
    out = metrics.evaluate(
        t, OMEGA_EST, reference=(t, OMEGA_GT), odometry=(t, OMEGA_IN), zeta_interval_s=1.5
    )
    assert out["E_m"] == pytest.approx(0.2, abs=1e-12)
    assert out["E_in_m"] == pytest.approx(0.4, abs=1e-12)
    assert out["omega"] != pytest.approx(0.375), "evaluate's Omega is a median of ratios"
    assert out["omega"] == pytest.approx(0.5, abs=1e-12), "evaluate's Omega is not E^X / E^IN"
    # the last sample is (-1, -1): 0.3 / 0.8
    assert out["omega_last"] == pytest.approx(0.375, abs=1e-12)


def test_evaluate_zeta_is_the_ratio_of_sums():
    t = np.arange(5) * 2.0
    out = metrics.evaluate(
        t, ZETA_EST, reference=(t, ZETA_GT), odometry=(t, ZETA_IN), zeta_interval_s=2.0
    )
    assert out["zeta_interval_steps"] == 1
    assert out["zeta_2s"] == pytest.approx(0.25, abs=1e-12), "evaluate's zeta is not sum/sum"


# ---------------------------------------------------------------- dead reckoning scores exactly 1
@pytest.mark.parametrize("noise_level", [1.0, 0.4])
def test_dead_reckoning_run_scores_exactly_one(noise_level):
    from tslam.robot.simulator import simulate

    log = simulate(n_whisks=80, seed=11)
    result = run.run(log, "dead-reckoning", noise_level=noise_level)
    m = result.metrics
    # the estimate is the input: every ratio is of a number with itself (to rounding: the
    # back-end composes step by step, the input's dead reckoning is a cumulative sum)
    assert m["omega"] == pytest.approx(1.0, abs=1e-12)
    assert m["omega_last"] == pytest.approx(1.0, abs=1e-12)
    assert m["E_m"] == pytest.approx(m["E_in_m"], rel=1e-12) and m["E_m"] > 0
    zetas = {k: v for k, v in m.items() if k.startswith("zeta_") and k != "zeta_interval_steps"}
    finite = [v for v in zetas.values() if math.isfinite(v)]
    assert finite and all(v == pytest.approx(1.0, abs=1e-12) for v in finite), zetas


# ------------------------------------------------------------ Kümmerle's relations, from a file
RELATIONS_FILE = """\
# a hand-made relations file: t1 t2 x y z roll pitch yaw
# exact: the true motion from 0 s to 1 s is (1, 0, 0)
0.0 1.0 1.0 0.0 0.0 0.0 0.0 0.0

# from 1 s to 2 s the estimate turns left in place: (0, 1, pi/2) is true; this says
# (0.3, 1.4, pi/2 - 0.25): translation (0.3, 0.4) off = 0.5 m, rotation 0.25 rad
1.04 2.0 0.3 1.4 0.0 0.0 0.0 1.3207963267948966
# from 0 s to 3 s (true: (0, 1, pi)) the reference says (0, 1.2, -pi + 0.1): 0.2 m and a
# yaw that wraps: 0.1 rad
0.0 2.95 0.0 1.2 0.0 0.0 0.0 -3.0415926535897931
# t1 = 1.5 s is 0.5 s from every pose: skipped
1.5 2.0 0.0 0.0 0.0 0.0 0.0 0.0
"""


def _square_run():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, np.pi / 2], [0.0, 1.0, np.pi]])
    return t, poses


def test_relation_errors_of_a_hand_made_relations_file(tmp_path):
    path = tmp_path / "hand.relations"
    path.write_text(RELATIONS_FILE)
    rel = read_relations(path)
    t, poses = _square_run()
    out = metrics.relation_errors(t, poses, rel)
    trans, rot = np.array([0.0, 0.5, 0.2]), np.array([0.0, 0.25, 0.1])
    expect = {
        "relations_n": 3,
        "relations_skipped": 1,
        "relations_trans_abs_mean_m": 0.7 / 3,
        # sample standard deviation (n - 1): sum of squared deviations / 2
        "relations_trans_abs_std_m": math.sqrt(
            ((0 - 0.7 / 3) ** 2 + (0.5 - 0.7 / 3) ** 2 + (0.2 - 0.7 / 3) ** 2) / 2
        ),
        "relations_trans_abs_min_m": 0.0,
        "relations_trans_abs_max_m": 0.5,
        "relations_trans_sq_mean_m2": (0.25 + 0.04) / 3,
        "relations_rot_abs_mean_rad": 0.35 / 3,
        "relations_rot_abs_max_rad": 0.25,
        "relations_rot_sq_mean_rad2": (0.0625 + 0.01) / 3,
    }
    for key, value in expect.items():
        assert out[key] == pytest.approx(value, abs=1e-12), key
    np.testing.assert_allclose(np.sort(trans), [0.0, 0.2, 0.5])
    np.testing.assert_allclose(np.sort(rot), [0.0, 0.1, 0.25])


def test_tslam_metrics_command_reads_the_hand_made_files(tmp_path):
    (tmp_path / "hand.relations").write_text(RELATIONS_FILE)
    t, poses = _square_run()
    write_tum(tmp_path / "est.tum", t, poses)
    out = subprocess.run(
        [sys.executable, "-m", "tslam.cli", "metrics", "--est", str(tmp_path / "est.tum"),
         "--relations", str(tmp_path / "hand.relations"), "--json"],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    got = json.loads(out.stdout)
    assert got["relations_n"] == 3
    assert got["relations_trans_abs_mean_m"] == pytest.approx(0.7 / 3, abs=1e-9)
    assert got["relations_rot_abs_max_rad"] == pytest.approx(0.25, abs=1e-9)


# ---------------------------------------------------------------- APE and RPE
def _stats(values):
    """evo's statistics of hand-listed values, written out (population std)."""
    v = np.asarray(values, dtype=float)
    mean = sum(v) / len(v)
    return {
        "rmse": math.sqrt(sum(v * v) / len(v)),
        "mean": mean,
        "median": float(sorted(v)[len(v) // 2] + sorted(v)[(len(v) - 1) // 2]) / 2,
        "std": math.sqrt(sum((v - mean) ** 2) / len(v)),
        "min": min(v),
        "max": max(v),
    }


def _assert_stats(got, values, what):
    for key, value in _stats(values).items():
        assert got[key] == pytest.approx(value, abs=1e-9), f"{what}: {key}"


@pytest.mark.parametrize("ape", [evo_adapter.ape, evo_adapter.ape_2d])
def test_ape_by_hand(ape):
    t = np.arange(6.0)
    # aligned: the radial errors 0.1, 0.2, 0.3 twice (the alignment is the identity)
    _assert_stats(ape(t, OMEGA_GT, t, OMEGA_EST), np.r_[E_X, E_X], "aligned")
    # a rigidly moved copy aligns to zero error; unaligned it is off by |(0.3, 0.4)| = 0.5
    moved = OMEGA_GT + [0.3, 0.4, 0.0]
    _assert_stats(ape(t, OMEGA_GT, t, moved), np.zeros(6), "moved, aligned")
    _assert_stats(ape(t, OMEGA_GT, t, moved, align=False), np.full(6, 0.5), "moved, raw")


@pytest.mark.parametrize("which", ["evo", "tslam"])
def test_rpe_by_hand(which):
    t = np.arange(6.0)
    gt = _line([0, 1, 2, 3, 4, 5])
    est = gt.copy()
    est[3, 1] = 0.2  # pose 3 off by 0.2 m sideways: pairs (2, 3) and (3, 4) are 0.2 m off
    if which == "evo":
        got = evo_adapter.rpe(t, gt, t, est, delta=1)
    else:
        got = evo_adapter.rpe_2d(t, gt, t, est, delta=1)
    _assert_stats(got, [0, 0, 0.2, 0.2, 0], "RPE translation")
    # every pair 2 frames apart: (1, 3) and (3, 5) are 0.2 m off, (0, 2) and (2, 4) are not
    if which == "evo":
        got = evo_adapter.rpe(t, gt, t, est, delta=2, all_pairs=True)
    else:
        got = evo_adapter.rpe_2d(t, gt, t, est, delta=2, all_pairs=True)
    _assert_stats(got, [0, 0.2, 0, 0.2], "RPE all pairs")


def test_rpe_rotation_by_hand():
    t = np.arange(4.0)
    gt = _line([0, 1, 2, 3])
    est = _line([0, 1, 2, 3], headings=[0, 0, 0, 0.3])  # only the last turn is off, by 0.3
    got = evo_adapter.rpe(t, gt, t, est, delta=1, pose_relation="rotation")
    _assert_stats(got, [0, 0, 0.3], "RPE rotation")
    _assert_stats(evo_adapter.rpe(t, gt, t, est, delta=1), [0, 0, 0], "RPE translation")
