"""The results page's own pieces: which runs are kept for figures, and the map measure."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from tslam.backends.base import GridMap
from tslam.robot.arena import load_arena

# the page generator is this repository's tooling (benchmarks/experiments/), not the package's
_PAGE = Path(__file__).resolve().parents[1] / "benchmarks" / "experiments" / "results_page.py"
_spec = importlib.util.spec_from_file_location("results_page", _PAGE)
results_page = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(results_page)


def _row(run_id, omega, noise_level=1.0, method="pf", n_particles=100):
    return {
        "run_id": run_id,
        "folder": f"runs/{run_id}",
        "status": "ok",
        "log": "shrewbot-arena",
        "method": method,
        "estimate": "online",
        "noise_level": noise_level,
        "settings": {"n_particles": n_particles},
        "metrics": {"omega": omega},
    }


def test_kept_runs_are_min_median_max_per_point():
    rows = [_row(f"a{i}", om) for i, om in enumerate([0.5, 0.1, 0.9, 0.3, 0.7])]
    rows += [_row(f"b{i}", om, n_particles=32) for i, om in enumerate([2.0, 1.0])]
    rows += [_row("c0", float("nan"), noise_level=0.0)]  # omega undefined: kept
    rows += [dict(_row("d0", 0.2), status="failed")]  # failed runs have no folder to keep
    kept = results_page.kept_runs(rows)
    # the figures show the largest N_P of a method: the N_P = 32 runs are not kept
    assert kept == {"runs/a1", "runs/a0", "runs/a2", "runs/c0"}
    alone = results_page.kept_runs([r for r in rows if r["run_id"].startswith("b")])
    assert alone == {"runs/b0", "runs/b1"}


def test_map_contrast_of_a_map_drawn_from_the_truth():
    arena = load_arena("square-arena")
    x0, x1, y0, y1 = arena.bounds
    res = 0.02
    nx, ny = int((x1 - x0) / res), int((y1 - y0) / res)
    xs = x0 + (np.arange(nx) + 0.5) * res
    ys = y0 + (np.arange(ny) + 0.5) * res
    centres = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    clearance = arena.clearance(centres).reshape(ny, nx)
    p = np.where(np.abs(clearance) < 0.02, 0.8, np.where(clearance > 0.06, 0.03, 0.1))
    out = results_page.map_contrast(GridMap(p, np.array([x0, y0]), res), arena, 0.1)
    assert out["surface_mean_p"] == pytest.approx(0.8) and out["free_mean_p"] == pytest.approx(0.03)
    assert out["surface_cells"] > 0 and out["free_cells"] > out["surface_cells"]
    flat = results_page.map_contrast(GridMap(np.full_like(p, 0.1), [x0, y0], res), arena, 0.1)
    assert flat["surface_mean_p"] == pytest.approx(0.1) == flat["free_mean_p"]


def test_spread_and_fmt():
    assert results_page.spread([]) == "-"
    assert results_page.spread([3.0, 1.0, 2.0]) == "2 [1, 3] (3)"
    assert results_page.fmt(float("nan")) == "-"
    assert results_page.fmt(0.12345) == "0.123"


def test_map_contrast_through_an_alignment():
    from tslam import geometry

    arena = load_arena("square-arena")
    x0, x1, y0, y1 = arena.bounds
    res, h = 0.02, np.array([0.3, -0.2, 0.4])  # the truth's frame from the map's
    xs = np.arange(x0 - 1, x1 + 1, res) + res / 2
    ys = np.arange(y0 - 1, y1 + 1, res) + res / 2
    centres = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    truth = geometry.transform_points(h, centres)
    clearance = arena.clearance(truth).reshape(len(ys), len(xs))
    p = np.where(np.abs(clearance) < 0.02, 0.8, np.where(clearance > 0.06, 0.03, 0.1))
    m = GridMap(p, np.array([x0 - 1, y0 - 1]), res)
    out = results_page.map_contrast(m, arena, 0.1, alignment=h)
    assert out["surface_mean_p"] == pytest.approx(0.8) and out["free_mean_p"] == pytest.approx(0.03)
    wrong = results_page.map_contrast(m, arena, 0.1)  # unaligned, the contrast blurs
    assert wrong["surface_mean_p"] < 0.5


def _suite_record(i, log, method, omega, error_max):
    metrics = {"omega": omega, "error_max_m": error_max, "relations_trans_abs_mean_m": 0.1}
    return {
        "index": i,
        "run_id": f"r{i}",
        "folder": None,
        "log": log,
        "method": method,
        "status": "ok",
        "result": {"metrics": metrics, "timing": {"total_s": 1.0}, "peak_rss_mb": 10.0},
    }


def test_the_suite_section_is_the_leaderboard_with_the_one_failure_definition(tmp_path):
    import gzip
    import json

    data = tmp_path / "data"
    (data / "suite").mkdir(parents=True)
    spec = {"methods": ["dead-reckoning", "pf"], "grid": {"noise_level": [1.0]}}
    (data / "suite" / "spec.json").write_text(json.dumps(spec))
    logs = ["sim:l-room:attention:100@101", "sim:l-room:attention:100@102"]
    records = [
        _suite_record(0, logs[0], "pf", 0.5, 0.1),
        _suite_record(1, logs[1], "pf", 0.8, 0.6),  # lost: 0.6 m > 0.3 m
        _suite_record(2, logs[0], "dead-reckoning", 1.0, 0.2),
        _suite_record(3, logs[1], "dead-reckoning", 1.0, 0.25),
    ]
    with gzip.open(data / "suite" / "results.jsonl.gz", "wt") as fh:
        fh.writelines(json.dumps(r) + "\n" for r in records)
    text = results_page.section_suite(data, tmp_path / "img")
    assert "2 simulated logs" in text and "0.3 m from the truth" in text
    pf_row = next(
        line for line in text.splitlines() if line.startswith("| l-room | attention | pf")
    )
    assert "| 100 % | 50 % |" in pf_row  # better: Omega 0.5 and 0.8 < 1; lost: 0.6 m of the two
    assert (tmp_path / "img" / "suite-omega.png").read_bytes()[:4] == b"\x89PNG"
    assert results_page._lost([r | {"metrics": r["result"]["metrics"]} for r in records]) == "1 / 4"
