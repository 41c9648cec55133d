import json
import math

import numpy as np
import pytest

from tslam import metrics
from tslam.errors import TslamError
from tslam.geometry import compose, integrate, rotation_matrix, wrap_angle
from tslam.logs.relations import Relations


def _trajectory(n=300, seed=0):
    rng = np.random.default_rng(seed)
    inc = np.column_stack(
        [rng.uniform(0.0, 0.06, n), rng.normal(0, 0.01, n), rng.normal(0, 0.2, n)]
    )
    inc[0] = 0.0
    return integrate([0.0, 0.0, 0.0], inc)


def _line(xs, ys=None):
    xs = np.asarray(xs, dtype=float)
    ys = np.zeros_like(xs) if ys is None else np.asarray(ys, dtype=float)
    return np.column_stack([xs, ys, np.zeros_like(xs)])


# ---------------------------------------------------------------- association by time
def test_match_times_nearest_within_tolerance():
    t_ref = np.array([0.0, 1.0, 2.0, 3.0])
    k = metrics.match_times([0.0, 0.96, 1.5, 2.04, 3.08, 3.2, -0.09, -0.2], t_ref, 0.1)
    assert k.tolist() == [0, 1, -1, 2, 3, -1, 0, -1]


def test_match_times_unsorted_reference_and_ties():
    t_ref = np.array([5.0, 1.0, 3.0, 1.0, 2.0])
    k = metrics.match_times([1.0, 2.9, 4.0, 1.5], t_ref, 0.6)
    # 1.0 appears twice: the first in order (index 1); 4.0 is 1 s from 3 and 5: none within 0.6;
    # 1.5 is halfway between 1 and 2: the earlier time wins
    assert k.tolist() == [1, 2, -1, 1]


def test_match_times_oracle():
    rng = np.random.default_rng(5)
    t_ref = rng.uniform(0, 100, 200)
    t_q = rng.uniform(-5, 105, 300)
    k = metrics.match_times(t_q, t_ref, 0.3)
    for q, got in zip(t_q, k, strict=True):
        d = np.abs(t_ref - q)
        best = int(np.argmin(d))
        assert got == (best if d[best] <= 0.3 else -1)


# ---------------------------------------------------------------- absolute error
def test_rigid_offset_has_zero_error_after_alignment():
    gt = _trajectory()
    h = np.array([3.0, -1.5, 2.2])
    e, h_found = metrics.absolute_errors(compose(h, gt), gt)
    assert np.max(e) < 1e-9
    # H undoes the offset: H (+) h is the identity
    np.testing.assert_allclose(compose(h_found, h), [0, 0, 0], atol=1e-9)


def test_mirror_image_is_not_aligned_to_zero_error():
    gt = _trajectory()
    mirror = gt * [1.0, -1.0, -1.0]
    e, h = metrics.absolute_errors(mirror, gt)
    spread = np.sqrt(np.mean(np.sum((gt[:, :2] - gt[:, :2].mean(0)) ** 2, axis=1)))
    assert metrics.median_error(e) > 0.1 * spread, (metrics.median_error(e), spread)
    # no reflection can be hiding in H: it is a pose, and its best proper rotation is optimal
    best = min(
        np.sum(
            (
                (mirror[:, :2] - mirror[:, :2].mean(0)) @ rotation_matrix(a).T
                - (gt[:, :2] - gt[:, :2].mean(0))
            )
            ** 2
        )
        for a in np.linspace(-np.pi, np.pi, 3601)
    )
    assert np.sum(e**2) <= best + 1e-9


def test_absolute_errors_by_hand():
    # One pose off by 1 m sideways: the alignment shifts all by 0.2 m and does not rotate.
    gt = _line([0, 1, 2, 3, 4])
    est = _line([0, 1, 2, 3, 4], [0, 0, 1, 0, 0])
    e, h = metrics.absolute_errors(est, gt)
    np.testing.assert_allclose(e, [0.2, 0.2, 0.8, 0.2, 0.2], atol=1e-12)
    np.testing.assert_allclose(h, [0.0, -0.2, 0.0], atol=1e-12)
    assert metrics.median_error(e) == pytest.approx(0.2)
    inp = _line([0, 1, 2, 3, 4], [0, 0, 2, 0, 0])
    e_in, _ = metrics.absolute_errors(inp, gt)
    np.testing.assert_allclose(e_in, [0.4, 0.4, 1.6, 0.4, 0.4], atol=1e-12)
    np.testing.assert_allclose(metrics.omega_n(e, e_in), 0.5, atol=1e-12)
    assert metrics.big_omega(e, e_in) == pytest.approx(0.5)
    assert metrics.big_omega(0.2, 0.4) == pytest.approx(0.5)


