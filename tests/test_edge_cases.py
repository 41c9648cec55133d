"""Edge cases found by mutation testing (benchmarks/mutation/survivors.md): each test here
kills a mutant of the core maths that the rest of the suite let survive, and says in its
name what behaviour the mutant broke."""

import warnings

import numpy as np
import pytest

from tslam import geometry, metrics, resampling
from tslam.errors import TslamError
from tslam.logs.relations import Relations


class FixedUniform:
    """A generator whose uniform draws are all ``u``."""

    def __init__(self, u):
        self.u = u

    def random(self, size=None):
        return self.u if size is None else np.full(size, self.u)


# ---------------------------------------------------------------- resampling
@pytest.mark.parametrize(
    "scheme", [resampling.low_variance_resample, resampling.stratified_resample]
)
@pytest.mark.parametrize("n", [3, 5, 10])
def test_a_pointer_rounded_up_to_one_still_picks_the_last_particle(scheme, n):
    # the largest draw below 1 makes (u + n - 1) / n round to exactly 1.0: the index must
    # stay on the last particle, not run off the end
    u = np.nextafter(1.0, 0.0)
    assert (u + n - 1) / n == 1.0
    idx = scheme(np.ones(n), FixedUniform(u))
    assert idx.min() >= 0 and idx.max() == n - 1


def test_the_effective_sample_size_is_not_rounded():
    # weights 1/4, 1/4, 1/2: 1 / (1/16 + 1/16 + 1/4) = 8/3
    assert resampling.effective_sample_size([1.0, 1.0, 2.0]) == pytest.approx(8.0 / 3.0)


def test_residual_resampling_of_whole_copies_draws_nothing_and_warns_nothing():
    # N w = 1 and 3 exactly: no residual is left to draw from
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        idx = resampling.residual_resample([0.25, 0.75, 0.0, 0.0], rng)
    assert idx.tolist() == [0, 1, 1, 1]
    assert rng.bit_generator.state == state


def test_no_weights_is_refused_as_such():
    with pytest.raises(TslamError, match="no weights"):
        resampling.normalise([])


@pytest.mark.parametrize("negative", [-0.5, -1e-12])
def test_a_slightly_negative_weight_is_refused(negative):
    with pytest.raises(TslamError, match="non-negative"):
        resampling.normalise([1.0, negative, 1.0])


def test_residual_resampling_by_hand():
    # N w = 0.4, 0.8, 1.2, 1.6: whole copies 0, 0, 1, 1 and two draws from the residuals
    # 0.4, 0.8, 0.2, 0.6 (shares 0.2, 0.4, 0.1, 0.3), so in expectation N w again
    w = np.array([0.1, 0.2, 0.3, 0.4])
    grid = 1000
    copies = np.zeros(4)
    for k in range(grid):
        idx = resampling.residual_resample(w, FixedUniform((k + 0.5) / grid))
        assert np.all(np.bincount(idx, minlength=4) >= [0, 0, 1, 1])
        copies += np.bincount(idx, minlength=4)
    np.testing.assert_allclose(copies / grid, [0.4, 0.8, 1.2, 1.6], atol=4 / grid)
    # a draw of 0.65 falls in the third particle's residual share, [0.6, 0.7)
    assert resampling.residual_resample(w, FixedUniform(0.65)).tolist() == [2, 2, 2, 3]
    # N w = 0.6, 1.4: one whole copy and one draw, shares 0.6 and 0.4
    assert resampling.residual_resample([0.3, 0.7], FixedUniform(0.5)).tolist() == [0, 1]


# ---------------------------------------------------------------- geometry
def test_rotation_matrices_of_an_array_of_angles_of_any_shape():
    theta = np.linspace(-3.0, 3.0, 6).reshape(2, 3)
    r = geometry.rotation_matrix(theta)
    assert r.shape == (2, 3, 2, 2)
    for i in range(2):
        for j in range(3):
            c, s = np.cos(theta[i, j]), np.sin(theta[i, j])
            np.testing.assert_array_equal(r[i, j], [[c, -s], [s, c]])


