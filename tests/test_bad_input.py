"""Bad input gets one line and loses nothing (issue 23): each case feeds the CLI a bad input and
checks the exit status (2: usage, 1: a bad file), the one line on stderr (no traceback) and that
no file was written, changed or removed."""

import bz2
import errno
import hashlib
import io
import json
import logging
import math
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from tslam import cli, limits, sweep
from tslam.errors import FormatError, UsageError, describe, doing

GOOD_EDGE = "EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\n"


def _write_inputs(root: Path) -> None:
    from tslam.robot.simulator import simulate_to_file

    simulate_to_file(n_whisks=40, seed=1, out=root / "small.npz")
    (root / "empty.clf").write_text("")
    (root / "odom-only.clf").write_text("ODOM 0 0 0 0 0 0 1.0 host 1.0\n")
    (root / "huge-range.clf").write_text(
        "ODOM 0 0 0 0 0 0 1.0 host 1.0\nFLASER 2 1.0 1e200 0 0 0 0 0 0 1.3 host 1.3\n"
    )
    (root / "a-folder").mkdir()
    (root / "unconnected.g2o").write_text(
        "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nVERTEX_SE2 2 2 0 0\n" + GOOD_EDGE
    )
    (root / "two-parts.g2o").write_text(GOOD_EDGE + "EDGE_SE2 2 3 1 0 0 1 0 0 1 0 1\n")
    (root / "huge-edge.g2o").write_text("EDGE_SE2 0 1 1e200 0 0 1 0 0 1 0 1\n")
    (root / "arabic.g2o").write_text("EDGE_SE2 \u0660 1 1 0 0 1 0 0 1 0 1\n", encoding="utf-8")
    bad_byte = GOOD_EDGE.encode() + b"EDGE_SE2 1 2 1 0 \xff 1 0 0 1 0 1\n"
    (root / "bad-byte.g2o").write_bytes(bad_byte)
    (root / "bad-byte.g2o.bz2").write_bytes(bz2.compress(bad_byte))
    arena = json.loads((Path(cli.__file__).parent / "data/arenas/shrewbot-arena.json").read_text())
    text = json.dumps(arena).encode()
    (root / "bad-byte-arena.json").write_bytes(b"{\n" + text[1:20] + b"\xff" + text[20:])
    for name, change in (
        ("radius-1e308.json", {"radius": 1e308}),
        ("int-1e23.json", {"center": [10**23, 0]}),
    ):
        arena2 = dict(arena, wall={**arena["wall"], **change})
        (root / name).write_text(json.dumps(arena2))
    array = json.loads((Path(cli.__file__).parent / "data/arrays/shrewbot.json").read_text())
    array["whiskers"][0]["base_m"][0] = True
    (root / "bool-array.json").write_text(json.dumps(array))
    array["whiskers"][0]["base_m"][0] = 0.0
    array["meta"]["footprint_m"][0][2] = True
    (root / "bool-footprint.json").write_text(json.dumps(array))
    (root / "bad-byte.yaml").write_bytes(b"logs: [small.npz]\nmethods: [pf]\nout: \xff\n")
    (root / "syntax.yaml").write_text("logs: [small.npz\nmethods: [x")
    bomb = 'a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]\n'
    for this, prev in zip("bcdefghi", "abcdefgh", strict=True):
        bomb += f"{this}: &{this} [" + ",".join([f"*{prev}"] * 9) + "]\n"
    (root / "bomb.yaml").write_text(bomb)
    base = "logs: [small.npz]\nmethods: [pf]\n"
    (root / "billion.yaml").write_text(base + "realisations: 1000000000\nout: o\n")
    (root / "particles.yaml").write_text(base + "settings: {pf: {n_particles: 1.0e+9}}\nout: o\n")
    (root / "escape.yaml").write_text(base + "out: ../../escaped\n")
    pose = "0 0 0 0 0 0 0 1\n"
    (root / "ok.tum").write_text("".join(f"{t} {t} 0 0 0 0 0 1\n" for t in range(4)))
    (root / "one.tum").write_text(pose)
    (root / "huge.tum").write_text(pose + "1 1e160 0 0 0 0 0 1\n")
    (root / "arabic.tum").write_text(pose + "1 \u0661 0 0 0 0 0 1\n", encoding="utf-8")
    (root / "bad-byte.tum").write_bytes((pose * 2).encode() + b"2 2 0 0 0 0 \xff 1\n")
    (root / "huge.relations").write_text("0 1 1e160 0 0 0 0 0\n")
    (root / "elsewhere.relations").write_text("100 200 1 0 0 0 0 0\n")
    _npz_variants(root)
    (root / "a-file").write_text("precious\n")