def test_omega_with_zero_input_error():
    np.testing.assert_array_equal(
        metrics.omega_n([0.0, 1.0, 1.0], [0.0, 0.0, 2.0]), [np.nan, np.inf, 0.5]
    )
    assert math.isnan(metrics.big_omega(0.0, 0.0))
    assert metrics.big_omega(1.0, 0.0) == math.inf
    with pytest.raises(TslamError):
        metrics.omega_n([1.0], [1.0, 2.0])


def test_absolute_errors_reject_bad_shapes():
    with pytest.raises(TslamError):
        metrics.absolute_errors(np.zeros((3, 3)), np.zeros((4, 3)))
    with pytest.raises(TslamError):
        metrics.absolute_errors(np.zeros((3, 2)), np.zeros((3, 2)))
    with pytest.raises(TslamError):
        metrics.median_error([])


# ---------------------------------------------------------------- pose change error and zeta
def test_interval_steps_rounding():
    t = np.arange(10) * 1.0
    assert metrics.interval_steps(t, 3.0) == 3
    assert metrics.interval_steps(t, 3.4) == 3
    assert metrics.interval_steps(t, 3.5) == 4
    assert metrics.interval_steps(t, 0.1) == 1
    assert metrics.interval_steps(t, 50.0) == 50
    assert metrics.interval_steps(np.arange(2858) * 1.3, 1800.0) == 1385  # the paper's log
    for bad_t, interval in (([0.0], 1.0), ([1.0, 1.0], 1.0), (t, 0.0)):
        with pytest.raises(TslamError):
            metrics.interval_steps(bad_t, interval)


def test_zeta_by_hand():
    gt = _line([0, 1, 2, 3, 4])
    inp = _line([0, 1.5, 3, 4.5, 6])  # every 2-step change 3 m instead of 2: q_in = 1, 1, 1
    est = _line([0, 1, 2, 3, 5])  # only the last 2-step change is off by 1 m: q = 0, 0, 1
    np.testing.assert_allclose(metrics.pose_change_errors(est, gt, 2), [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(metrics.pose_change_errors(inp, gt, 2), [1, 1, 1], atol=1e-12)
    # a ratio of sums: 1 / 3 (a sum of per-sample ratios would give 0 + 0 + 1 = 1)
    assert metrics.zeta(est, inp, gt, 2) == pytest.approx(1.0 / 3.0)


def test_pose_change_is_in_the_frame_of_the_first_pose():
    # gt drives 1 m along its heading; est turns left by 90 degrees, then drives 1 m along +y of
    # the world, which is its own "forward": the same motion in its own frame, so q = 0 ...
    gt = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    est = np.array([[0.0, 0.0, np.pi / 2], [0.0, 1.0, np.pi / 2]])
    assert metrics.pose_change_errors(est, gt, 1)[0] == pytest.approx(0.0, abs=1e-12)
    # ... while driving sideways (1 m to its right) is a 1.414 m error
    est_side = np.array([[0.0, 0.0, np.pi / 2], [1.0, 0.0, np.pi / 2]])
    assert metrics.pose_change_errors(est_side, gt, 1)[0] == pytest.approx(np.sqrt(2.0))


def _se2_matrix(p):
    c, s = np.cos(p[2]), np.sin(p[2])
    return np.array([[c, -s, p[0]], [s, c, p[1]], [0.0, 0.0, 1.0]])


def test_pose_change_errors_oracle():
    gt = _trajectory(80, seed=1)
    est = _trajectory(80, seed=2)
    steps = 7
    q = metrics.pose_change_errors(est, gt, steps)
    assert q.shape == (80 - steps,)
    for n, value in enumerate(q):
        d_est = np.linalg.inv(_se2_matrix(est[n])) @ _se2_matrix(est[n + steps])
        d_gt = np.linalg.inv(_se2_matrix(gt[n])) @ _se2_matrix(gt[n + steps])
        err = np.linalg.inv(d_gt) @ d_est
        assert value == pytest.approx(np.hypot(err[0, 2], err[1, 2]), abs=1e-12)


def test_zeta_properties():
    gt = _trajectory(200, seed=3)
    inp = _trajectory(200, seed=4)
    est = _trajectory(200, seed=5)
    assert metrics.zeta(inp, inp, gt, 10) == pytest.approx(1.0)
    assert metrics.zeta(gt, inp, gt, 10) == pytest.approx(0.0)
    # pose changes do not depend on the world frame of either trajectory
    a = metrics.zeta(est, inp, gt, 10)
    b = metrics.zeta(compose([1.0, 2.0, 0.5], est), compose([-3.0, 0.0, -2.0], inp), gt, 10)
    assert a == pytest.approx(b, rel=1e-12)
    # no pair of poses L apart: undefined
    assert math.isnan(metrics.zeta(est, inp, gt, 200))
    assert math.isnan(metrics.zeta(gt, gt, gt, 10))
    assert metrics.zeta(est, gt, gt, 10) == math.inf


def test_zeta_key():
    assert metrics.zeta_key(1800.0) == "zeta_1800s"
    assert metrics.zeta_key(60) == "zeta_60s"
    assert metrics.zeta_key(2.5) == "zeta_2.5s"


# ---------------------------------------------------------------- relations
def _square_run():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, np.pi / 2], [0.0, 1.0, np.pi]])
    return t, poses


