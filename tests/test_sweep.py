"""Sweeps on a real Dask cluster: expansion, seeds, bad specs, failures, streaming, resumption."""

import json
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tslam import cli, sweep
from tslam.errors import FormatError, UsageError
from tslam.report import tables

REPO = Path(__file__).resolve().parents[1]

# Test back-ends, importable by the workers through PYTHONPATH: a noisy dead reckoning whose
# numbers depend on the run's generator (so seeds matter), and one that fails at step 5.
HELPERS = """
import numpy as np
import pydantic
from tslam.geometry import compose


class Noisy:
    class Settings(pydantic.BaseModel):
        jitter: float = 0.01

    def __init__(self, context, rng, jitter):
        self.pose, self.rng, self.jitter = np.array(context.initial_pose, float), rng, jitter

    def step(self, step):
        self.pose = compose(self.pose, step.odometry) + self.rng.normal(0, self.jitter, 3)
        return self.pose


class Failing:
    def __init__(self, context, rng):
        pass

    def step(self, step):
        if step.index == 5:
            raise RuntimeError("deliberate failure at step 5")
        return np.zeros(3)
"""


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    """A short simulated log, the helper back-ends on the path, a 2-worker process cluster."""
    from distributed import Client, LocalCluster

    from tslam.robot.simulator import simulate_to_file

    root = tmp_path_factory.mktemp("sweep")
    (root / "sweep_helpers.py").write_text(HELPERS)
    log = simulate_to_file(n_whisks=120, seed=7, out=root / "short.npz")
    old_path = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (str(root), old_path) if p)
    sys.path.insert(0, str(root))
    cluster = LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    )
    client = Client(cluster)
    yield {"root": root, "log": str(log), "client": client}
    client.close()
    cluster.close()
    sys.path.remove(str(root))
    if old_path is None:
        os.environ.pop("PYTHONPATH")
    else:
        os.environ["PYTHONPATH"] = old_path


def spec(env, out, **kw):
    data = dict(
        logs=[env["log"]],
        methods=["dead-reckoning", "sweep_helpers:Noisy"],
        grid={"noise_level": [0.5, 1.0], "jitter": [0.0, 0.02]},
        realisations=3,
        seed=11,
        out=str(out),
    )
    data.update(kw)
    return sweep.SweepSpec(**data)


def test_expansion_is_deterministic_and_applies_each_key_to_the_methods_that_have_it(env):
    tasks = sweep.expand(spec(env, "x"))
    # dead-reckoning (deterministic: realisation 0 only): 2 noise levels; Noisy: 2 noise levels
    # x 2 jitters, 3 realisations
    assert len(tasks) == 2 + 3 * 4
    assert {t.realisation for t in tasks if t.method == "dead-reckoning"} == {0}
    assert [t.run_id for t in tasks] == [t.run_id for t in sweep.expand(spec(env, "y"))]
    assert len({t.run_id for t in tasks}) == len(tasks)
    assert [t.index for t in tasks] == list(range(len(tasks)))
    dr = [t for t in tasks if t.method == "dead-reckoning"]
    assert all(t.settings == {} and set(t.params) == {"noise_level"} for t in dr)
    first = [t for t in tasks if t.realisation == 0 and t.method == "sweep_helpers:Noisy"]
    assert [(t.noise_level, t.settings["jitter"]) for t in first] == [
        (0.5, 0.0),
        (0.5, 0.02),
        (1.0, 0.0),
        (1.0, 0.02),
    ]
    # realisation r: one seed shared by every method and point, the r-th SeedSequence child
    children = np.random.SeedSequence(11).spawn(3)
    for r in range(3):
        seeds = {t.seed for t in tasks if t.realisation == r}
        want = int(children[r].generate_state(1, np.uint64)[0] >> np.uint64(1))
        assert seeds == {want}