def _npz_variants(root: Path) -> None:
    """The small log with its ``meta`` a JSON list, and with ``t``'s header declaring 10^11
    elements over 64 bytes of data."""
    source = zipfile.ZipFile(root / "small.npz")
    for name, member, data in (
        ("meta-list.npz", "meta.npy", _npy(np.frombuffer(b"[1, 2]", dtype=np.uint8))),
        ("huge-header.npz", "t.npy", _npy_header((10**11,)) + b"\0" * 64),
    ):
        with zipfile.ZipFile(root / name, "w") as out:
            for item in source.namelist():
                out.writestr(item, data if item == member else source.read(item))


def _npy(array) -> bytes:
    buffer = io.BytesIO()
    np.lib.format.write_array(buffer, array)
    return buffer.getvalue()


def _npy_header(shape) -> bytes:
    header = f"{{'descr': '<f8', 'fortran_order': False, 'shape': {shape}, }}"
    header = header.ljust(117) + "\n"
    return b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header.encode()


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    root = tmp_path_factory.mktemp("bad")
    _write_inputs(root)
    return root


@pytest.fixture()
def work(inputs, monkeypatch):
    """The inputs' folder as the working folder, and logging reset so its one handler writes
    to the stream this test captures."""
    monkeypatch.chdir(inputs)
    monkeypatch.setenv("TSLAM_CACHE", str(inputs / "cache"))
    saved = logging.root.handlers[:]
    logging.root.handlers.clear()
    yield inputs
    logging.root.handlers[:] = saved


def snapshot(folder: Path) -> dict:
    return {
        p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def one_line(capsys, argv, code: int, text: str, folder: Path) -> str:
    """Run the CLI in-process on ``argv``: exit ``code``, one line on stderr holding ``text``
    (warnings aside), and ``folder`` unchanged."""
    before = snapshot(folder)
    status = cli.main([str(a) for a in argv])
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if not line.startswith("WARNING")]
    assert status == code, err
    assert len(lines) == 1 and lines[0].startswith("tslam: error: "), err
    assert text in lines[0], lines[0]
    assert "Traceback" not in err
    assert snapshot(folder) == before, "a failed command wrote, changed or removed a file"
    return lines[0]


DR = ["run", "--method", "dead-reckoning", "--quiet", "--out", "o"]
PF = ["run", "--method", "pf", "--quiet", "--log", "small.npz", "--out", "o"]