def test_relation_errors_by_hand():
    t, poses = _square_run()
    rel = Relations(
        t1=[0.0, 1.05, 0.0, 1.5, 10.0],
        t2=[1.0, 2.0, 2.97, 2.0, 11.0],
        delta=[
            [1.0, 0.0, 0.0],  # exact
            [0.0, 1.5, np.pi / 2 + 0.1],  # true (0, 1, pi/2): 0.5 m, 0.1 rad off
            [0.3, 1.4, -np.pi + 0.2],  # true (0, 1, -pi): (0.3, 0.4) off, yaw wraps: 0.2 rad
            [0.0, 0.0, 0.0],  # t1 = 1.5 is 0.5 s from every pose: skipped
            [0.0, 0.0, 0.0],  # no pose near 10 s: skipped
        ],
    )
    used, trans, rot = metrics.relation_residuals(t, poses, rel)
    assert used.tolist() == [0, 1, 2]
    np.testing.assert_allclose(trans, [0.0, 0.5, 0.5], atol=1e-12)
    np.testing.assert_allclose(rot, [0.0, 0.1, 0.2], atol=1e-12)
    out = metrics.relation_errors(t, poses, rel)
    assert out["relations_n"] == 3 and out["relations_skipped"] == 2
    expect = {
        "relations_trans_abs_mean_m": 1.0 / 3.0,
        "relations_trans_abs_std_m": np.sqrt(1.0 / 12.0),  # sample std of 0, .5, .5
        "relations_trans_abs_min_m": 0.0,
        "relations_trans_abs_max_m": 0.5,
        "relations_trans_sq_mean_m2": 1.0 / 6.0,
        "relations_trans_sq_std_m2": np.sqrt(3.0 / 144.0),
        "relations_rot_abs_mean_rad": 0.1,
        "relations_rot_abs_std_rad": 0.1,
        "relations_rot_abs_min_rad": 0.0,
        "relations_rot_abs_max_rad": 0.2,
        "relations_rot_sq_mean_rad2": 0.05 / 3.0,
        "relations_rot_sq_std_rad2": np.std([0.0, 0.01, 0.04], ddof=1),
    }
    for key, value in expect.items():
        assert out[key] == pytest.approx(value, abs=1e-12), key
    # the tolerance is Kümmerle's 0.1 s: at 0.01 s only the exactly timed relation is left
    assert metrics.relation_errors(t, poses, rel, max_dt=0.01)["relations_n"] == 1


def test_relation_errors_without_matches_are_nan():
    t, poses = _square_run()
    rel = Relations([50.0], [51.0], [[0.0, 0.0, 0.0]])
    out = metrics.relation_errors(t, poses, rel)
    assert out["relations_n"] == 0 and out["relations_skipped"] == 1
    assert math.isnan(out["relations_trans_abs_mean_m"])
    one = metrics.relation_errors(t, poses, Relations([0.0], [1.0], [[1.0, 0.5, 0.0]]))
    assert one["relations_trans_abs_mean_m"] == pytest.approx(0.5)
    assert math.isnan(one["relations_trans_abs_std_m"])


