"""A match's runner-up: the best peak's own shoulder (a corridor's slide) or a peak of its own
(a look-alike place one period off), told apart by the valley between them."""

from types import SimpleNamespace

import numpy as np
import pytest

from tslam import matching as sm

SEARCH = sm.SearchOptions(free_weight=0.0)


def corridor(length=12.0, width=2.0, recess_every=None, spacing=0.05):
    """Two parallel walls along x; with ``recess_every``, a 0.6 m wide, 0.3 m deep recess in the
    upper wall every so many metres (a look-alike pattern)."""
    x = np.arange(0.0, length, spacing)
    upper = np.column_stack([x, np.full_like(x, width / 2)])
    if recess_every is not None:
        inside = (x % recess_every) < 0.6
        upper[inside, 1] += 0.3
    lower = np.column_stack([x, np.full_like(x, -width / 2)])
    return np.vstack([upper, lower])


def result(best, second):
    return SimpleNamespace(
        search_pose=np.asarray(best, float), second_pose=np.asarray(second, float)
    )


def test_a_slide_along_a_corridor_is_the_best_peaks_shoulder():
    """A 4 m stretch of a plain corridor seen from 4 m in: sliding it 0.3 m along itself
    loses score only where its ends pass the reference's ends, without a valley."""
    ref = sm.Reference.build(corridor(), 0.1, 0.1, margin=2.0)
    source = corridor(4.0) + [4.0, 0.0]
    assert sm.runner_up_is_shoulder(ref, source, result([0, 0, 0], [0.3, 0, 0]), SEARCH)


def test_a_look_alike_place_one_period_off_is_a_peak_of_its_own():
    """Recesses every 1.8 m: one period along, the recesses line up again; half a period along
    they do not, so the score falls below the runner-up's on the way there."""
    ref = sm.Reference.build(corridor(recess_every=1.8), 0.1, 0.1, margin=2.0)
    source = corridor(4.0, recess_every=1.8) + [3.6, 0.0]  # starts on a recess, as the reference
    best = [0.0, 0.0, 0.0]
    assert not sm.runner_up_is_shoulder(ref, source, result(best, [1.8, 0, 0]), SEARCH)
    assert sm.runner_up_is_shoulder(ref, source, result(best, [0.04, 0, 0]), SEARCH)


@pytest.mark.parametrize("second", [[np.nan] * 3])
def test_no_runner_up_is_no_shoulder(second):
    ref = sm.Reference.build(corridor(), 0.1, 0.1, margin=1.0)
    assert not sm.runner_up_is_shoulder(ref, corridor(4.0), result([0, 0, 0], second), SEARCH)
