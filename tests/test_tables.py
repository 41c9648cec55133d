"""Sweep tables from a store alone: known statistics, grouping, formats, order independence."""

import csv
import io
import json
import math
import random

import pytest

from tslam import cli, sweep
from tslam.errors import UsageError
from tslam.report import tables


def record(index, method, noise, r, omega, ms, settings=None, smoothed=None, status="ok"):
    rec = {
        "run_id": f"{method}-{index}",
        "index": index,
        "log": "toy",
        "method": method,
        "settings": settings or {},
        "noise_level": noise,
        "realisation": r,
        "seed": 100 + r,
        "status": status,
    }
    if status == "ok":
        rec["folder"] = f"runs/{rec['run_id']}"
        rec["result"] = {
            "settings": settings or {},
            "noise_level": noise,
            "metrics": {"omega": omega, "E_m": 2 * omega, "zeta_1800s": math.nan},
            "metrics_smoothed": None if smoothed is None else {"omega": smoothed},
            # a run's mean per-step time is its median's triple here, so a column can tell them apart
            "timing": {"ms_per_step_median": ms, "ms_per_step_mean": 3 * ms, "smoothing_s": 0.5},
        }
    else:
        rec["error"] = "RuntimeError: boom"
    return rec


def write_sweep(folder, records, grid):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / sweep.SPEC_FILE).write_text(json.dumps({"grid": grid, "methods": ["a", "b"]}))
    text = "".join(json.dumps(r) + "\n" for r in records)
    (folder / sweep.STORE_FILE).write_text(text)
    return folder


RECORDS = [
    # method a (a setting k), noise 0.5: omega 1, 2, 4 over three realisations; one failed at k=2
    record(0, "a", 0.5, 0, 1.0, 10.0, {"k": 1}, smoothed=0.5),
    record(1, "a", 0.5, 1, 2.0, 20.0, {"k": 1}, smoothed=0.25),
    record(2, "a", 0.5, 2, 4.0, 60.0, {"k": 1}, smoothed=1.0),
    record(3, "a", 0.5, 0, 3.0, 1.0, {"k": 2}),
    record(4, "a", 0.5, 1, None, None, {"k": 2}, status="failed"),
    # method b (no settings), two noise levels
    record(5, "b", 0.5, 0, 1.0, 0.1),
    record(6, "b", 1.0, 0, 0.8, 0.1),
    record(7, "b", 1.0, 1, 0.6, 0.3),
]
GRID = {"noise_level": [0.5, 1.0], "k": [1, 2]}


def rows_of(folder, **kw):
    _, rows = tables.sweep_summary(folder, **kw)
    return {
        (r["method"], r["estimate"], r["noise_level"], r.get("k"), r["metric"]): r for r in rows
    }


def test_statistics_over_realisations_per_parameter_point(tmp_path):
    rows = rows_of(write_sweep(tmp_path, RECORDS, GRID))
    om = rows[("a", "online", 0.5, 1, "omega")]
    assert (om["n"], om["failed"]) == (3, 0)
    assert (om["min"], om["median"], om["max"]) == (1.0, 2.0, 4.0)
    assert om["mean"] == pytest.approx(7 / 3, rel=1e-15)
    assert rows[("a", "online", 0.5, 1, "E_m")]["median"] == 4.0
    ms = rows[("a", "online", 0.5, 1, "ms_per_step_median")]
    assert (ms["min"], ms["median"], ms["mean"], ms["max"]) == (10.0, 20.0, 30.0, 60.0)
    # the smoothed estimate is its own row set, with the smoothing time, not the step time
    sm = rows[("a", "smoothed", 0.5, 1, "omega")]
    assert (sm["min"], sm["median"], sm["max"]) == (0.25, 0.5, 1.0)
    assert ("a", "smoothed", 0.5, 1, "smoothing_s") in rows
    assert ("a", "smoothed", 0.5, 1, "ms_per_step_median") not in rows
    # a point with a failed run counts it; NaN (zeta of a short run) is no value
    k2 = rows[("a", "online", 0.5, 2, "omega")]
    assert (k2["n"], k2["failed"], k2["median"]) == (1, 1, 3.0)
    assert not any(key[-1] == "zeta_1800s" for key in rows)
    b = rows[("b", "online", 1.0, None, "omega")]
    assert (b["n"], b["min"], b["median"], b["max"]) == (2, 0.6, 0.7, 0.8)


def test_a_point_whose_runs_all_failed_still_has_a_row(tmp_path):
    recs = [record(0, "a", 0.5, 0, 1.0, 1.0), record(1, "b", 0.5, 0, 0, 0, status="failed")]
    rows = rows_of(write_sweep(tmp_path, recs, {}))
    assert rows[("b", "online", 0.5, None, "-")]["failed"] == 1


def test_grouping_by_fewer_keys_pools_the_points(tmp_path):
    folder = write_sweep(tmp_path, RECORDS, GRID)
    _, rows = tables.sweep_summary(folder, by=["method"], timing=False)
    assert {(r["method"], r["estimate"]) for r in rows} == {
        ("a", "online"),
        ("a", "smoothed"),
        ("b", "online"),
    }
    a = next(r for r in rows if r["method"] == "a" and r["estimate"] == "online")
    assert (a["metric"], a["n"], a["failed"], a["median"]) == ("omega", 4, 1, 2.5)
    with pytest.raises(UsageError, match="cannot group by 'colour'"):
        tables.sweep_summary(folder, by=["colour"])