def test_relation_residuals_oracle():
    rng = np.random.default_rng(9)
    est = _trajectory(150, seed=6)
    t = np.arange(150) * 0.7
    m = 60
    i, j = rng.integers(0, 150, m), rng.integers(0, 150, m)
    ref = rng.normal(0, 1, (m, 3))
    rel = Relations(t[i] + rng.uniform(-0.05, 0.05, m), t[j], ref)
    _, trans, rot = metrics.relation_residuals(t, est, rel)
    for k in range(m):
        d = np.linalg.inv(_se2_matrix(est[i[k]])) @ _se2_matrix(est[j[k]])
        yaw = np.arctan2(d[1, 0], d[0, 0])
        assert trans[k] == pytest.approx(np.hypot(d[0, 2] - ref[k, 0], d[1, 2] - ref[k, 1]))
        assert rot[k] == pytest.approx(abs(wrap_angle(yaw - ref[k, 2])), abs=1e-12)


# ---------------------------------------------------------------- evaluate
def test_evaluate_keys_and_types():
    n = 400
    t = np.arange(n) * 1.3
    gt = _trajectory(n, seed=7)
    inp = _trajectory(n, seed=8)
    est = gt + np.random.default_rng(0).normal(0, 0.01, (n, 3))
    rel = Relations(t[:-5:5], t[5::5], np.zeros((len(t[5::5]), 3)))
    out = metrics.evaluate(
        t, est, reference=(t, gt), odometry=(t, inp), relations=rel, zeta_interval_s=60.0
    )
    for key in (
        "omega", "zeta_60s", "E_m", "E_in_m", "omega_last", "relations_n", "relations_skipped",
        "relations_trans_abs_mean_m", "relations_trans_abs_std_m", "relations_trans_abs_min_m",
        "relations_trans_abs_max_m", "relations_rot_abs_mean_rad", "relations_rot_abs_std_rad",
        "relations_rot_abs_min_rad", "relations_rot_abs_max_rad", "relations_trans_sq_mean_m2",
        "relations_trans_sq_std_m2", "relations_rot_sq_mean_rad2", "relations_rot_sq_std_rad2",
    ):  # fmt: skip
        assert key in out, key
    for key, value in out.items():
        assert type(value) in (int, float), (key, type(value))
    json.dumps(out, allow_nan=False)
    assert out["zeta_interval_steps"] == 46 and out["n_matched"] == n
    e, _ = metrics.absolute_errors(est, gt)
    e_in, _ = metrics.absolute_errors(inp, gt)
    assert out["E_m"] == pytest.approx(np.median(e))
    assert out["omega"] == pytest.approx(np.median(e) / np.median(e_in))
    assert out["omega_last"] == pytest.approx(e[-1] / e_in[-1])
    assert out["zeta_60s"] == pytest.approx(metrics.zeta(est, inp, gt, 46))
    assert out["relations_n"] == len(rel)


def test_evaluate_dead_reckoning_scores_one():
    n = 100
    t = np.arange(n) * 1.3
    gt, inp = _trajectory(n, seed=1), _trajectory(n, seed=2)
    out = metrics.evaluate(t, inp, reference=(t, gt), odometry=(t, inp), zeta_interval_s=20.0)
    assert out["omega"] == pytest.approx(1.0)
    assert out["omega_last"] == pytest.approx(1.0)
    assert out["zeta_20s"] == pytest.approx(1.0)


def test_evaluate_zeta_curve():
    n = 300
    t = np.arange(n) * 1.3
    gt, inp = _trajectory(n, seed=3), _trajectory(n, seed=4)
    est = gt + np.random.default_rng(1).normal(0, 0.02, (n, 3))
    out = metrics.evaluate(
        t, est, reference=(t, gt), odometry=(t, inp), zeta_interval_s=60.0,
        zeta_curve_s=(13.0, 60.0, 260.0, 1000.0),
    )  # fmt: skip
    assert out["zeta_13s"] == pytest.approx(metrics.zeta(est, inp, gt, 10))
    assert out["zeta_260s"] == pytest.approx(metrics.zeta(est, inp, gt, 200))
    assert out["zeta_60s"] == pytest.approx(metrics.zeta(est, inp, gt, 46))
    assert "zeta_1000s" not in out  # longer than the run: left out, not NaN


