"""Sweeps: many runs of (log, method, settings, noise level, seed) on Dask, into a resumable store.

A sweep is described by a :class:`SweepSpec` (a YAML file, :func:`load_spec_file`, or the
options of ``tslam bench``, :func:`tslam.cli.spec_from_args`):
logs, methods, a grid of values, per-method fixed settings, the number of realisations and a
seed. :func:`expand` turns it into a deterministic list of :class:`RunTask`; :func:`run_sweep`
executes them on a Dask distributed cluster (a local one by default) and writes the sweep folder:

- ``spec.json``: the spec (its identity: resuming with another spec is an error);
- ``results.jsonl``: the store, one JSON object per finished run, appended by the client process
  as runs finish (workers never write it), flushed line by line. A run that raised is recorded
  with ``status: "failed"``, its error and its traceback, and the sweep goes on;
- ``runs/<run_id>/``: each successful run's folder (:meth:`tslam.run.RunResult.save`);
- ``.lock``: held (``flock``) by the sweep writing the store, so two never write it at once.

Grid rule: ``noise_level`` (the paper's lambda) applies to every method; any other key is a
back-end setting (``particles`` is short for ``n_particles``) and applies only to the methods
whose ``Settings`` declare it: ``--grid n_particles=32,100`` gives two points for ``pf`` and one
for ``dead-reckoning``. A key no method declares is an error.

Seeds: realisation ``r`` of every method and grid point runs with the same seed,
``SeedSequence(seed, spawn_key=(r,))`` (the ``r``-th child of ``SeedSequence(seed).spawn``),
reduced to a 63-bit integer; so methods and parameter points are compared on common random
numbers, and realisations differ from each other.

A back-end whose class sets ``deterministic = True`` (dead reckoning, the pose graph: they draw
no random numbers) runs realisation 0 only: its other realisations would repeat its numbers.

Resume: running the same spec into the same folder skips every run already in the store; a
half-written last line (a sweep killed while writing) is dropped first. Each run's result
carries the fingerprint of the tslam code that made it (``versions.tslam_code``,
:func:`tslam.run.code_fingerprint`) and, for a back-end from outside tslam, of the file that
defines it (``versions.method_code``, :func:`tslam.run.method_fingerprint`; what that file
imports is not covered). If stored runs were made by other code, resuming refuses
(``stale="error"``) unless told to run them again (``"redo"``: the new records supersede the old,
which stay in the store file) or to keep them (``"keep"``), so that one table never mixes
code versions unawares.

The package in three modules: :mod:`~tslam.sweep.spec` (the spec, its file and its expansion
into runs), :mod:`~tslam.sweep.store` (the folder: store, spec, lock, summary, staleness) and
:mod:`~tslam.sweep.engine` (the runs executed on Dask and saved as they finish).
"""

from __future__ import annotations

from tslam.sweep.engine import check_scheduler_address, execute, run_sweep
from tslam.sweep.spec import (
    ALIASES,
    LOCK_FILE,
    RUN_KEYS,
    RUNS_DIR,
    SPEC_FILE,
    STORE_FILE,
    RunTask,
    SweepOutcome,
    SweepSpec,
    build_spec,
    expand,
    load_spec_file,
    suite_logs,
)
from tslam.sweep.store import (
    SUMMARY_FILE,
    current_code,
    load_spec,
    load_summary_function,
    locked,
    prepare_folder,
    read_store,
    record_code,
    stale_runs,
    task_record,
    write_summary,
)

__all__ = [
    "ALIASES",
    "LOCK_FILE",
    "RUNS_DIR",
    "RUN_KEYS",
    "SPEC_FILE",
    "STORE_FILE",
    "SUMMARY_FILE",
    "RunTask",
    "SweepOutcome",
    "SweepSpec",
    "build_spec",
    "check_scheduler_address",
    "current_code",
    "execute",
    "expand",
    "load_spec",
    "load_spec_file",
    "load_summary_function",
    "locked",
    "prepare_folder",
    "read_store",
    "record_code",
    "run_sweep",
    "stale_runs",
    "suite_logs",
    "task_record",
    "write_summary",
]