def _quaternion(roll, pitch, yaw):
    """(qx, qy, qz, qw) of yaw about z, then pitch about y, then roll about x (ZYX)."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return [
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ]


def test_a_tum_row_with_roll_and_pitch_keeps_its_yaw():
    rows = np.array([[0.0, 1.0, 2.0, 0.3, *_quaternion(0.3, -0.2, 0.5)]])
    t, poses = geometry.from_tum(rows)
    np.testing.assert_allclose(poses, [[1.0, 2.0, 0.5]], atol=1e-12)


def test_many_poses_to_gtsam_and_back():
    poses = np.array([[0.0, 1.0, 0.5], [2.0, -1.0, -3.0], [0.5, 0.5, 3.0]])
    back = geometry.from_gtsam(geometry.to_gtsam(poses))
    np.testing.assert_allclose(back, poses, atol=1e-12)


def test_one_point_aligns_by_translation_alone():
    h = geometry.align_2d([[1.0, 2.0]], [[4.0, -1.0]])
    np.testing.assert_allclose(h, [3.0, -3.0, 0.0], atol=1e-12)


def test_coincident_points_align_without_a_turn():
    # every point in one place: no direction to fix a rotation by, so none is applied
    h = geometry.align_2d([[1.0, 1.0]] * 3, [[2.0, 3.0]] * 3)
    np.testing.assert_allclose(h, [1.0, 2.0, 0.0], atol=1e-12)


def test_no_points_to_align_is_refused():
    with pytest.raises(TslamError, match="no points"):
        geometry.align_2d(np.zeros((0, 2)), np.zeros((0, 2)))


@pytest.mark.parametrize("turn", [np.pi / 2, -np.pi / 2])
def test_an_exact_quarter_turn_is_aligned(turn):
    # the centred point sets' dot product is exactly 0 here: the turn is all in the cross term
    src = np.array([[1.0, 0.0], [-1.0, 0.0]])
    dst = np.array([[0.0, 1.0], [0.0, -1.0]]) * np.sign(turn)  # written out: cos is not 0
    h = geometry.align_2d(src, dst)
    np.testing.assert_allclose(h, [0.0, 0.0, turn], atol=1e-12)


def test_weighted_alignment_ignores_a_zero_weight_outlier():
    src = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [5.0, 5.0]])
    dst = geometry.transform_points(np.array([1.0, -2.0, 0.7]), src)
    dst[3] += [3.0, -4.0]
    h = geometry.align_2d(src, dst, weights=[1.0, 1.0, 1.0, 0.0])
    np.testing.assert_allclose(h, [1.0, -2.0, 0.7], atol=1e-12)


@pytest.mark.parametrize("n_times", [2, 4])
def test_to_tum_refuses_a_different_number_of_times(n_times):
    with pytest.raises(TslamError, match="timestamps"):
        geometry.to_tum(np.arange(n_times), np.zeros((3, 3)))


def test_poses_with_four_columns_are_refused():
    with pytest.raises(TslamError, match="shape"):
        geometry.compose(np.zeros((2, 4)), np.zeros((2, 4)))


def test_composition_over_two_leading_axes_is_element_by_element():
    rng = np.random.default_rng(5)
    a, d = rng.normal(size=(2, 4, 3)), rng.normal(size=(2, 4, 3))
    out = geometry.compose(a, d)
    assert out.shape == (2, 4, 3)
    for i in range(2):
        for j in range(4):
            np.testing.assert_allclose(out[i, j], geometry.compose(a[i, j], d[i, j]), atol=1e-12)


# ---------------------------------------------------------------- metrics
def test_one_pose_is_scored_and_no_pose_is_refused():
    e, _ = metrics.absolute_errors([[1.0, 2.0, 0.0]], [[1.5, 2.0, 0.0]])
    np.testing.assert_allclose(e, [0.0], atol=1e-12)  # one point aligns exactly
    with pytest.raises(TslamError, match="no poses"):
        metrics.absolute_errors(np.zeros((0, 3)), np.zeros((0, 3)))


def test_matching_against_no_times_finds_nothing():
    assert metrics.match_times([0.0, 1.0], [], 0.1).tolist() == [-1, -1]


def test_zeta_longer_than_the_run_is_undefined_and_says_so(caplog):
    gt = np.c_[np.arange(3.0), np.zeros(3), np.zeros(3)]
    with caplog.at_level("WARNING", logger="tslam.metrics"):
        assert np.isnan(metrics.zeta(gt, gt, gt, 3))
    assert "undefined" in caplog.text


def test_evaluate_scores_zeta_on_two_poses():
    # one interval: the truth moves 1 m, the input 2 m, the estimate 1.5 m: zeta = 0.5 / 1
    t = np.array([0.0, 1.0])
    line = lambda xs: np.c_[xs, np.zeros(2), np.zeros(2)]  # noqa: E731
    out = metrics.evaluate(
        t, line([0.0, 1.5]), reference=(t, line([0.0, 1.0])), odometry=(t, line([0.0, 2.0])),
        zeta_interval_s=1.0,
    )  # fmt: skip
    assert out["zeta_1s"] == pytest.approx(0.5)


def test_a_time_just_after_the_first_reference_time_matches_it():
    assert metrics.match_times([1.0], [0.0, 10.0], 2.0).tolist() == [0]


def test_evaluate_at_one_instant_leaves_zeta_undefined():
    t = np.array([5.0, 5.0])
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    out = metrics.evaluate(t, poses, reference=(t, poses), odometry=(t, poses))
    assert np.isnan(out["zeta_1800s"])


def test_evaluate_says_why_omega_needs_a_reference(caplog):
    t = np.arange(3.0)
    poses = np.zeros((3, 3))
    with caplog.at_level("INFO", logger="tslam.metrics"):
        out = metrics.evaluate(t, poses, odometry=(t, poses))
    assert out == {} and "need both" in caplog.text


@pytest.mark.parametrize("shape", [(2, 4), (3,)])
def test_poses_of_another_shape_are_not_scored(shape):
    with pytest.raises(TslamError, match="shape"):
        metrics.absolute_errors(np.zeros(shape), np.zeros(shape))


def test_relation_errors_warn_only_when_nothing_is_scored(caplog):
    t = np.array([0.0, 1.0])
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    with caplog.at_level("WARNING", logger="tslam.metrics"), warnings.catch_warnings():
        warnings.simplefilter("error")  # one relation: its sample std is NaN, silently
        one = metrics.relation_errors(t, poses, Relations([0.0], [1.0], [[1.0, 0.0, 0.0]]))
    assert one["relations_n"] == 1 and np.isnan(one["relations_trans_abs_std_m"])
    assert caplog.text == ""
    with caplog.at_level("WARNING", logger="tslam.metrics"):
        metrics.relation_errors(t, poses, Relations([9.0], [10.0], [[1.0, 0.0, 0.0]]))
    assert "no relation" in caplog.text


def test_interval_steps_refuses_one_time_and_times_that_run_backwards():
    with pytest.raises(TslamError, match="at least 2"):
        metrics.interval_steps([1.0], 10.0)
    with pytest.raises(TslamError, match="not a positive time"):
        metrics.interval_steps([3.0, 2.0, 1.0], 10.0)


def test_error_series_notes_unmatched_poses_only_when_there_are_some(caplog):
    t = np.arange(4.0)
    poses = np.zeros((4, 3))
    with caplog.at_level("INFO", logger="tslam.metrics"):
        metrics.error_series(t, poses, (t, poses))
    assert "matched" not in caplog.text
    with caplog.at_level("INFO", logger="tslam.metrics"):
        metrics.error_series(t, poses, (t[:3], poses[:3]))
    assert "3 of 4 estimated poses matched" in caplog.text


def test_statistics_of_no_value_and_of_one():
    assert all(np.isnan(v) for v in metrics.statistics([]).values())
    one = metrics.statistics([2.0])
    assert one == {"rmse": 2.0, "mean": 2.0, "median": 2.0, "std": 0.0, "min": 2.0, "max": 2.0}


def test_the_nees_bound_is_chi_square_3_at_0999():
    from scipy.stats import chi2

    assert metrics.NEES_999 == pytest.approx(chi2.ppf(0.999, 3), rel=1e-12)


def test_nees_is_undefined_where_the_covariance_is_not_finite():
    est = np.zeros((2, 3))
    gt = np.array([[0.1, 0.0, 0.0], [0.1, 0.0, 0.0]])
    cov = np.stack([np.eye(3) * 0.01, np.full((3, 3), np.nan)])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        values = metrics.nees(est, cov, gt)
    assert values[0] == pytest.approx(1.0) and np.isnan(values[1])