def test_evaluate_associates_by_time():
    n = 120
    t = np.arange(n) * 1.0
    gt, inp = _trajectory(n, seed=1), _trajectory(n, seed=2)
    est = _trajectory(n, seed=3)
    full = metrics.evaluate(t, est, reference=(t, gt), odometry=(t, inp), zeta_interval_s=10.0)
    # the reference in another order, a little jitter, and with extra poses the estimate lacks
    order = np.random.default_rng(0).permutation(n)
    t_gt = np.concatenate([t[order] + 0.003, [500.0, 600.0]])
    gt_shuffled = np.concatenate([gt[order], np.zeros((2, 3))])
    out = metrics.evaluate(
        t, est, reference=(t_gt, gt_shuffled), odometry=(t, inp), zeta_interval_s=10.0
    )
    for key in ("E_m", "E_in_m", "omega", "omega_last", "zeta_10s"):
        assert out[key] == pytest.approx(full[key], rel=1e-12), key
    # estimated poses without a reference are dropped
    part = metrics.evaluate(t, est, reference=(t[:60], gt[:60]))
    assert part["n_matched"] == 60
    assert part["E_m"] == pytest.approx(
        metrics.median_error(metrics.absolute_errors(est[:60], gt[:60])[0])
    )
    with pytest.raises(TslamError, match="no estimated pose"):
        metrics.evaluate(t, est, reference=(t + 1000.0, gt))


def test_evaluate_short_run_and_partial_inputs():
    n = 30
    t = np.arange(n) * 1.3
    gt, inp = _trajectory(n, seed=1), _trajectory(n, seed=2)
    out = metrics.evaluate(t, gt, reference=(t, gt), odometry=(t, inp))
    assert math.isnan(out["zeta_1800s"])  # 38 s of run, T_zeta = 30 min
    only_ref = metrics.evaluate(t, inp, reference=(t, gt))
    assert set(only_ref) == {"E_m", "n_matched", "error_max_m"}
    assert metrics.evaluate(t, inp) == {}
    assert metrics.evaluate(t, inp, odometry=(t, inp)) == {}


def test_error_series_for_figures():
    n = 50
    t = np.arange(n) * 1.0
    gt, inp = _trajectory(n, seed=1), _trajectory(n, seed=2)
    est = compose([1.0, 1.0, 1.0], gt)
    s = metrics.error_series(t, est, (t, gt), (t, inp))
    assert s["e_m"].shape == s["e_in_m"].shape == s["omega_n"].shape == (n,)
    np.testing.assert_allclose(s["est_aligned"][:, :2], gt[:, :2], atol=1e-9)
    np.testing.assert_allclose(s["omega_n"], s["e_m"] / s["e_in_m"])
    np.testing.assert_array_equal(s["index"], np.arange(n))


# ---------------------------------------------------------------- consistency (NEES)


def test_consistency_of_a_gaussian_estimator_and_of_an_overconfident_one():
    rng = np.random.default_rng(3)
    n = 20000
    gt = _trajectory(n, seed=1)
    a = rng.normal(size=(n, 3, 3)) * [0.05, 0.05, 0.1]
    cov = a @ a.transpose(0, 2, 1) + np.diag([1e-4, 1e-4, 1e-3])
    err = np.einsum("nij,nj->ni", np.linalg.cholesky(cov), rng.normal(size=(n, 3)))
    est = gt - err
    est[:, 2] = wrap_angle(est[:, 2])
    ok = metrics.consistency(est, cov, gt)
    assert ok["nees_steps"] == n
    assert abs(ok["nees_mean"] - 3.0) < 4 * math.sqrt(6 / n)  # chi-square(3): mean 3, var 6
    assert abs(ok["nees_median"] - 2.3660) < 0.05  # chi-square(3) median
    assert ok["nees_outside_999"] < 0.003
    over = metrics.consistency(est, 0.1 * cov, gt)  # claims 10x less variance than it has
    assert abs(over["nees_mean"] - 30.0) < 40 * math.sqrt(6 / n)
    assert over["nees_outside_999"] > 0.2


def test_consistency_wraps_the_heading_and_skips_undefined_covariances():
    gt = np.array([[0.0, 0.0, math.pi - 0.01], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    est = np.array([[0.0, 0.0, -math.pi + 0.01], [1.0, 0.0, 0.0], [2.0, 0.1, 0.0]])
    cov = np.stack([np.diag([1.0, 1.0, 1e-4]), np.zeros((3, 3)), np.diag([0.01, 0.01, 1.0])])
    out = metrics.consistency(est, cov, gt)
    assert out["nees_steps"] == 2  # the zero covariance is left out
    # step 0: heading error -0.02 rad (wrapped), variance 1e-4 -> 4; step 2: 0.1^2 / 0.01 = 1
    assert out["nees_mean"] == pytest.approx(2.5)
    with pytest.raises(TslamError, match="cov has shape"):
        metrics.consistency(est, cov[:2], gt)
    empty = metrics.consistency(est, np.zeros((3, 3, 3)), gt)
    assert empty["nees_steps"] == 0 and math.isnan(empty["nees_mean"])
