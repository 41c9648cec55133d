import numpy as np
import pytest

from tslam import geometry, odometry
from tslam.errors import TslamError


def synthetic_motion(rng, n=4000):
    inc = np.column_stack([rng.uniform(0.0, 0.1, n), rng.normal(0, 0.02, n), rng.normal(0, 0.2, n)])
    inc[0] = 0
    return inc


def test_fit_recovers_generating_gains_and_sigmas():
    rng = np.random.default_rng(1)
    raw = synthetic_motion(rng)
    gain = np.array([1.1, 0.9, 1.05])
    sigma = np.array([0.004, 0.002, 0.01])
    gt = gain * raw + rng.normal(0, sigma, raw.shape)  # the model: gt = G raw + Gamma
    gt[0] = 0
    model = odometry.fit_odometry_model(raw, gt)
    np.testing.assert_allclose(model.gain, gain, rtol=0.01)
    np.testing.assert_allclose(model.sigma, sigma, rtol=0.05)
    rms = np.sqrt(np.mean(gt[1:] ** 2, axis=0))
    np.testing.assert_allclose(model.relative_sigma, model.sigma / rms)
    assert model.n == len(gt) - 1


def test_fit_is_exact_on_noise_free_data():
    rng = np.random.default_rng(2)
    gt = synthetic_motion(rng, 50)
    model = odometry.fit_odometry_model(gt / [2.0, 4.0, 0.5], gt)
    np.testing.assert_allclose(model.gain, [2.0, 4.0, 0.5])
    np.testing.assert_allclose(model.sigma, 0, atol=1e-12)
    np.testing.assert_allclose(model.corrected(gt / [2.0, 4.0, 0.5]), gt)


def test_mix_input_endpoints_and_middle():
    od, gt = np.ones((3, 3)), np.zeros((3, 3))
    np.testing.assert_allclose(odometry.mix_input(od, gt, 1.0), od)
    np.testing.assert_allclose(odometry.mix_input(od, gt, 0.0), gt)
    np.testing.assert_allclose(odometry.mix_input(od, gt, 0.25), 0.25)
    with pytest.raises(TslamError):
        odometry.mix_input(od, gt, 1.5)


def test_increments_and_dead_reckoning_invert_each_other():
    rng = np.random.default_rng(3)
    poses = geometry.integrate([0.3, 0.2, 1.0], synthetic_motion(rng, 100))
    inc = odometry.increments(poses)
    assert np.all(inc[0] == 0)
    rebuilt = odometry.dead_reckoning(poses[0], inc)
    np.testing.assert_allclose(rebuilt, poses, atol=1e-10)


def test_fit_rejects_degenerate_input():
    with pytest.raises(TslamError):
        odometry.fit_odometry_model(np.zeros((10, 3)), np.ones((10, 3)))
    with pytest.raises(TslamError):
        odometry.fit_odometry_model(np.ones((10, 3)), np.ones((9, 3)))


def test_propagated_covariance_matches_monte_carlo():
    """First order against 200,000 draws, with small noise so that first order is exact to
    about a percent: the heading's uncertainty swings the increment's translation."""
    rng = np.random.default_rng(0)
    pose = np.array([0.3, -0.2, 0.7])
    cov = np.array([[4e-6, 1e-6, 2e-6], [1e-6, 9e-6, -1e-6], [2e-6, -1e-6, 1e-4]])
    inc = np.array([0.05, 0.02, 0.3])
    sigma = np.array([0.002, 0.003, 0.01])
    n = 200_000
    start = pose + rng.multivariate_normal(np.zeros(3), cov, n)
    end = geometry.compose(start, inc + sigma * rng.standard_normal((n, 3)))
    mean = geometry.compose(pose, inc)
    d = end - mean
    d[:, 2] = geometry.wrap_angle(d[:, 2])
    got = odometry.propagate_covariance(pose, inc, cov, sigma)
    empirical = d.T @ d / n
    scale = np.sqrt(np.diag(got))
    assert np.all(np.abs((empirical - got) / np.outer(scale, scale)) < 0.02)
    # a pure turn in place adds only the heading noise, whatever the translation noise
    still = odometry.propagate_covariance(pose, [0.0, 0.0, 0.5], np.zeros((3, 3)), [0, 0, 0.1])
    np.testing.assert_allclose(still, np.diag([0.0, 0.0, 0.01]), atol=1e-15)


def test_dead_reckonings_covariance_covers_its_error_on_a_simulated_log():
    """The odometry model's sigmas are fitted on the log, so dead reckoning's propagated
    covariance should be consistent: NEES near 3 (chi-square, 3 dof). One realisation is
    strongly correlated in time, hence the loose bounds; forgetting the heading's lever
    (the usual mistake) gives NEES in the hundreds on this log."""
    from tslam.robot.simulator import simulate
    from tslam.run import run

    res = run(simulate(n_whisks=300, seed=4), "dead-reckoning", noise_level=1.0)
    assert res.covariances.shape == (300, 3, 3)
    np.testing.assert_array_equal(res.covariances[0], np.zeros((3, 3)))
    assert res.metrics["nees_steps"] == 299  # the first step's zero covariance is left out
    assert 1.0 < res.metrics["nees_mean"] < 8.0
    assert res.metrics["nees_outside_999"] < 0.05
