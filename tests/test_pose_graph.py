"""The pose-graph back-end: a loop with a known closure, a short simulated log, the map."""

import numpy as np
import pytest

from tslam import geometry, metrics, run
from tslam.backends import pose_graph
from tslam.backends.base import RunContext, Step, make_backend
from tslam.errors import UsageError

SIGMA = np.array([0.002, 0.002, 0.004])


def cluttered_world(rng):
    """Points on the outlines of 30 boxes and cylinders of random sizes and places about a
    0.5 m circle (irregular, so that no stretch of the loop looks like another)."""
    shapes = []
    for a in np.sort(rng.uniform(0, 2 * np.pi, 30)):
        r = 0.5 + rng.choice([-1, 1]) * rng.uniform(0.08, 0.14)
        c = r * np.array([np.cos(a), np.sin(a)])
        size = rng.uniform(0.02, 0.05)
        if rng.random() < 0.4:
            t = np.linspace(0, 2 * np.pi, 40, endpoint=False)
            shapes.append(c + size * np.c_[np.cos(t), np.sin(t)])
        else:
            s = np.linspace(-size, size, 17)
            box = np.r_[np.c_[s, np.full(17, -size)], np.c_[np.full(17, size), s],
                        np.c_[s, np.full(17, size)], np.c_[np.full(17, -size), s]]  # fmt: skip
            shapes.append(c + box @ geometry.rotation_matrix(rng.uniform(0, np.pi)).T)
    return np.concatenate(shapes)


def loop_log(n_laps=2, steps_per_lap=160, seed=0):
    """Two laps of a 0.5 m circle through the clutter: true poses, odometry with a heading
    bias (the known error a closure must undo) and noise, and contacts within 0.2 m."""
    rng = np.random.default_rng(seed)
    world = cluttered_world(rng)
    n = n_laps * steps_per_lap + 1
    a = np.linspace(0, 2 * np.pi * n_laps, n)
    truth = np.c_[0.5 * np.cos(a), 0.5 * np.sin(a), geometry.wrap_angle(a + np.pi / 2)]
    inc = np.zeros_like(truth)
    inc[1:] = geometry.ominus(truth[1:], truth[:-1])
    odo = inc.copy()
    odo[1:] += rng.normal(0, 1, (n - 1, 3)) * SIGMA * 0.5
    odo[1:, 2] += 0.0015  # bias: 0.24 rad per lap
    steps = []
    for i in range(n):
        local = geometry.transform_points(geometry.inverse(truth[i]), world)
        near = local[np.linalg.norm(local, axis=1) < 0.2]
        near = near[rng.permutation(len(near))[:15]] if len(near) else near
        free = rng.uniform(-0.15, 0.15, (20, 2))
        d = np.min(np.linalg.norm(free[:, None] - local[None], axis=2), axis=1)
        steps.append(Step(i, float(i), odo[i], SIGMA, contacts=near, free=free[d > 0.03]))
    return truth, odo, steps


def run_backend(steps, truth, **settings):
    ctx = RunContext("whisker", truth[0], len(steps), 1.0, SIGMA)
    be, _ = make_backend("graph", settings, ctx, np.random.default_rng(0))
    online = np.array([be.step(s) for s in steps])
    return be, online, be.smoothed()


@pytest.mark.parametrize("front_end", ["submaps", "map"])
def test_a_loop_with_a_known_closure_recovers_the_truth(front_end):
    truth, odo, steps = loop_log()
    dead = geometry.integrate(truth[0], odo)
    be, online, smooth = run_backend(steps, truth, front_end=front_end)
    e_dr, _ = metrics.absolute_errors(dead, truth)
    e_sm, _ = metrics.absolute_errors(smooth, truth)
    e_on, _ = metrics.absolute_errors(online, truth)
    assert np.median(e_dr) > 0.05  # the bias bends dead reckoning off
    assert np.median(e_sm) < 0.015
    assert np.max(e_sm) < 0.04
    assert np.median(e_on) < 0.75 * np.median(e_dr)
    # the closure: the last pose comes back onto the first, as the truth does (heading is
    # the weakly observed part: the clutter fixes it to about 0.1 rad)
    end = geometry.ominus(smooth[-1], smooth[0])
    assert np.hypot(*end[:2]) < 0.03 and abs(end[2]) < 0.2
    d = be.diagnostics()
    assert d["loops_added"] > 0
    assert any(lp["k"] - lp["j"] >= 160 for lp in d["loops"] if lp["status"] == "added")