# (argv, exit status, text in the one line)
BAD_FILES = [
    (DR + ["--log", "empty.clf"], "empty.clf: no laser scans"),
    (DR + ["--log", "/dev/null"], "/dev/null: no laser scans"),
    (DR + ["--log", "odom-only.clf"], "odom-only.clf: no laser scans"),
    (DR + ["--log", "huge-range.clf"], "huge-range.clf:2: field 3 (range 2)"),
    (["graph", "a-folder"], "a-folder: cannot read the file (Is a directory)"),
    (["graph", "unconnected.g2o"], "unconnected.g2o:3: the pose graph is not connected"),
    (["graph", "two-parts.g2o"], "vertex 2 is in another component than vertex 0"),
    (["graph", "huge-edge.g2o"], "huge-edge.g2o:1: EDGE_SE2: '1e200' is not a finite number"),
    (["graph", "arabic.g2o"], "arabic.g2o:1: EDGE_SE2: vertex id"),
    (["graph", "bad-byte.g2o"], "bad-byte.g2o:2: not UTF-8 text (byte 0xff)"),
    (["graph", "bad-byte.g2o.bz2"], "bad-byte.g2o.bz2:2: not UTF-8 text"),
    (["simulate", "--arena", "bad-byte-arena.json", "--out", "x.npz"], "arena.json:2: not UTF-8"),
    (["simulate", "--arena", "radius-1e308.json", "--out", "x.npz"], "1e+308 is not finite"),
    (["simulate", "--arena", "int-1e23.json", "--out", "x.npz"], "is too large"),
    (["simulate", "--array", "bool-array.json", "--out", "x.npz"], "base_m must be a list"),
    (["simulate", "--array", "bool-footprint.json", "--out", "x.npz"], "footprint_m must be"),
    (["bench", "bad-byte.yaml"], "bad-byte.yaml:3: not UTF-8 text"),
    (["bench", "syntax.yaml"], "syntax.yaml:2: not valid YAML"),
    (["bench", "bomb.yaml"], "aliases (*name) are not allowed"),
    (["bench", "no-such.yaml"], "no-such.yaml: cannot read the sweep file"),
    (["stats", "meta-list.npz"], "meta-list.npz: the 'meta' document is a JSON list"),
    (["stats", "huge-header.npz"], "declares shape (100000000000,) of float64"),
    (["metrics", "--est", "huge.tum"], "huge.tum:2: field 'x': '1e160' is not below"),
    (["metrics", "--est", "arabic.tum"], "arabic.tum:2: field 'x'"),
    (["metrics", "--est", "bad-byte.tum"], "bad-byte.tum:3: not UTF-8 text"),
    (["metrics", "--est", "ok.tum", "--relations", "huge.relations"], "huge.relations:1:"),
    (["graph", "no-such.g2o"], "no-such.g2o: no such file"),
]


@pytest.mark.parametrize(
    "argv, text", BAD_FILES, ids=[" ".join(a[:1] + a[-2:]) for a, _ in BAD_FILES]
)
def test_a_bad_file_is_one_line_and_exit_1(work, capsys, argv, text):
    one_line(capsys, argv, 1, text, work)


BAD_REQUESTS = [
    (PF + ["--set", "extent_m=inf"], "setting 'extent_m': inf is not a finite number"),
    (PF + ["--set", "motion_noise_scale=inf"], "'motion_noise_scale': inf is not a finite"),
    (PF + ["--set", "n_particles=true"], "setting 'n_particles': True is not a number"),
    (PF + ["--seed", "-1"], "argument --seed: -1 is less than 0"),
    (PF + ["--noise-level", "5"], "argument --noise-level: 5 is outside [0, 1]"),
    (PF + ["--noise-level", "nan"], "argument --noise-level: 'nan' is not a finite number"),
    (DR[:1] + ["--method", "../../x:Y", "--log", "small.npz", "--out", "o"], "not a path"),
    (DR + ["--log", ""], "argument --log: an empty name"),
    (["bench", "--log", "", "--methods", "dead-reckoning", "--out", "o"], "an empty log name"),
    (
        ["bench", "--log", "small.npz", "--methods", "pf", "--out", "o", "--scheduler", "bogus"],
        "--scheduler 'bogus' is not a Dask scheduler address",
    ),  # fmt: skip
    (
        ["bench", "--log", "small.npz", "--methods", "pf", "--out", "o", "--workers", "-1"],
        "argument --workers: -1 is less than 1",
    ),  # fmt: skip
    (["demo", "--whisks", "-3"], "argument --whisks: -3 is less than 1"),
    (["bench", "--log", "small.npz", "--methods", "../../x:Y", "--out", "o"], "not a path"),
    (["simulate", "--arena", "nope", "--out", "x.npz"], "unknown arena 'nope'"),
    (["simulate", "--array", "nope", "--out", "x.npz"], "unknown whisker array 'nope'"),
    (["simulate", "--whisks", "0", "--out", "x.npz"], "argument --whisks: 0 is less than 1"),
    (["metrics", "--est", "ok.tum", "--zeta-interval", "0"], "0 is not greater than 0"),
    (["bench", "billion.yaml"], "expands to 1,000,000,000 runs, more than the cap"),
    (["bench", "particles.yaml"], "would need about"),
    (["bench", "escape.yaml"], "is outside the sweep file's folder"),
    (PF + ["--set", "extent_m=1000"], "would need about 60.8 GiB (final map 59.6 GiB"),
    (PF + ["--set", "resolution_m=1e-5"], "more than the cap of 4 GiB"),
    (PF + ["--set", "mode=localisation", "--set", "extent_m=2000"], "true map"),
    (["simulate", "--whisks", "1000000000", "--out", "x.npz"], "simulating 1,000,000,000"),
    (DR + ["--log", "small.npz", "--out", "a-file"], "--out a-file is a file, not a folder"),
    (["simulate", "--whisks", "5", "--out", "a-file"], "--out a-file exists; give --overwrite"),
    (["graph", "--out", "a-file", "two-parts.g2o"], "--out a-file exists; give --overwrite"),
]