def test_aliases_and_yaml_spec_match_the_options(env, tmp_path):
    (tmp_path / "s.yaml").write_text(
        f"logs: {env['log']}\nmethods: dead-reckoning,pf\n"
        "grid:\n  particles: [8, 16]\n  noise_level: 0.5\nrealisations: 2\nseed: 3\nout: o\n"
    )
    from_file = sweep.load_spec_file(tmp_path / "s.yaml")
    args = cli.build_parser().parse_args(
        ["bench", "--log", env["log"], "--methods", "dead-reckoning,pf", "--grid",
         "particles=8,16", "--grid", "noise_level=0.5", "--realisations", "2", "--seed", "3",
         "--out", str(tmp_path / "o")]
    )  # fmt: skip
    from_args = cli.spec_from_args(args)
    assert from_file.identity() == from_args.identity()
    assert from_file.out == str(tmp_path / "o")
    tasks = sweep.expand(from_args)
    # dead reckoning is deterministic: one realisation of it, two of pf at each N_P
    assert sorted(t.settings.get("n_particles", 0) for t in tasks) == [0, 8, 8, 16, 16]


def test_the_shipped_sweep_file_expands_to_the_paper_grid():
    spec = sweep.load_spec_file(REPO / "benchmarks" / "sweeps" / "paper_fig4.yaml")
    tasks = sweep.expand(spec, check_logs=False)
    pf = [t for t in tasks if t.method == "pf"]
    # dead reckoning is deterministic: its 4 noise levels once, not once per realisation
    assert len(pf) == 10 * 4 * 4 and len(tasks) - len(pf) == 4
    assert Path(spec.out).resolve() == (REPO / "out" / "fig4").resolve()


@pytest.mark.parametrize(
    "argv, text",
    [
        (["--methods", "dead-reckoning,nope"], "unknown method 'nope'"),
        (["--methods", "no_such_module:Backend"], "cannot import module 'no_such_module'"),
        (["--grid", "n_partcles=1,2"], "grid key 'n_partcles' is not a setting of any method"),
        (["--grid", "noise_level=0.5,2"], "noise_level: 2 is outside [0, 1]"),
        (["--grid", "particles=0"], "setting 'n_particles'"),
        (["--log", "no/such/log.npz"], "no such log or dataset: 'no/such/log.npz'"),
        (["--methods", "dead-reckoning,dead-reckoning"], "listed twice"),
    ],
)
def test_bad_specs_fail_before_any_run_naming_the_problem(env, tmp_path, capsys, argv, text):
    out = tmp_path / "out"
    base = {"--log": env["log"], "--methods": "dead-reckoning,pf", "--out": str(out)}
    given = dict(zip(argv[::2], argv[1::2], strict=True))
    args = [x for k, v in {**base, **given}.items() for x in (k, v)]
    assert cli.main(["bench", *args]) == 2
    err = capsys.readouterr().err
    assert text in err and err.count("\n") == 1
    assert not out.exists()  # nothing started, not even the folder


def test_bench_runs_a_sweep_file_on_a_scheduler_given_by_its_address(env, tmp_path, capsys):
    address = env["client"].scheduler.address  # a real cluster, started by the fixture
    (tmp_path / "s.yaml").write_text(
        f"logs: [{env['log']}]\nmethods: [dead-reckoning]\ngrid: {{noise_level: [0.5, 1]}}\n"
        "out: sweep\n"
    )
    argv = ["bench", str(tmp_path / "s.yaml"), "--scheduler", address, "--quiet"]
    assert cli.main(argv) == 0
    assert "2 ran now (2 ok, 0 failed)" in capsys.readouterr().out
    workers = {r["worker"].split(":")[1] for r in sweep.read_store(tmp_path / "sweep")}
    assert str(os.getpid()) not in workers  # the runs ran on the cluster's workers


def test_a_folder_holding_another_sweep_is_refused(env, tmp_path):
    sweep.run_sweep(spec(env, tmp_path, methods=["dead-reckoning"], grid={}), client=env["client"])
    with pytest.raises(UsageError, match="holds another sweep.*seed"):
        sweep.run_sweep(
            spec(env, tmp_path, methods=["dead-reckoning"], grid={}, seed=12), client=env["client"]
        )