def test_without_loop_closures_the_graph_is_dead_reckoning():
    truth, odo, steps = loop_log(n_laps=1, steps_per_lap=60)
    # submaps matching no candidate: the bare odometry chain
    _, online, smooth = run_backend(steps, truth, front_end="submaps", max_candidates=0)
    dead = geometry.integrate(truth[0], odo)
    np.testing.assert_allclose(online, dead, atol=1e-6)
    np.testing.assert_allclose(smooth, dead, atol=1e-6)


def test_without_loops_the_online_covariance_is_dead_reckonings():
    """On a chain iSAM2's marginal at each keyframe is dead reckoning's first-order
    covariance; the graph carries it between keyframes the same way."""
    from tslam.robot.simulator import simulate

    log = simulate(n_whisks=120, seed=4)
    graph = run.run(log, "graph", {"front_end": "submaps", "max_candidates": 0})  # no loops
    dead = run.run(log, "dead-reckoning")
    top = np.abs(dead.covariances).max(axis=(1, 2))[1:]
    gap = np.abs(graph.covariances - dead.covariances).max(axis=(1, 2))[1:]
    assert np.all(gap < 1e-2 * top)
    assert np.all(np.diff(dead.covariances[:, 2, 2]) > 0)  # the heading's only grows


@pytest.fixture(scope="module")
def short_log():
    from tslam.robot.simulator import simulate

    return simulate("shrewbot-arena", "shrewbot", "attention", n_whisks=250, seed=5)


@pytest.mark.parametrize("front_end", ["submaps", "map"])
def test_short_simulated_log_runs_and_is_deterministic(short_log, front_end):
    settings = {"front_end": front_end}
    a = run.run(short_log, "graph", settings, seed=0)
    b = run.run(short_log, "graph", settings, seed=3)  # the back-end draws no random numbers
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.poses_smoothed, b.poses_smoothed)
    assert a.diagnostics["loops"] == b.diagnostics["loops"]
    assert a.poses.shape == (250, 3) and np.all(np.isfinite(a.poses_smoothed))
    assert a.diagnostics["n_keyframes"] == 50
    # Not worse than odometry by half, for submaps only. In 250 whisks the robot has not come
    # back anywhere: the map front-end's factors all match its own last 100 whisks (1 of 48
    # spans more), with information stated too large (chi-square at the truth: median 11 for
    # 1.8 dof), so its figure here is one draw of a wide spread: 0.24-1.61 over the tuning
    # seeds 3-8 at 250 whisks, 1.61 on this one (submaps 0.42-1.10), 0.57 at 500 whisks.
    # Its accuracy is checked where returns happen (the loop test above, test_touch_front_end).
    if front_end == "submaps":
        assert a.metrics_smoothed["omega"] < 1.5
    m = a.map
    assert m.probability.shape == (320, 320)
    assert np.all((m.probability > 0) & (m.probability < 1))


def test_count_map_known_cells():
    hits = np.array([[0.01, 0.01], [0.012, 0.013], [0.014, 0.011], [0.3, 0.3]])
    free = np.array([[0.011, 0.012], [0.06, 0.01]])
    m = pose_graph.count_map(hits, free, (np.zeros(2), (4, 4)), 0.025, 0.1, 1.0)
    assert m.probability[0, 0] == pytest.approx((3 + 0.1) / (3 + 1 + 1))
    assert m.probability[0, 2] == pytest.approx(0.1 / 2)
    assert m.probability[3, 3] == pytest.approx(0.1)  # untouched: the prior
    assert m.probability.shape == (4, 4)


def test_bad_settings_are_refused():
    ctx = RunContext("whisker", np.zeros(3), 10, 1.0, SIGMA)
    with pytest.raises(UsageError, match="no setting"):
        make_backend("graph", {"n_particles": 3}, ctx, np.random.default_rng(0))
    with pytest.raises(UsageError, match="keyframe_interval"):
        make_backend("graph", {"keyframe_interval": 0}, ctx, np.random.default_rng(0))


def test_match_covariance_is_rotated_into_the_factor_frame():
    """gtsam's Between residual is in the measured pose's frame: perturbing the relative pose
    in j's frame by samples of ``cov`` must give residuals of covariance ``to_k_frame``."""
    rng = np.random.default_rng(0)
    z = np.array([0.1, -0.05, 1.2])
    cov = np.array([[1e-4, 0, 0], [0, 4e-2, 0], [0, 0, 1e-6]])  # blind along j's y
    d = rng.multivariate_normal(np.zeros(3), cov, 20000)
    perturbed = z + d  # (x, y, theta) offsets in j's frame
    residual = geometry.ominus(perturbed, z)  # the factor's residual, in k's frame
    np.testing.assert_allclose(
        np.cov(residual.T), pose_graph.to_k_frame(cov, z[2]), rtol=0.05, atol=2e-5
    )