def test_the_table_does_not_depend_on_the_order_runs_finished_in(tmp_path):
    a = tables.sweep_table(write_sweep(tmp_path / "a", RECORDS, GRID), fmt="csv")
    shuffled = RECORDS[:]
    random.Random(1).shuffle(shuffled)
    assert a == tables.sweep_table(write_sweep(tmp_path / "b", shuffled, GRID), fmt="csv")


def test_formats(tmp_path):
    folder = write_sweep(tmp_path, RECORDS, GRID)
    parsed = list(csv.DictReader(io.StringIO(tables.sweep_table(folder, fmt="csv", form="long"))))
    first = parsed[0]
    assert list(first) == [
        "log", "method", "estimate", "noise_level", "k", "metric", "n", "failed",
        "min", "median", "mean", "max",
    ]  # fmt: skip
    om = next(r for r in parsed if r["k"] == "1" and r["metric"] == "omega" and r["method"] == "a"
              and r["estimate"] == "online")  # fmt: skip
    assert float(om["mean"]) == 7 / 3  # csv keeps full precision
    md = tables.sweep_table(folder, fmt="md", form="long").splitlines()
    assert md[0].startswith("| log | method | estimate | noise_level | k | metric |")
    assert md[1].count("---:") == 8 and len(md) == 2 + len(parsed)
    assert "| 2.333 |" in tables.sweep_table(folder, fmt="md", form="long")
    tex = tables.sweep_table(folder, fmt="latex", form="long")
    assert tex.startswith("\\begin{tabular}{lllrrlrrrrrr}\n\\toprule")
    assert "noise\\_level" in tex and tex.endswith("\\bottomrule\n\\end{tabular}")
    with pytest.raises(UsageError, match="unknown table format 'xls'"):
        tables.format_table(["a"], [["1"]], "xls")


def test_the_command(tmp_path, capsys):
    folder = write_sweep(tmp_path, RECORDS, GRID)
    assert cli.main(["table", str(folder), "--format", "csv", "--no-timing"]) == 0
    out = capsys.readouterr().out
    assert out == tables.sweep_table(folder, fmt="csv", timing=False) + "\n"
    assert "ms_per_step" not in out
    assert cli.main(["table", str(tmp_path / "nothing")]) == 2
    assert "is not a sweep folder" in capsys.readouterr().err


def test_the_wide_table_has_one_row_per_point_and_a_column_per_metric(tmp_path):
    folder = write_sweep(tmp_path, RECORDS, GRID)
    parsed = list(csv.DictReader(io.StringIO(tables.sweep_table(folder, fmt="csv"))))
    assert list(parsed[0]) == [
        "log", "method", "estimate", "noise_level", "k", "n", "failed",
        "omega (median)", "E_m (median)", "ms_per_step_median (median)", "smoothing_s (median)",
    ]  # fmt: skip
    points = {(r["method"], r["estimate"], r["noise_level"], r["k"]): r for r in parsed}
    assert len(parsed) == len(points) == 5  # a online k=1, k=2, a smoothed k=1, b at 0.5 and 1
    a1 = points[("a", "online", "0.5", "1")]
    assert (a1["n"], a1["failed"], a1["omega (median)"], a1["E_m (median)"]) == (
        "3", "0", "2.0", "4.0",
    )  # fmt: skip
    assert a1["ms_per_step_median (median)"] == "20.0"  # the runs' medians, not their means
    assert a1["smoothing_s (median)"] == ""
    assert points[("a", "online", "0.5", "2")]["failed"] == "1"
    assert points[("a", "smoothed", "0.5", "1")]["omega (median)"] == "0.5"
    b = points[("b", "online", "1.0", "")]
    assert (b["n"], b["omega (median)"]) == ("2", "0.7")
    mean = list(csv.DictReader(io.StringIO(tables.sweep_table(folder, fmt="csv", stat="mean"))))
    assert float(mean[0]["omega (mean)"]) == 7 / 3
    with pytest.raises(UsageError, match="unknown statistic 'mode'"):
        tables.sweep_table(folder, stat="mode")
    with pytest.raises(UsageError, match="unknown table form 'tall'"):
        tables.sweep_table(folder, form="tall")


def test_the_command_gives_the_long_form_on_request(tmp_path, capsys):
    folder = write_sweep(tmp_path, RECORDS, GRID)
    assert cli.main(["table", str(folder), "--format", "csv", "--long"]) == 0
    assert capsys.readouterr().out == tables.sweep_table(folder, fmt="csv", form="long") + "\n"
    assert cli.main(["table", str(folder), "--format", "csv", "--stat", "max"]) == 0
    assert "omega (max)" in capsys.readouterr().out


def test_write_json_makes_folders_and_round_trips(tmp_path):
    from tslam.report import write_json

    path = write_json(tmp_path / "a" / "b" / "r.json", {"z": 1, "a": [1.5, None]}, sort_keys=True)
    text = path.read_text()
    assert path == tmp_path / "a" / "b" / "r.json" and text.endswith("}\n")
    assert json.loads(text) == {"z": 1, "a": [1.5, None]}
    assert text.index('"a"') < text.index('"z"')  # sorted keys
