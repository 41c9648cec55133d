"""The leaderboard: known runs in a store give known cells, the same store the same bytes."""

import json

import numpy as np
import pytest

from tslam import cli
from tslam.report import leaderboard


def record(run_id, log, method, omega, error_max, status="ok", smoothed=None, ms=1.0, rss=100.0):
    metrics = {
        "omega": omega,
        "error_max_m": error_max,
        "zeta_1800s": float("nan"),
        "relations_trans_abs_mean_m": 0.1 * omega,
    }
    result = {
        "metrics": metrics,
        "metrics_smoothed": smoothed,
        "timing": {"ms_per_step_median": ms},
        "peak_rss_mb": rss,
    }
    return {
        "run_id": run_id,
        "log": log,
        "method": method,
        "status": status,
        "result": result if status == "ok" else None,
    }


def store(tmp_path, records):
    with open(tmp_path / "results.jsonl", "w") as fh:
        for r in records:
            fh.write(json.dumps(r) + "\n")
    return tmp_path


RECORDS = [
    # Dead reckoning: Omega 1 up to rounding, never better; lost where it drifts over 0.3 m.
    record("d1", "sim:building:exploration:100@101", "dead-reckoning", 1 - 1e-15, 0.2),
    record("d2", "sim:l-room:attention:100@101", "dead-reckoning", 1 + 1e-15, 0.45),
    record("p1", "sim:building:exploration:100@101", "pf", 0.5, 0.1),
    record("p2", "sim:building:exploration:100@102", "pf", 0.7, 0.35),
    record("p3", "sim:building:exploration:100@103", "pf", 2.0, 0.9, ms=3.0, rss=250.0),
    record("p4", "sim:building:exploration:100@104", "pf", 0.0, 0.0, status="failed"),
    record("p5", "sim:l-room:attention:100@101", "pf", 0.9, 0.25),
]


def cells(columns, rows, pick) -> dict:
    return dict(zip(columns, next(r for r in rows if pick(r)), strict=True))


def test_known_runs_give_known_cells(tmp_path):
    columns, rows = leaderboard.leaderboard_tables(RECORDS)["per_world"]
    row = cells(columns, rows, lambda r: r[:3] == ["building", "exploration", "pf"])
    assert row["n"] == "4" and row["failed"] == "1"
    assert row["Omega median [IQR]"] == "0.7 [0.6, 1.35]"  # of 0.5, 0.7, 2.0
    assert row["better"] == "67 %" and row["lost"] == "67 %"  # 0.5, 0.7 < 1; 0.35, 0.9 > 0.3
    assert row["zeta median [IQR]"] == "-"  # NaN everywhere: no value, not nan
    assert row["ms/whisk"] == "1" and row["peak MiB"] == "250"
    dead = cells(columns, rows, lambda r: r[:3] == ["building", "exploration", "dead-reckoning"])
    assert dead["better"] == "0 %" and dead["lost"] == "0 %"
    dead = cells(columns, rows, lambda r: r[:3] == ["l-room", "attention", "dead-reckoning"])
    assert dead["better"] == "0 %" and dead["lost"] == "100 %"
    columns, rows = leaderboard.leaderboard_tables(RECORDS, timing=False)["across_worlds"]
    assert "ms/whisk" not in columns
    pf = cells(columns, rows, lambda r: r[0] == "pf")
    assert pf["n"] == "5" and pf["Omega median [IQR]"] == "0.8 [0.65, 1.18]"  # q3 = 1.175


def test_the_bootstrap_interval_holds_the_median_and_is_fixed():
    values = np.random.default_rng(5).lognormal(size=40)
    low, high = leaderboard.bootstrap_median_interval(values)
    assert low < np.median(values) < high
    assert (low, high) == leaderboard.bootstrap_median_interval(values)
    assert leaderboard.bootstrap_median_interval([2.0, 2.0]) == (2.0, 2.0)


@pytest.mark.parametrize(
    "log, world",
    [
        ("sim:hex-room:wall-following:2857@3", ("hex-room", "wall-following")),
        ("shrewbot-arena@2014", ("shrewbot-arena", "-")),
        ("/data/logs/run1.npz", ("run1", "-")),
    ],
)
def test_worlds_are_read_from_log_names(log, world):
    assert leaderboard.world_of(log) == world


def test_the_command_writes_the_same_bytes_twice_in_every_format(tmp_path, capsys):
    folder = store(tmp_path, RECORDS)
    outputs = {}
    for fmt in ("md", "latex", "csv"):
        for n in (1, 2):
            out = tmp_path / f"board{n}.{fmt}"
            assert cli.main(["leaderboard", str(folder), "--format", fmt, "--out", str(out)]) == 0
        assert (tmp_path / f"board1.{fmt}").read_bytes() == (
            tmp_path / f"board2.{fmt}"
        ).read_bytes()
        outputs[fmt] = (tmp_path / f"board1.{fmt}").read_text()
    assert "### Across worlds" in outputs["md"] and "0.3 m from the truth" in outputs["md"]
    assert "\\toprule" in outputs["latex"]
    assert outputs["csv"].startswith("world,behaviour,method,estimate,n,failed")
    png = tmp_path / "omega.png"
    assert cli.main(["leaderboard", str(folder), "--figure", str(png), "--no-timing"]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert "ms/whisk" not in capsys.readouterr().out
    assert cli.main(["leaderboard", str(tmp_path / "none")]) != 0


def test_a_suite_run_twice_gives_byte_identical_tables(tmp_path, monkeypatch):
    """Determinism end to end: the logs simulated afresh (each run its own cache), every method
    run again, and the leaderboard without its timings is the same bytes."""
    suite = tmp_path / "suite.yaml"
    suite.write_text(
        "suite:\n"
        "  worlds: [l-room, building]\n"
        "  behaviours: [exploration]\n"
        "  whisks: 40\n"
        "  tuning_seeds: [1]\n"
        "  evaluation_seeds: [101, 102]\n"
        "methods: [dead-reckoning, pf, graph]\n"
        "settings:\n"
        "  pf: {n_particles: 20, extent_m: 10.0}\n"
        "realisations: 1\n"
        "seed: 7\n"
    )
    boards = []
    for name in ("a", "b"):
        monkeypatch.setenv("TSLAM_CACHE", str(tmp_path / f"cache-{name}"))
        out = tmp_path / name
        args = ["bench", str(suite), "--out", str(out), "--workers", "1", "--quiet"]
        assert cli.main(args) == 0
        board = tmp_path / f"{name}.md"
        args = ["leaderboard", str(out), "--no-timing", "--out", str(board)]
        assert cli.main(args) == 0
        boards.append(board.read_bytes())
    assert boards[0] == boards[1]
    text = boards[0].decode()
    assert "| building | exploration | pf | online | 2 | 0 |" in text
    assert "| l-room | exploration | graph | smoothed | 2 | 0 |" in text
