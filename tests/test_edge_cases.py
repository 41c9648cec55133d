"""Edge cases found by mutation testing (benchmarks/mutation/survivors.md): each test here
kills a mutant of the core maths that the rest of the suite let survive, and says in its
name what behaviour the mutant broke."""

import warnings

import numpy as np
import pytest

from tslam import resampling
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