@pytest.mark.parametrize("argv, text", BAD_REQUESTS, ids=[t[:40] for _, t in BAD_REQUESTS])
def test_a_bad_request_is_one_line_and_exit_2(work, capsys, argv, text):
    one_line(capsys, argv, 2, text, work)


def test_the_memory_cap_is_configurable_and_its_message_holds_the_estimate(
    work, capsys, monkeypatch
):
    monkeypatch.setenv("TSLAM_MEMORY_CAP_GB", "0.05")
    line = one_line(capsys, PF + ["--particles", "20000"], 2, "pf on small.npz", work)
    # 20000 x 4 KiB of per-step work, 40 steps x 20000 x 16 B of path history, 20000 x 25
    # tiles x 8 B of tables and 320^2 x 10 B of map: 99.75e6 B
    assert "would need about 0.0929 GiB" in line and "cap of 0.05 GiB" in line
    monkeypatch.setenv("TSLAM_MEMORY_CAP_GB", "lots")
    one_line(capsys, PF, 2, "$TSLAM_MEMORY_CAP_GB='lots' is not a number", work)


def test_pf_with_two_or_three_particles_saves_its_results(tmp_path, inputs, capsys):
    for n in (2, 3):
        out = tmp_path / f"pf{n}"
        argv = ["run", "--method", "pf", "--particles", n, "--log", inputs / "small.npz"]
        assert cli.main([str(a) for a in argv + ["--out", out, "--quiet"]]) == 0
        summary = json.loads((out / "result.json").read_text())
        # the covariance of 2-3 particles is singular: those steps are left out of the NEES
        assert summary["metrics"]["nees_steps"] < 40
    capsys.readouterr()


def test_run_into_another_runs_folder_needs_overwrite_which_clears_it(tmp_path, inputs, capsys):
    out = tmp_path / "run"
    pf = ["run", "--method", "pf", "--particles", "5", "--log", inputs / "small.npz", "--quiet"]
    assert cli.main([str(a) for a in pf + ["--out", out]]) == 0
    assert (out / "map.npz").exists() and (out / "poses_smoothed.tum").exists()
    (out / "notes.txt").write_text("mine\n")
    before = snapshot(out)
    dr = ["run", "--method", "dead-reckoning", "--log", inputs / "small.npz", "--quiet"]
    assert cli.main([str(a) for a in dr + ["--out", out]]) == 2
    assert "holds another run (result.json); give --overwrite" in capsys.readouterr().err
    assert snapshot(out) == before
    assert cli.main([str(a) for a in dr + ["--out", out, "--overwrite"]]) == 0
    # the old run's map and smoothed path are gone; the user's own file stays
    assert not (out / "map.npz").exists() and not (out / "poses_smoothed.tum").exists()
    assert json.loads((out / "result.json").read_text())["method"] == "dead-reckoning"
    assert (out / "notes.txt").read_text() == "mine\n"


def test_simulate_and_graph_replace_a_file_only_with_overwrite(tmp_path, inputs, capsys):
    log = tmp_path / "log.npz"
    log.write_text("old")
    sim = ["simulate", "--whisks", "5", "--quiet", "--out", str(log)]
    assert cli.main(sim) == 2 and log.read_text() == "old"
    assert cli.main(sim + ["--overwrite"]) == 0 and zipfile.is_zipfile(log)
    poses = tmp_path / "poses.tum"
    poses.write_text("old")
    graph = ["graph", str(inputs / "two-parts.g2o"), "--out", str(poses)]
    assert cli.main(graph) == 2 and poses.read_text() == "old"
    capsys.readouterr()


def _strict_json(text: str):
    def refuse(name):
        raise AssertionError(f"{name} in JSON output")

    return json.loads(text, parse_constant=refuse)


