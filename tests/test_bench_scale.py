"""benchmarks/bench_scale.py's helpers: the equal-workload probe leaves the measured run as it
was, runs combine by their medians, and settings reach only the back-ends that have them."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from tslam import sources
from tslam.backends.base import make_backend
from tslam.robot.simulator import simulate

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_scale.py"
_spec = importlib.util.spec_from_file_location("bench_scale", _PATH)
bench_scale = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_scale)

SMALL = {"n_particles": 12, "extent_m": 3.2, "resolution_m": 0.025, "tile_cells": 8}


@pytest.fixture(scope="module")
def log():
    return simulate(n_whisks=70, seed=3)


def _run(log, probe_at=None):
    """pf over the log; with ``probe_at``, probed (20 whisks, 2 replays) after that whisk."""
    src = sources.open_source(log, 1.0)
    pf, _ = make_backend("pf", SMALL, src.context, np.random.default_rng(5))
    steps = list(src.steps())
    out, probed = [], None
    for k, step in enumerate(steps):
        out.append(pf.step(step))
        if k == probe_at:
            probed = bench_scale.probe(pf, steps[40:60], src.ground_truth[40], replays=2)
    return np.array(out), pf, probed


def test_probing_leaves_the_run_unchanged(log):
    plain, pf_plain, _ = _run(log)
    probed_out, pf_probed, probed = _run(log, probe_at=30)
    np.testing.assert_array_equal(plain, probed_out)
    np.testing.assert_array_equal(pf_plain.smoothed(), pf_probed.smoothed())
    np.testing.assert_array_equal(pf_plain.grids.dense(0), pf_probed.grids.dense(0))
    np.testing.assert_array_equal(pf_plain.grids.tables, pf_probed.grids.tables)
    pf_probed.grids.check()  # reference counts still those of the tables
    assert len(probed["cpu_ms_replays"]) == 2
    assert probed["cpu_ms_mean"] == np.median(probed["cpu_ms_replays"]) > 0
    assert probed["cpu_ms_min"] == min(probed["cpu_ms_replays"])


def test_the_probe_steps_a_copy_moved_onto_the_start_pose(log, monkeypatch):
    src = sources.open_source(log, 1.0)
    pf, _ = make_backend("pf", SMALL, src.context, np.random.default_rng(5))
    steps = list(src.steps())
    for step in steps[:30]:
        pf.step(step)
    seen = []
    original = type(pf).step

    def spy(self, step):
        if self is not pf and not seen:
            seen.append((self.poses[self.best].copy(), self.poses - self.poses[self.best]))
        return original(self, step)

    monkeypatch.setattr(type(pf), "step", spy)
    before = pf.poses.copy()
    bench_scale.probe(pf, steps[40:45], [1.0, 2.0, 0.5], replays=1)
    best, spread = seen[0]
    np.testing.assert_allclose(best, [1.0, 2.0, 0.5])
    assert np.ptp(spread[:, 0]) > 0  # the cloud kept its spread (rigidly moved)
    np.testing.assert_array_equal(pf.poses, before)


def test_runs_combine_by_their_medians():
    def run(total, hour1, hour3, probe1):
        return {
            "total_cpu_s": total,
            "steps_cpu_s": total,
            "smoothing_cpu_s": 0.0,
            "peak_rss_mb": 100.0,
            "per_hour": {
                "1": {"cpu_ms_mean": hour1, "cpu_ms_median": hour1, "cpu_ms_p95": hour1},
                "3": {"cpu_ms_mean": hour3, "cpu_ms_median": hour3, "cpu_ms_p95": hour3},
            },
            "by_hour": [{"cpu_ms_mean": hour1}],
            "probe": {"at_hour": {"1": {"cpu_ms_mean": probe1, "cpu_ms_min": probe1 - 1}}},
        }

    out = bench_scale.combine_runs(
        [run(10, 1.0, 2.0, 5.0), run(30, 3.0, 1.0, 4.0), run(20, 2.0, 9.0, 6.0)]
    )
    assert out["repeats"] == 3
    assert out["total_cpu_s"] == 20 and out["total_cpu_s_runs"] == [10, 30, 20]
    assert out["per_hour"]["1"]["cpu_ms_mean"] == 2.0
    assert out["per_hour"]["3"]["cpu_ms_mean"] == 2.0
    assert out["by_hour"][0]["cpu_ms_mean"] == 2.0
    assert out["probe"]["at_hour"]["1"]["cpu_ms_mean"] == 5.0
    assert out["probe"]["at_hour"]["1"]["cpu_ms_min"] == 3.0


def test_settings_reach_only_the_back_ends_that_have_them():
    assert bench_scale.method_settings("pf", {"front_end": "map"}) == bench_scale.PF_SETTINGS
    assert bench_scale.method_settings("graph", {"front_end": "map"}) == {"front_end": "map"}
    assert bench_scale.parse_setting("front_end=submaps") == ("front_end", "submaps")
    assert bench_scale.parse_setting("isam_relinearize_threshold=0.1")[1] == 0.1
    with pytest.raises(SystemExit):
        bench_scale.parse_setting("front_end")
    assert bench_scale.parse_repeat("pf=3") == ("pf", 3)
    with pytest.raises(SystemExit):
        bench_scale.parse_repeat("pf=0")
