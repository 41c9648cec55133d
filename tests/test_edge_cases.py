"""Edge cases found by mutation testing (benchmarks/mutation/survivors.md): each test here
kills a mutant of the core maths that the rest of the suite let survive, and says in its
name what behaviour the mutant broke."""

import warnings

import numpy as np
import pytest

from tslam import geometry, resampling
from tslam.errors import TslamError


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