def test_metrics_json_is_strict_with_the_reason_of_each_undefined_figure(work, capsys, caplog):
    assert (
        cli.main(
            ["metrics", "--est", "one.tum", "--ref", "one.tum", "--odometry", "one.tum", "--json"]
        )
        == 0
    )
    captured = capsys.readouterr()
    out = _strict_json(captured.out)
    assert out["omega"] is None and out["zeta_1800s"] is None
    assert "need two poses" in out["undefined"]["omega"]
    assert "omega and 2 more undefined" in caplog.text  # said, not only written
    assert (
        cli.main(["metrics", "--est", "ok.tum", "--relations", "elsewhere.relations", "--json"])
        == 0
    )
    captured = capsys.readouterr()
    out = _strict_json(captured.out)
    assert out["relations_n"] == 0
    nulls = [k for k, v in out.items() if v is None]
    assert len(nulls) == 12 and set(nulls) == set(out["undefined"])
    assert "no relation matches the estimate" in out["undefined"]["relations_trans_abs_mean_m"]
    assert "no relation has estimated poses" in caplog.text


def test_table_metrics_unknown_is_a_usage_error(tmp_path, capsys):
    folder = tmp_path / "sweep"
    folder.mkdir()
    record = {"run_id": "a", "status": "ok", "result": {"metrics": {"omega": 0.5}}}
    (folder / "results.jsonl").write_text(json.dumps(record) + "\n")
    assert cli.main(["table", str(folder), "--metrics", "bogus"]) == 2
    assert "no run in" in capsys.readouterr().err


def test_a_sweep_that_cannot_write_its_store_is_one_line_and_the_store_stays(
    work, capsys, monkeypatch, tmp_path
):
    out = tmp_path / "sweep"
    argv = ["bench", "--log", "small.npz", "--methods", "pf", "--grid", "n_particles=3,4,5",
            "--max-steps", "10", "--out", str(out), "--workers", "1", "--quiet"]  # fmt: skip
    saved = sweep.engine._save_run
    calls = []

    def full_disk(*args):
        calls.append(1)
        if len(calls) == 2:
            raise OSError(errno.ENOSPC, "No space left on device", str(out / "runs"))
        return saved(*args)

    monkeypatch.setattr(sweep.engine, "_save_run", full_disk)
    status = cli.main(argv)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("tslam:")]
    assert status == 1 and len(lines) == 1 and "Traceback" not in err
    assert f"running the sweep into {out}: No space left on device" in lines[0]
    records = sweep.read_store(out)
    assert len(records) == 1 and records[0]["status"] == "ok"  # the first run, whole

    def read_only(folder):
        raise PermissionError(errno.EACCES, "Permission denied", str(folder / ".lock"))

    monkeypatch.setattr(sweep.engine, "locked", read_only)
    before = snapshot(out)
    assert cli.main(argv) == 1
    assert "Permission denied" in capsys.readouterr().err
    assert snapshot(out) == before


