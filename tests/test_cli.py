"""Real runs of the tslam command, in a subprocess, as a user types it."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tslam import __version__, cli

REPO = Path(__file__).resolve().parents[1]
INTEL = REPO / "datasets" / "intel.clf.bz2"
INTEL_REL = REPO / "datasets" / "intel.relations"


def tslam(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "tslam.cli", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
    )


def test_version():
    out = tslam("--version")
    assert out.returncode == 0 and out.stdout.strip() == f"tslam {__version__}"


@pytest.mark.parametrize(
    "args, code, text",
    [
        (["run", "--log", "x"], 2, "the following arguments are required: --method"),
        (
            ["run", "--method", "nope", "--log", str(INTEL), "--out", "o"],
            2,
            "unknown method 'nope'",
        ),
        (
            ["run", "--method", "dead-reckoning", "--log", "no-such.log", "--out", "o"],
            2,
            "no such log or dataset",
        ),
        (
            [
                "run",
                "--method",
                "dead-reckoning",
                "--log",
                str(INTEL),
                "--set",
                "x=1",
                "--out",
                "o",
            ],
            2,
            "has no setting 'x'",
        ),
        (
            [
                "run",
                "--method",
                "dead-reckoning",
                "--log",
                str(INTEL),
                "--set",
                "oops",
                "--out",
                "o",
            ],
            2,
            "--set expects name=value",
        ),
        (["metrics", "--est", "missing.tum", "--json"], 1, "missing.tum"),
        # issue 23, as a user types them: a folder for a file, two usage errors
        (["graph", "."], 1, ".: cannot read the file (Is a directory)"),
        (["run", "--method", "pf", "--log", "x", "--noise-level", "5", "--out", "o"], 2, "5 is"),
        (["simulate", "--arena", "nope", "--out", "x.npz"], 2, "unknown arena 'nope'"),
    ],
)
def test_errors_are_one_line_with_exit_status(args, code, text, tmp_path):
    out = tslam(*args, cwd=tmp_path)
    assert out.returncode == code, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("tslam: error:") and text in lines[0]
    assert "Traceback" not in out.stderr


def test_debug_shows_traceback(tmp_path):
    out = tslam("--debug", "metrics", "--est", "missing.tum", cwd=tmp_path)
    assert out.returncode != 0 and "Traceback" in out.stderr


def test_parse_sets():
    assert cli._parse_sets(["a=1", "b=0.5", "c=true", "d=slam"]) == {
        "a": 1,
        "b": 0.5,
        "c": True,
        "d": "slam",
    }


def test_intel_dead_reckoning_scores_on_the_reference_relations(tmp_path):
    """The issue's check: the real Intel relations scored by our code give 7.37 +- 14.35 m."""
    out_dir = tmp_path / "dr"
    run = tslam("run", "--method", "dead-reckoning", "--log", INTEL, "--out", out_dir, "--quiet")
    assert run.returncode == 0, run.stderr
    summary = json.loads((out_dir / "result.json").read_text())
    assert summary["method"] == "dead-reckoning"
    assert set(summary["timing"]) >= {"ms_per_step_median", "ms_per_step_p95", "total_s"}
    assert summary["peak_rss_mb"] > 0
    res = tslam("metrics", "--est", out_dir / "poses.tum", "--relations", INTEL_REL, "--json")
    assert res.returncode == 0, res.stderr
    m = json.loads(res.stdout)
    assert m["relations_n"] == 2984
    assert m["relations_trans_abs_mean_m"] == pytest.approx(7.37, rel=0.01)
    assert m["relations_trans_abs_std_m"] == pytest.approx(14.35, rel=0.01)
    # the pipeline scored the same relations itself, with the same numbers
    assert summary["metrics"]["relations_n"] == 2984
    assert summary["metrics"]["relations_trans_abs_mean_m"] == pytest.approx(
        m["relations_trans_abs_mean_m"], rel=1e-6
    )
    # poses are stamped with the scans' own times (the relations are keyed by them)
    t = np.loadtxt(out_dir / "poses.tum")[:, 0]
    assert len(t) == 13631


def test_intel_with_a_corrupted_line_is_rejected_with_its_line_number(tmp_path):
    import bz2

    lines = bz2.decompress(INTEL.read_bytes()).decode().splitlines(keepends=True)
    target = next(i for i in range(len(lines) // 2, len(lines)) if lines[i].startswith("FLASER"))
    fields = lines[target].split()
    fields[5] = "1.2.3"
    lines[target] = " ".join(fields) + "\n"
    bad = tmp_path / "intel-bad.clf"
    bad.write_text("".join(lines))
    out = tslam("run", "--method", "dead-reckoning", "--log", bad, "--out", tmp_path / "o")
    assert out.returncode == 1
    assert f"intel-bad.clf:{target + 1}:" in out.stderr


def test_laser_logs_take_their_backend_defaults_from_laser_yaml():
    from tslam import laser, run

    expected = laser.load_config().backend_settings("pf")
    result = run.run("intel", "pf", settings={"n_particles": 5}, max_steps=30)
    for key, value in expected.items():
        if key != "n_particles":
            assert result.settings[key] == value, key
    assert result.settings["n_particles"] == 5  # what the user sets wins


def test_a_backend_module_in_the_working_folder_is_found(tmp_path, monkeypatch):
    import sys

    from tslam.backends.base import resolve_backend

    (tmp_path / "my_walker.py").write_text(
        "class Walker:\n    def __init__(self, context, rng): pass\n"
        "    def step(self, step): return step.odometry\n"
    )
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    monkeypatch.chdir(tmp_path)
    assert resolve_backend("my_walker:Walker").__name__ == "Walker"