def test_a_failing_run_is_recorded_and_the_sweep_goes_on(env, tmp_path):
    seen = []

    def on_record(record):  # the store already holds every record handed over so far
        lines = (tmp_path / sweep.STORE_FILE).read_text().splitlines()
        seen.append((len(lines), json.loads(lines[-1])["run_id"] == record["run_id"]))

    s = spec(env, tmp_path, methods=["sweep_helpers:Failing", "dead-reckoning"], grid={})
    outcome = sweep.run_sweep(s, client=env["client"], on_record=on_record)
    assert (outcome.n_ok, outcome.n_failed) == (1, 3)  # dead reckoning runs once
    assert seen == [(i + 1, True) for i in range(4)]
    records = sweep.read_store(tmp_path)
    failed = [r for r in records if r["status"] == "failed"]
    assert {r["method"] for r in failed} == {"sweep_helpers:Failing"}
    assert all("RuntimeError: deliberate failure at step 5" == r["error"] for r in failed)
    assert all("step 5" in r["traceback"] for r in failed)
    ok = [r for r in records if r["status"] == "ok"]
    assert all((tmp_path / r["folder"] / "result.json").exists() for r in ok)
    # running again skips everything; --retry-failed runs the failures again
    again = sweep.run_sweep(s, client=env["client"])
    assert (again.n_skipped, again.n_ok + again.n_failed) == (4, 0)
    retried = sweep.run_sweep(s, client=env["client"], retry_failed=True)
    assert (retried.n_skipped, retried.n_failed) == (1, 3)
    assert len(sweep.read_store(tmp_path)) == 4


def test_an_unavailable_method_can_be_recorded_as_failed_instead(env, tmp_path):
    s = spec(
        env,
        tmp_path,
        methods=["dead-reckoning", "no_such_module:Backend"],
        grid={"noise_level": [0.5, 1.0]},
    )
    with pytest.raises(UsageError, match="no_such_module"):
        sweep.expand(s)
    outcome = sweep.run_sweep(s, client=env["client"], unavailable="record")
    assert (outcome.n_ok, outcome.n_failed) == (2, 6)  # dead reckoning: once per noise level
    errors = {r["error"] for r in sweep.read_store(tmp_path) if r["status"] == "failed"}
    assert len(errors) == 1 and "cannot import module 'no_such_module'" in errors.pop()


def test_same_sweep_twice_gives_identical_tables_and_seeds_matter(env, tmp_path):
    a = sweep.run_sweep(spec(env, tmp_path / "a"), client=env["client"])
    b = sweep.run_sweep(spec(env, tmp_path / "b"), client=env["client"])
    assert a.n_ok == b.n_ok == 2 + 12  # dead reckoning once per noise level, Noisy 3 times
    ta = tables.sweep_table(tmp_path / "a", fmt="csv", timing=False)
    assert ta == tables.sweep_table(tmp_path / "b", fmt="csv", timing=False)
    assert "ms_per_step" in tables.sweep_table(tmp_path / "a", fmt="csv")
    sweep.run_sweep(spec(env, tmp_path / "c", seed=12), client=env["client"])
    assert tables.sweep_table(tmp_path / "c", fmt="csv", timing=False) != ta
    # realisations differ from each other where the method uses its generator, not elsewhere
    e = {}
    for r in sweep.read_store(tmp_path / "a"):
        e.setdefault((r["method"], r["noise_level"], r["settings"].get("jitter")), set()).add(
            r["result"]["metrics"]["E_m"]
        )
    assert len(e[("sweep_helpers:Noisy", 1.0, 0.02)]) == 3
    assert len(e[("sweep_helpers:Noisy", 1.0, 0.0)]) == 1
    assert len(e[("dead-reckoning", 0.5, None)]) == 1