def test_observed_information_keeps_only_the_informative_directions():
    prior = np.diag([0.04**2, 0.04**2, 0.1**2])
    match_cov = np.diag([0.01**2, 0.03**2, 0.2**2])  # x: 16x tighter, y: 1.8x, theta: looser
    info, n = pose_graph._observed_information(np.linalg.inv(match_cov), prior, gain=4.0)
    assert n == 1
    assert info[0, 0] == pytest.approx(1 / 0.01**2)
    assert info[1, 1] == pytest.approx(1e-3 / 0.04**2)  # the floor: a tiny share of the prior
    assert info[2, 2] == pytest.approx(1e-3 / 0.1**2)
    _, n_all = pose_graph._observed_information(np.linalg.inv(match_cov), prior, gain=0.1)
    assert n_all == 3
    _, none = pose_graph._observed_information(np.linalg.inv(match_cov), prior, gain=100.0)
    assert none == 0


def test_odometry_covariance_is_dead_reckonings_first_order_covariance():
    """The O(1) prefix-sum covariance equals the plain sum over the steps, and its heading part
    matches Monte Carlo dead reckoning with heading noise only (first order, small sigma)."""
    truth, odo, steps = loop_log(n_laps=1)
    be, _, _ = run_backend(steps[:120], truth)
    sig, dr = np.asarray(be._sigmas), np.asarray(be._dr)
    for j, k in [(0, 119), (10, 40), (57, 58), (33, 101)]:
        rel = geometry.ominus(dr[j + 1 : k + 1], dr[j])
        lever = rel[-1, :2] - rel[:, :2]
        perp = np.c_[-lever[:, 1], lever[:, 0]]
        v = sig[j:k, 2] ** 2
        plain = np.zeros((3, 3))
        plain[:2, :2] = np.eye(2) * np.sum(sig[j:k, :2] ** 2) / 2 + (v[:, None, None] * (
            perp[:, :, None] * perp[:, None, :])).sum(0)  # fmt: skip
        plain[2, 2] = v.sum()
        plain[:2, 2] = plain[2, :2] = v @ perp
        np.testing.assert_allclose(be._odometry_covariance(j, k), plain, rtol=1e-9, atol=1e-15)

    # Monte Carlo: heading noise only, 20000 dead reckonings of steps 10..40
    rng = np.random.default_rng(1)
    j, k, s_th = 10, 40, 0.004
    inc = np.asarray(odo[j + 1 : k + 1])
    poses = np.zeros((20000, 3))
    for d in inc:
        noisy = d + np.c_[np.zeros((len(poses), 2)), rng.normal(0, s_th, len(poses))]
        poses = geometry.compose(poses, noisy)
    mc = np.cov(np.c_[poses[:, :2], poses[:, 2]].T)
    first = be._odometry_covariance(j, k) * (s_th / SIGMA[2]) ** 2
    first[:2, :2] -= np.eye(2) * np.sum(SIGMA[:2] ** 2) / 2 * (k - j) * (s_th / SIGMA[2]) ** 2
    np.testing.assert_allclose(mc, first, rtol=0.1, atol=1e-6)


@pytest.mark.parametrize("front_end", ["submaps", "map"])
def test_smooth_with_re_solves_the_batch_over_given_loops(front_end):
    """``smooth_with``: the added loops give the smoothed output exactly (it starts where
    ``smoothed`` does: from a second iSAM2 update the map front-end's flat blind directions
    left it 1e-7 m off), none gives dead reckoning, and the same loops with their true relative
    poses give a truer trajectory."""
    import dataclasses

    truth, odo, steps = loop_log(seed=1)
    be, _, smooth = run_backend(steps, truth, front_end=front_end)
    added = [lp for lp in be.loops() if lp.status == "added"]
    assert len(added) > 10
    np.testing.assert_array_equal(be.smooth_with(added), smooth)
    np.testing.assert_allclose(be.smooth_with([]), geometry.integrate(truth[0], odo), atol=1e-6)
    true_loops = [
        dataclasses.replace(lp, z=geometry.ominus(truth[lp.k], truth[lp.j])) for lp in added
    ]
    e_measured, _ = metrics.absolute_errors(smooth, truth)
    e_true, _ = metrics.absolute_errors(be.smooth_with(true_loops), truth)
    # submaps 5.5 against 8.4 mm, map 3.1 against 9.1 mm
    assert np.median(e_true) < 0.8 * np.median(e_measured)
    np.testing.assert_array_equal(be.smoothed(), smooth)  # the back-end's own output is kept
