"""Running a sweep: each run executed on a Dask worker, its result saved by the client into
the store as it finishes (the package doc)."""

from __future__ import annotations

import json
import logging
import os
import shutil
import socket
import time
import traceback
import uuid
from collections.abc import Callable
from pathlib import Path

from tslam.errors import TslamError, UsageError
from tslam.sweep.spec import RUNS_DIR, STORE_FILE, RunTask, SweepOutcome, SweepSpec, expand
from tslam.sweep.store import locked, prepare_folder, read_store, stale_runs, task_record

log = logging.getLogger(__name__)


# ---------------------------------------------------------------- execution
class _Collect(logging.Handler):
    """Keeps the log records of one run (warnings and above) as text for its store record."""

    def __init__(self):
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record):
        self.messages.append(f"{record.levelname} {record.name}: {record.getMessage()}")


def execute(task: RunTask) -> dict:
    """Run one task (on a worker): ``{"status": "ok", "result": RunResult, ...}`` or the error.

    Never raises for a failing run: the error and traceback travel back as data, and so do the
    run's logged warnings (``messages``), which are kept out of the worker's stderr. ``started``
    and ``finished`` are wall-clock times (s since the epoch); ``wall_s`` the run's own time.
    """
    from tslam import run as run_mod

    collect = _Collect()
    tslam_log = logging.getLogger("tslam")
    tslam_log.addHandler(collect)
    propagate, tslam_log.propagate = tslam_log.propagate, False
    started = time.time()
    start = time.perf_counter()
    out = {"worker": f"{socket.gethostname()}:{os.getpid()}"}
    try:
        out["result"] = run_mod.run(
            task.log,
            task.method,
            settings=dict(task.settings),
            noise_level=task.noise_level,
            seed=task.seed,
            relations=task.relations,
            max_steps=task.max_steps,
            preset=task.preset,
        )
        out["status"] = "ok"
    except Exception as exc:  # a failing run is data, not the sweep's failure
        out.update(
            status="failed",
            error=f"{type(exc).__name__}: {exc}",
            traceback=traceback.format_exc(),
        )
    finally:
        tslam_log.removeHandler(collect)
        tslam_log.propagate = propagate
    out.update(
        wall_s=time.perf_counter() - start,
        started=started,
        finished=time.time(),
        messages=collect.messages,
    )
    return out


def _save_run(out: Path, task: RunTask, outcome: dict) -> dict:
    """Write a run's folder (if it succeeded) and return its store record."""
    record = task_record(task)
    record.update(
        {k: outcome.get(k) for k in ("wall_s", "started", "finished", "worker", "messages")},
        status=outcome["status"],
    )
    if outcome["status"] == "ok":
        folder = out / RUNS_DIR / task.run_id
        if folder.exists():
            shutil.rmtree(folder)  # left by a sweep killed before it recorded this run
        outcome["result"].save(folder)
        record["folder"] = f"{RUNS_DIR}/{task.run_id}"
        record["result"] = json.loads((folder / "result.json").read_text())
    else:
        record["error"] = outcome.get("error")
        record["traceback"] = outcome.get("traceback")
    return record


def _open_client(scheduler: str | None, n_workers: int | None):
    from distributed import Client, LocalCluster

    if scheduler:
        check_scheduler_address(scheduler)
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise TslamError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
    n = n_workers or os.cpu_count() or 1
    cluster = LocalCluster(
        n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None
    )
    return Client(cluster), cluster


def check_scheduler_address(address: str) -> None:
    """A Dask scheduler address is ``[protocol://]host:port`` (``tcp://10.0.0.5:8786``)."""
    rest = address.split("://", 1)[-1]
    host, sep, port = rest.rpartition(":")
    if not (sep and host and port.isdigit() and 0 < int(port) < 65536):
        raise UsageError(
            f"--scheduler {address!r} is not a Dask scheduler address (tcp://host:port)"
        )