def test_a_killed_sweep_resumes_without_redoing_or_losing_runs(env, tmp_path):
    args = ["bench", "--log", env["log"], "--methods", "baselines.icp_odometry:Backend",
            "--grid", "noise_level=0.25,0.5,0.75,1", "--grid", "window=5,20",
            "--realisations", "2", "--seed", "5", "--workers", "1", "--quiet"]  # fmt: skip
    killed = tmp_path / "killed"
    cmd = [sys.executable, "-m", "tslam.cli", *args, "--out", str(killed)]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True
    )
    store = killed / sweep.STORE_FILE
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if store.exists() and store.read_bytes().count(b"\n") >= 3:
            break
        time.sleep(0.02)
    assert proc.poll() is None, proc.stderr.read().decode()
    os.killpg(proc.pid, signal.SIGKILL)  # the command, its scheduler and its worker
    proc.wait()
    proc.stderr.close()
    k = store.read_bytes().count(b"\n")
    assert 3 <= k < 16
    resumed = subprocess.run(cmd, capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    assert f"{k} already done, {16 - k} ran now" in resumed.stdout
    ids = [json.loads(line)["run_id"] for line in store.read_text().splitlines()]
    full = tmp_path / "full"
    s = cli.spec_from_args(cli.build_parser().parse_args([*args, "--out", str(full)]))
    sweep.run_sweep(s, client=env["client"])
    assert sorted(ids) == sorted(t.run_id for t in sweep.expand(s))  # each exactly once
    assert sorted(p.name for p in (killed / "runs").iterdir()) == sorted(ids)
    assert tables.sweep_table(killed, fmt="csv", timing=False) == tables.sweep_table(
        full, fmt="csv", timing=False
    )


def test_store_half_written_last_line_is_dropped_and_corruption_is_named(tmp_path):
    store = tmp_path / sweep.STORE_FILE
    store.write_bytes(b'{"run_id": "a", "status": "ok"}\n{"run_id": "b", "sta')
    assert [r["run_id"] for r in sweep.read_store(tmp_path)] == ["a"]
    assert store.read_bytes().endswith(b"sta")  # reading alone does not change the file
    sweep.read_store(tmp_path, repair=True)
    assert store.read_bytes() == b'{"run_id": "a", "status": "ok"}\n'
    store.write_bytes(b'{"run_id": "a"}\nnot json\n{"run_id": "c"}\n')
    with pytest.raises(FormatError, match=r"results\.jsonl:2: not valid JSON"):
        sweep.read_store(tmp_path)


def test_the_demo_job_writes_a_table_and_figures_and_records_what_failed(env, tmp_path):
    from tslam import demo

    methods = ("dead-reckoning", "baselines.icp_odometry:Backend", "no_such_module:Backend")
    kw = dict(log_name=env["log"], methods=methods, realisations=1, client=env["client"])
    report = demo.main_job(tmp_path, n_whisks=40, progress=False, **kw)
    folder = tmp_path / "sweep-first40"
    records = sweep.read_store(folder)
    assert len(records) == 3 * 2  # methods x noise levels
    assert {r["method"] for r in records if r["status"] != "ok"} == {"no_such_module:Backend"}
    table = (tmp_path / "table.md").read_text()
    assert table == tables.sweep_table(folder, fmt="md") + "\n"
    assert "no_such_module:Backend: 2 of 2 runs failed: UsageError: method" in report
    figs = sorted(p.name for p in (tmp_path / "figures").iterdir())
    assert "error_vs_noise_level.png" in figs and "maps_baselines-icp_odometry-Backend.png" in figs
    # again: the finished runs are kept, the failed ones tried again
    again = demo.main_job(tmp_path, n_whisks=40, progress=False, **kw)
    assert "4 already done, 2 ran now (0 ok, 2 failed)" in again


def test_two_sweeps_never_write_one_store_at_once(env, tmp_path):
    import fcntl

    s = spec(env, tmp_path, methods=["sweep_helpers:Noisy"], grid={})
    sweep.run_sweep(s, client=env["client"])
    with open(tmp_path / sweep.LOCK_FILE, "a") as fh:  # as a running sweep holds it
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        with pytest.raises(UsageError, match="another sweep is running into"):
            sweep.run_sweep(s, client=env["client"])
    assert sweep.run_sweep(s, client=env["client"]).n_skipped == 3


def test_a_sweep_resumed_under_other_code_refuses_then_redoes_or_keeps_those_runs(
    env, tmp_path, capsys, caplog
):
    """Two runs stored as if another version of tslam had made them, and one from before runs
    carried a fingerprint: resuming refuses by default and touches nothing; ``keep`` uses them;
    ``redo`` runs exactly those three again, keeps the old records in the file, and gives the
    same table as before (the code did not really change, and the seeds are the same)."""
    from tslam.run import code_fingerprint

    out = tmp_path / "s"
    s = spec(env, out)
    first = sweep.run_sweep(s, client=env["client"])
    n = first.n_ok
    assert n == 14 and first.n_stale == 0  # dead reckoning at 2 noise levels, Noisy 2 x 2 x 3
    table = tables.sweep_table(out, fmt="csv", timing=False)
    store = out / sweep.STORE_FILE
    records = [json.loads(line) for line in store.read_text().splitlines()]
    assert {r["result"]["versions"]["tslam_code"] for r in records} == {code_fingerprint()}
    records[0]["result"]["versions"]["tslam_code"] = "0" * 16
    records[5]["result"]["versions"]["tslam_code"] = "f" * 16
    del records[9]["result"]["versions"]["tslam_code"]
    store.write_text("".join(json.dumps(r, sort_keys=True) + "\n" for r in records))
    changed = sorted(records[i]["run_id"] for i in (0, 5, 9))
    assert sorted(sweep.stale_runs(sweep.read_store(out))) == changed
    before = store.read_bytes()

    with pytest.raises(UsageError, match=f"3 of its {n} stored runs were made by other code"):
        sweep.run_sweep(s, client=env["client"])
    argv = ["bench", "--log", env["log"], "--methods", "dead-reckoning,sweep_helpers:Noisy",
            "--grid", "noise_level=0.5,1.0", "--grid", "jitter=0.0,0.02", "--realisations", "3",
            "--seed", "11", "--out", str(out), "--quiet"]  # fmt: skip
    assert cli.main(argv) == 2
    assert "--stale redo" in capsys.readouterr().err
    assert store.read_bytes() == before  # nothing ran, nothing was lost

    kept = sweep.run_sweep(s, client=env["client"], stale="keep")
    assert (kept.n_skipped, kept.n_ok, kept.n_stale) == (n, 0, 3)
    with caplog.at_level(logging.WARNING, logger="tslam.report.tables"):
        tables.sweep_table(out)
    # dead reckoning: ours and one other; Noisy: ours, one other and none
    assert "dead-reckoning, sweep_helpers:Noisy were made by 2 / 3 versions" in caplog.text
    caplog.clear()
    redone = sweep.run_sweep(s, client=env["client"], stale="redo")
    assert (redone.n_skipped, redone.n_ok, redone.n_stale) == (n - 3, 3, 3)
    lines = store.read_text().splitlines()
    assert len(lines) == n + 3 and lines[:n] == before.decode().splitlines()
    assert sorted(json.loads(line)["run_id"] for line in lines[n:]) == changed
    assert sweep.stale_runs(sweep.read_store(out)) == []
    assert tables.sweep_table(out, fmt="csv", timing=False) == table
    assert "versions of the code" not in caplog.text
    again = sweep.run_sweep(s, client=env["client"])
    assert (again.n_skipped, again.n_ok, again.n_stale) == (n, 0, 0)


def test_editing_an_outside_back_ends_file_makes_only_its_runs_stale(env, tmp_path):
    """The runs of ``sweep_helpers:Noisy`` carry a digest of its file: after the file changes,
    resuming refuses and names that method, ``keep`` keeps its 12 runs, the dead-reckoning runs
    are never stale, and with the file as it was nothing is stale again."""
    out = tmp_path / "s"
    s = spec(env, out)
    assert sweep.run_sweep(s, client=env["client"]).n_ok == 14
    noisy = sorted(r["run_id"] for r in sweep.read_store(out) if r["method"] != "dead-reckoning")
    assert len(noisy) == 12
    assert sweep.stale_runs(sweep.read_store(out)) == []
    helpers = env["root"] / "sweep_helpers.py"
    text = helpers.read_text()
    store = (out / sweep.STORE_FILE).read_bytes()
    try:
        helpers.write_text(text + "\n# an edit that a new process would run\n")
        assert sorted(sweep.stale_runs(sweep.read_store(out))) == noisy
        with pytest.raises(UsageError, match="12 of its 14 stored runs .* sweep_helpers:Noisy"):
            sweep.run_sweep(s, client=env["client"])
        assert (out / sweep.STORE_FILE).read_bytes() == store
        kept = sweep.run_sweep(s, client=env["client"], stale="keep")
        assert (kept.n_skipped, kept.n_ok, kept.n_stale) == (14, 0, 12)
    finally:
        helpers.write_text(text)
    assert sweep.stale_runs(sweep.read_store(out)) == []
