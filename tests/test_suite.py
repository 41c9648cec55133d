"""The benchmark suite: worlds x behaviours x named seeds as sweep logs."""

import pytest

from tslam import datasets, sweep
from tslam.errors import UsageError
from tslam.logs import whisker

SUITE = {
    "worlds": ["l-room", "building"],
    "behaviours": ["attention", "exploration"],
    "whisks": 30,
    "tuning_seeds": [1, 2],
    "evaluation_seeds": [101, 102, 103],
}


def test_a_suite_expands_to_every_world_behaviour_and_named_seed():
    logs = sweep.suite_logs(SUITE, "suite.yaml")
    assert len(logs) == 2 * 2 * 3 and len(set(logs)) == len(logs)
    assert (
        logs[0] == "sim:l-room:attention:30@101" and logs[-1] == "sim:building:exploration:30@103"
    )
    tuning = sweep.suite_logs({**SUITE, "run": "tuning"}, "suite.yaml")
    assert {log.rsplit("@", 1)[1] for log in tuning} == {"1", "2"}


@pytest.mark.parametrize(
    "change, message",
    [
        ({"tuning_seeds": [1, 101]}, r"seeds \[101\] are both tuning and evaluation"),
        ({"run": "all"}, "suite.run must be"),
        ({"colour": "red"}, "unknown keys"),
        ({"worlds": []}, "needs worlds"),
    ],
)
def test_a_bad_suite_is_named(change, message):
    with pytest.raises(UsageError, match=message):
        sweep.suite_logs({**SUITE, **change}, "suite.yaml")


def test_the_suite_file_loads_as_a_sweep_and_its_logs_are_simulated_recipes(tmp_path, monkeypatch):
    spec = sweep.load_spec_file("benchmarks/sweeps/tactile_suite.yaml")
    assert len(spec.logs) == 5 * 2 * 10
    assert datasets.recipe(spec.logs[-1]) == dict(
        arena="building", array="shrewbot", behaviour="exploration", n_whisks=2857, seed=110
    )
    monkeypatch.setenv("TSLAM_CACHE", str(tmp_path))
    path, _ = datasets.resolve("sim:hex-room:exploration:12@5")
    log = whisker.load(path)
    assert log.n_whisks == 12 and log.meta["simulator"]["seed"] == 5
    assert log.meta["odometry_model"]["model"] == "motion"
    with pytest.raises(UsageError, match="sim:WORLD:BEHAVIOUR:WHISKS"):
        datasets.recipe("sim:building:attention")