def test_a_closed_pipe_ends_quietly(inputs):
    proc = subprocess.Popen(
        [sys.executable, "-m", "tslam.cli", "metrics", "--est", "ok.tum", "--json"],
        cwd=inputs,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    proc.stdout.close()  # before the command writes: its first write meets a closed pipe
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 141 and err == ""


def test_debug_shows_the_traceback_of_an_unexpected_error(work, capsys):
    with pytest.raises(FormatError):
        cli.main(["--debug", "graph", "two-parts.g2o"])
    out = subprocess.run(
        [sys.executable, "-m", "tslam.cli", "--debug", "stats", "meta-list.npz"],
        cwd=work,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 1 and "Traceback" in out.stderr


def test_an_unexpected_error_names_what_was_being_done():
    with pytest.raises(ZeroDivisionError) as info, doing("reading x.g2o"), doing("parsing"):
        _ = 1 / 0
    assert describe(info.value) == "parsing: ZeroDivisionError: division by zero"
    with pytest.raises(OSError) as info, doing("writing out"):
        raise OSError(errno.ENOSPC, "No space left on device", "out/poses.tum")
    assert describe(info.value) == "writing out: No space left on device: out/poses.tum"
    assert describe(UsageError("plain\nsecond line")) == "plain"
    gtsam = RuntimeError("\nIndeterminate linear system detected while working near variable 2")
    assert describe(gtsam).startswith("GTSAM: Indeterminate linear system detected")
    assert describe(IndexError("map::at")).startswith("GTSAM failed looking up a variable")


def test_limits_estimates_follow_the_sizes():
    small = limits.particle_filter_bytes({"n_particles": 100}, 2857)
    # 320 x 320 cells at 10 B, 100 x 25 tiles x 8 B, 100 x 4 KiB, 2857 x 100 x 16 B
    assert small == {
        "final map": 1_024_000.0,
        "tile tables": 20_000.0,
        "per-step work": 409_600.0,
        "path history": 4_571_200.0,
    }
    big = limits.particle_filter_bytes({"n_particles": 100_000}, 2857)
    assert sum(big.values()) > limits.memory_cap_bytes()  # the issue's 6 GiB run
    with pytest.raises(UsageError, match="path history"):
        limits.check_run("pf", {"n_particles": 100_000}, 2857, "pf")
    limits.check_run("pf", {"n_particles": 3000}, 2857, "pf")  # the benchmarks' largest


def test_a_carmen_log_too_large_for_the_memory_cap_is_refused_before_parsing(
    work, capsys, monkeypatch
):
    from tslam.logs.carmen import read_carmen

    intel = Path(cli.__file__).parents[1] / "datasets" / "intel.clf.bz2"
    monkeypatch.setenv("TSLAM_MEMORY_CAP_GB", "0.01")  # 1 MB of text at 10 bytes per byte
    with pytest.raises(UsageError, match="more than 1,073,741 bytes of text"):
        read_carmen(intel)
    monkeypatch.setenv("TSLAM_MEMORY_CAP_GB", "4")
    assert len(read_carmen(intel)) == 13631


def test_result_json_is_strict_json_and_loads_back_its_undefined_figures(tmp_path, inputs):
    from tslam.run import RunResult, run

    result = run(inputs / "small.npz", "dead-reckoning")
    assert math.isnan(result.metrics["zeta_1800s"])  # 40 whisks: shorter than T_zeta
    folder = result.save(tmp_path / "r")
    summary = _strict_json((folder / "result.json").read_text())
    assert summary["metrics"]["zeta_1800s"] is None
    entry = summary["undefined"]["metrics.zeta_1800s"]
    assert entry["value"] == "nan" and "not longer than the interval" in entry["reason"]
    back = RunResult.load(folder)
    assert math.isnan(back.metrics["zeta_1800s"])
    assert back.metrics["E_m"] == result.metrics["E_m"]


def test_a_whisker_log_with_a_huge_value_is_refused(tmp_path, inputs):
    from tslam.logs import whisker

    log = whisker.load(inputs / "small.npz")
    log.odom_raw[7, 0] = 1e200  # finite, but its square is not
    with pytest.raises(FormatError, match=r"'odom_raw' has a value of 1e154 or more at \[7, 0\]"):
        whisker.save(log, tmp_path / "huge.npz")


@pytest.mark.parametrize("n_whisks", [1, 2])
def test_stats_of_a_one_or_two_whisk_log_is_strict_json(tmp_path, capsys, n_whisks):
    from tslam.robot.simulator import simulate_to_file

    log = simulate_to_file(n_whisks=n_whisks, seed=0, out=tmp_path / "tiny.npz")
    assert cli.main(["stats", str(log), "--json"]) == 0
    captured = capsys.readouterr()
    out = _strict_json(captured.out)
    assert out["whisk_period_s"] is None if n_whisks == 1 else out["whisk_period_s"] > 0
    assert captured.err == ""


def test_saving_a_result_over_another_removes_the_old_runs_files(tmp_path, inputs):
    from tslam.run import run

    folder = run(inputs / "small.npz", "pf", {"n_particles": 4}).save(tmp_path / "r")
    assert (folder / "map.npz").exists()
    with pytest.raises(UsageError, match="holds another run"):
        run(inputs / "small.npz", "dead-reckoning").save(folder, overwrite=False)
    run(inputs / "small.npz", "dead-reckoning").save(folder)  # a library caller replaces it
    assert not (folder / "map.npz").exists() and not (folder / "poses_smoothed.tum").exists()