def run_sweep(
    spec: SweepSpec,
    scheduler: str | None = None,
    n_workers: int | None = None,
    progress: bool = False,
    client=None,
    retry_failed: bool = False,
    on_record: Callable[[dict], None] | None = None,
    unavailable: str = "error",
    stale: str = "error",
) -> SweepOutcome:
    """Run every run of ``spec`` not yet in its store, on Dask; returns a :class:`SweepOutcome`.

    ``client``: an existing ``distributed.Client`` to use; else ``scheduler`` (an address such as
    ``tcp://host:port``) is connected to; else a ``LocalCluster`` of ``n_workers`` processes
    (default: the machine's cores) with one thread each is started and closed afterwards.
    ``retry_failed`` runs again the runs whose record is a failure. ``on_record`` is called in
    the client with each record once it is in the store. ``unavailable``: see :func:`expand`.
    ``stale``: what to do with stored runs that other code made (module docstring):
    ``"error"`` (a :class:`UsageError` before anything runs), ``"redo"`` or ``"keep"``.
    Logs must be readable by the workers (named simulated datasets are made on first use, here
    first, so workers never race to).
    """
    if stale not in ("error", "redo", "keep"):
        raise UsageError(f"stale must be 'error', 'redo' or 'keep', got {stale!r}")
    if not spec.out:
        raise UsageError("the sweep has no output folder (--out)")
    if scheduler:
        check_scheduler_address(scheduler)
    if n_workers is not None and (isinstance(n_workers, bool) or n_workers < 1):
        raise UsageError(f"workers must be at least 1, got {n_workers!r}")
    out = Path(spec.out)
    tasks = expand(spec, unavailable=unavailable)
    prepare_folder(out, spec)
    with locked(out):
        return _run_tasks(
            out, tasks, scheduler, n_workers, progress, client, retry_failed, on_record, stale
        )


def _run_tasks(
    out: Path, tasks, scheduler, n_workers, progress, client, retry_failed, on_record, stale
) -> SweepOutcome:
    done = {r["run_id"]: r for r in read_store(out, repair=True)}
    known = {t.run_id for t in tasks}
    stray = sorted(set(done) - known)
    if stray:
        log.warning("%s: %d records in the store are not runs of this spec", out, len(stray))
    old = stale_runs(r for rid, r in done.items() if rid in known)
    if old and stale == "error":
        methods = sorted({done[rid].get("method") for rid in old})
        raise UsageError(
            f"{out}: {len(old)} of its {len(done)} stored runs were made by other code than "
            f"this (tslam's, or the back-end's own file; methods {', '.join(methods)}); run "
            "again with --stale redo (stale='redo') to make them anew with this code (the old "
            "records stay in the store file), or --stale keep to use them as they are"
        )
    if old:
        log.warning("%s: %d stored runs were made by other code: %s", out, len(old),
                    "running them again" if stale == "redo" else "kept as they are")  # fmt: skip
    skip = {rid for rid, r in done.items() if not (retry_failed and r.get("status") != "ok")}
    if stale == "redo":
        skip -= set(old)
    todo = [t for t in tasks if t.run_id not in skip]
    outcome = SweepOutcome(
        out=out,
        n_runs=len(tasks),
        n_skipped=len(tasks) - len(todo),
        n_ok=0,
        n_failed=0,
        wall_s=0.0,
        n_workers=0,
        n_stale=len(old),
    )
    if not todo:
        return outcome

    from distributed import as_completed

    own_client, own_cluster = client is None, None
    if own_client:
        client, own_cluster = _open_client(scheduler, n_workers)
    start = time.perf_counter()
    bar = None
    try:
        outcome.n_workers = len(client.scheduler_info().get("workers", {}))
        if progress:
            from tqdm import tqdm

            bar = tqdm(
                total=len(tasks), initial=outcome.n_skipped, desc="sweep", unit="run", smoothing=0.1
            )
        token = uuid.uuid4().hex[:8]
        by_key = {}
        futures = []
        for i, task in enumerate(todo):
            # earlier in the expansion, earlier to run (so the store fills in a useful order)
            fut = client.submit(
                execute,
                task,
                key=f"tslam-{task.run_id}-{token}",
                pure=False,
                priority=len(todo) - i,
            )
            by_key[fut.key] = task
            futures.append(fut)
        with open(out / STORE_FILE, "a", encoding="utf-8") as store:
            for fut in as_completed(futures):
                task = by_key[fut.key]
                try:
                    result = fut.result()
                except Exception as exc:  # the worker died (KilledWorker) or the task vanished
                    result = {
                        "status": "failed",
                        "error": f"{type(exc).__name__}: {exc}",
                        "traceback": traceback.format_exc(),
                    }
                fut.release()
                record = _save_run(out, task, result)
                store.write(json.dumps(record, sort_keys=True, allow_nan=True) + "\n")
                store.flush()
                os.fsync(store.fileno())
                if record["status"] == "ok":
                    outcome.n_ok += 1
                else:
                    outcome.n_failed += 1
                    outcome.failed.append(task.run_id)
                    log.warning("run %s failed: %s", task.run_id, record.get("error"))
                if bar is not None:
                    bar.update(1)
                if on_record is not None:
                    on_record(record)
    finally:
        outcome.wall_s = time.perf_counter() - start
        if bar is not None:
            bar.close()
        if own_client:
            client.close()
        if own_cluster is not None:
            own_cluster.close()
    return outcome
