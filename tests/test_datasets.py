"""Dataset names: simulated recipes, NAME@SEED realisations, their cache names."""

import numpy as np
import pytest

from tslam import datasets
from tslam.errors import UsageError
from tslam.robot import simulator


def test_name_at_seed_is_the_recipe_with_another_seed():
    base = datasets.recipe("shrewbot-arena")
    other = datasets.recipe("shrewbot-arena@7")
    assert other == {**base, "seed": 7}
    assert datasets.recipe("intel") is None and datasets.recipe("nonsense@3") is None
    assert datasets.is_simulated("square-arena@12") and not datasets.is_simulated("intel")
    # Cache files are named by the recipe, so two seeds never share one.
    assert datasets.recipe_hash("shrewbot-arena@7") != datasets.recipe_hash("shrewbot-arena")
    assert datasets.recipe_hash("shrewbot-arena@7") == datasets.recipe_hash("shrewbot-arena@7")


def test_a_bad_seed_or_an_unknown_name_is_a_usage_error():
    with pytest.raises(UsageError, match="simulator seed"):
        datasets.recipe("shrewbot-arena@seven")
    with pytest.raises(UsageError, match="no such log or dataset"):
        datasets.resolve("no-such-arena@3")


def test_a_seeded_name_resolves_to_that_seeds_log(tmp_path, monkeypatch):
    monkeypatch.setenv("TSLAM_CACHE", str(tmp_path))
    monkeypatch.setitem(
        datasets.SIMULATED, "tiny", {**datasets.SIMULATED["shrewbot-arena"], "n_whisks": 30}
    )
    path, relations = datasets.resolve("tiny@5")
    assert relations is None and path.parent == tmp_path and "seed5" in path.name
    log = datasets.load_whisker_log("tiny@5")
    again = simulator.simulate(**{**datasets.SIMULATED["tiny"], "seed": 5})
    np.testing.assert_array_equal(log.pose_gt, again.pose_gt)
    assert not np.array_equal(log.pose_gt, datasets.load_whisker_log("tiny").pose_gt)
