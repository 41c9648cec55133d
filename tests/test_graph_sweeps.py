"""The pose-graph benchmarks as sweeps: a log's odometry perturbed by name
(tslam.datasets.odometry_perturbation), the batch smoother solved again from a run's folder
(tslam.backends.pose_graph.SmootherInputs), and the summaries of
benchmarks/sweeps/graph_{accuracy,sensitivity,loop_oracle}.yaml against direct runs."""

import json
from pathlib import Path

import numpy as np
import pytest

from tslam import cli, datasets, run
from tslam.backends import pose_graph
from tslam.errors import TslamError, UsageError

SWEEPS = Path(__file__).resolve().parents[1] / "benchmarks" / "sweeps"


@pytest.fixture
def tiny(tmp_path, monkeypatch):
    """A 200-whisk simulated dataset ``tiny`` cached in a fresh folder."""
    monkeypatch.setenv("TSLAM_CACHE", str(tmp_path / "cache"))
    monkeypatch.setitem(
        datasets.SIMULATED, "tiny", {**datasets.SIMULATED["shrewbot-arena"], "n_whisks": 200}
    )
    return "tiny"


def test_a_perturbed_name_is_the_log_with_its_raw_odometry_scaled_by_1_plus_eps_z(tiny):
    base = datasets.load_whisker_log("tiny@5")
    name = "tiny@5~odometry:1e-3:7"
    assert datasets.recipe(name) == {
        **datasets.recipe("tiny@5"),
        "odometry_perturbation": {"eps": 1e-3, "seed": 7},
    }
    assert datasets.is_simulated(name) and datasets.recipe_hash(name) != datasets.recipe_hash(
        "tiny@5"
    )
    copy = datasets.load_whisker_log(name)
    z = np.random.default_rng(7).standard_normal(base.odom_raw.shape)
    np.testing.assert_array_equal(copy.odom_raw, base.odom_raw * (1 + 1e-3 * z))
    assert not np.array_equal(copy.odom_raw, base.odom_raw)
    np.testing.assert_array_equal(copy.pose_gt, base.pose_gt)
    # seed 0 is the log as it is, the same file
    assert datasets.resolve("tiny@5~odometry:1e-3:0") == datasets.resolve("tiny@5")
    for bad in ("tiny~odometry:x:1", "tiny~odometry:1e-9", "tiny~odometry:-1:2"):
        with pytest.raises(UsageError, match="NAME~odometry:EPS:SEED"):
            datasets.recipe(bad)


def test_the_smoother_solved_again_from_a_run_folder_gives_the_smoothed_poses(tiny, tmp_path):
    settings = {"front_end": "submaps", "record_smoother_inputs": True}
    recorded = run.run("tiny", "graph", settings, noise_level=1.0)
    plain = run.run("tiny", "graph", {"front_end": "submaps"}, noise_level=1.0)
    np.testing.assert_array_equal(recorded.poses_smoothed, plain.poses_smoothed)
    res = run.RunResult.load(recorded.save(tmp_path / "run"))  # through the JSON and back
    loops = pose_graph.loops_from_diagnostics(res.diagnostics)
    assert len(loops) == res.diagnostics["loops_added"] > 0
    s = pose_graph.Settings(**res.settings)
    inputs = pose_graph.SmootherInputs.from_dict(res.diagnostics["smoother_inputs"])
    again = pose_graph.batch_smooth(s, inputs, loops)[1]
    np.testing.assert_array_equal(again, res.poses_smoothed)
    # no loops: the odometry chain alone, which is the input's dead reckoning
    chain = pose_graph.batch_smooth(s, inputs, [])[1]
    np.testing.assert_allclose(chain, res.odometry, atol=1e-6)
    with pytest.raises(TslamError, match="record_smoother_inputs"):
        pose_graph.loops_from_diagnostics(plain.diagnostics)


def bench(sweep_file, out, *logs, max_steps=None):
    argv = ["bench", str(SWEEPS / sweep_file), "--out", str(out), "--workers", "1", "--quiet"]
    for log in logs:
        argv += ["--log", log]
    if max_steps is not None:
        argv += ["--max-steps", str(max_steps)]
    assert cli.main(argv) == 0
    return json.loads((out / "summary.json").read_text())


# The sweeps run on Dask workers (other processes): their logs are the default setting's named
# datasets (cached after the first use), on their first whisks.
N = 150


def test_the_graph_summaries_hold_the_direct_runs_figures(tmp_path):
    logs = ["shrewbot-arena@2014", "shrewbot-arena"]
    acc = bench("graph_accuracy.yaml", tmp_path / "acc", *logs, max_steps=N)
    for front_end in ("submaps", "map"):
        rows = acc["front_ends"][front_end]["logs"]
        assert [r["log_seed"] for r in rows] == [2013, 2014]  # by seed
        for row in rows:
            direct = run.run(row["log"], "graph", {"front_end": front_end}, 1.0, max_steps=N)
            assert row["omega_smoothed"] == direct.metrics_smoothed["omega"]
            assert row["omega_online"] == direct.metrics["omega"]
            assert row["loops_added"] == direct.diagnostics["loops_added"]
            assert 0 < row["total_cpu_s"] and row["cpu_ms_per_whisk"] > 0
        s = acc["front_ends"][front_end]["summary"]
        omegas = [r["omega_smoothed"] for r in rows]
        assert s["omega_smoothed"]["median"] == np.median(omegas)
        assert s["targets"]["omega_smoothed_never_above_1"] == (max(omegas) <= 1)
    assert (tmp_path / "acc" / "graph_backend_map_outline.png").stat().st_size > 10_000

    logs = ["shrewbot-arena", "shrewbot-arena~odometry:1e-9:1", "shrewbot-arena~odometry:1e-9:2"]
    sens = bench("graph_sensitivity.yaml", tmp_path / "sens", *logs, max_steps=N)
    assert [r["run"] for r in sens["runs"]] == [0, 1, 2, 0, 1, 2]
    for front_end in ("submaps", "map"):
        sm = [r["omega_smoothed"] for r in sens["runs"] if r["front_end"] == front_end]
        assert sens["summary"][front_end]["omega_smoothed"]["spread"] == max(sm) - min(sm)
    # run 0 is the log as it is: the accuracy sweep's figure of it
    map_rows = acc["front_ends"]["map"]["logs"]
    assert sens["runs"][3]["omega_smoothed"] == map_rows[0]["omega_smoothed"]


def test_the_loop_oracle_reproduces_the_measured_loops_and_dead_reckoning(tmp_path):
    out = bench("graph_loop_oracle.yaml", tmp_path / "oracle", "shrewbot-arena", max_steps=N)
    (row,) = out["logs"]
    direct = run.run("shrewbot-arena", "graph", {"front_end": "submaps"}, 1.0, max_steps=N)
    assert row["omega"]["measured"] == direct.metrics_smoothed["omega"]
    assert row["loops_used"]["measured"] == direct.diagnostics["loops_added"] > 0
    assert row["omega"]["no_loops"] == pytest.approx(1.0, abs=1e-6)  # dead reckoning
    assert row["loops_used"]["good_only"] <= row["loops_used"]["measured"]
    assert out["summary"]["true"]["median"] == row["omega"]["true"]
