"""A sweep file's ``seeds`` (run seeds given outright) and ``summary`` (a function over the
finished sweep folder, run by ``tslam bench``): tslam/sweep.py and tslam/cli.py."""

import json

import numpy as np
import pytest

from tslam import cli, run, sweep
from tslam.errors import UsageError

SUMMARY = """
import numpy as np

from tslam import sweep
from tslam.run import RunResult


def final_errors(folder):
    rows = []
    for record in sweep.read_store(folder):
        res = RunResult.load(folder / record["folder"])
        final = float(np.hypot(*(res.poses[-1, :2] - res.ground_truth[-1, :2])))
        rows.append({"seed": record["seed"], "final_error_m": final})
    rows.sort(key=lambda r: r["seed"])
    return {"rows": rows, "median_m": float(np.median([r["final_error_m"] for r in rows]))}
"""


@pytest.fixture(scope="module")
def short_log(tmp_path_factory):
    from tslam.robot.simulator import simulate_to_file

    return str(simulate_to_file(n_whisks=80, seed=3, out=tmp_path_factory.mktemp("s") / "l.npz"))


def write_sweep(folder, log, extra=""):
    (folder / "summaries.py").write_text(SUMMARY)
    (folder / "s.yaml").write_text(
        f"logs: [{log}]\nmethods: [pf]\nsettings: {{pf: {{n_particles: 8}}}}\n"
        f"seeds: [5, 9]\nsummary: summaries.py:final_errors\nout: sweep\n{extra}"
    )
    return folder / "s.yaml"


def test_given_seeds_are_the_runs_seeds_and_the_summary_is_written_from_the_folder(
    short_log, tmp_path, capsys
):
    path = write_sweep(tmp_path, short_log)
    assert cli.main(["bench", str(path), "--workers", "1", "--quiet"]) == 0
    assert f"summary: {tmp_path / 'sweep' / 'summary.json'}" in capsys.readouterr().out
    records = sweep.read_store(tmp_path / "sweep")
    assert sorted(r["seed"] for r in records) == [5, 9]
    # the oracle: a run made directly with the same seed gives the same poses
    direct = {s: run.run(short_log, "pf", {"n_particles": 8}, seed=s) for s in (5, 9)}
    for record in records:
        stored = run.RunResult.load(tmp_path / "sweep" / record["folder"])
        np.testing.assert_array_equal(stored.poses, direct[record["seed"]].poses)
    summary = json.loads((tmp_path / "sweep" / "summary.json").read_text())
    assert summary["summary_function"] == "final_errors"
    want = [
        float(np.hypot(*(direct[s].poses[-1, :2] - direct[s].ground_truth[-1, :2]))) for s in (5, 9)
    ]
    assert [r["final_error_m"] for r in summary["rows"]] == pytest.approx(want, abs=1e-12)
    # resuming a finished sweep runs nothing and makes the summary again
    (tmp_path / "sweep" / "summary.json").unlink()
    assert cli.main(["bench", str(path), "--workers", "1", "--quiet"]) == 0
    assert "0 ran now" in capsys.readouterr().out
    assert (tmp_path / "sweep" / "summary.json").exists()


def test_fewer_realisations_take_the_first_seeds_and_more_are_refused(short_log, tmp_path):
    spec = sweep.load_spec_file(write_sweep(tmp_path, short_log))
    assert spec.realisations == 2
    one = spec.model_copy(update={"realisations": 1})
    assert [t.seed for t in sweep.expand(one)] == [5]
    with pytest.raises(UsageError, match="realisations 3 is more than the 2 seeds"):
        sweep.load_spec_file(write_sweep(tmp_path, short_log, "realisations: 3\n"))
    (tmp_path / "dup.yaml").write_text(f"logs: [{short_log}]\nmethods: [pf]\nseeds: [1, 1]\n")
    with pytest.raises(UsageError, match="seeds must be distinct"):
        sweep.load_spec_file(tmp_path / "dup.yaml")


def test_seeds_and_summary_leave_older_sweeps_identity_alone(short_log):
    plain = sweep.SweepSpec(logs=[short_log], methods=["pf"])
    assert "seeds" not in plain.identity() and "summary" not in plain.identity()
    named = plain.model_copy(update={"summary": "x.py:f"})
    assert named.identity() == plain.identity()  # a summary does not change what runs
    seeded = sweep.SweepSpec(logs=[short_log], methods=["pf"], seeds=[4])
    assert seeded.identity()["seeds"] == [4]


def test_a_summary_that_cannot_be_found_is_a_usage_error_naming_it(tmp_path):
    with pytest.raises(UsageError, match="no file"):
        sweep.load_summary_function(f"{tmp_path / 'none.py'}:f")
    (tmp_path / "m.py").write_text("x = 1\n")
    with pytest.raises(UsageError, match="has no function 'f'"):
        sweep.load_summary_function(f"{tmp_path / 'm.py'}:f")
    with pytest.raises(UsageError, match="cannot import no_such_module"):
        sweep.load_summary_function("no_such_module:f")
    with pytest.raises(UsageError, match="not module:function"):
        sweep.load_summary_function("just_a_name")
    assert sweep.load_summary_function("os.path:basename")("a/b") == "b"
