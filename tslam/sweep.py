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
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import json
import logging
import os
import shutil
import socket
import time
import traceback
import uuid
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pydantic

from tslam import limits
from tslam.errors import FormatError, TslamError, UsageError, read_text

log = logging.getLogger(__name__)

SPEC_FILE = "spec.json"
STORE_FILE = "results.jsonl"
RUNS_DIR = "runs"
LOCK_FILE = ".lock"

#: Grid keys that are not back-end settings.
RUN_KEYS = ("noise_level",)
#: Short names accepted on the command line and in YAML.
ALIASES = {"particles": "n_particles"}


class SweepSpec(pydantic.BaseModel):
    """What a sweep runs. Every field but ``logs`` and ``methods`` has a working default.

    ``grid`` maps a key to its values (in the order given); ``settings`` maps a method to fixed
    settings for it; ``relations`` maps a log (as written in ``logs``) to a reference relations
    file; ``max_steps`` keeps only the first steps of each log; ``out`` is the sweep's folder
    (not part of its identity). ``seeds`` names realisation ``r``'s run seed outright
    (``seeds[r]``, instead of one derived from ``seed``), so a sweep can repeat runs made with
    given seeds; ``realisations`` then defaults to ``len(seeds)`` and may take fewer.
    ``summary`` (``module:function`` or ``file.py:function``, not part of the identity) names a
    function that ``tslam bench`` calls with the sweep folder once every run is in; it returns
    a JSON-able dict, written to ``summary.json`` (:func:`write_summary`).
    """

    model_config = pydantic.ConfigDict(extra="forbid")

    logs: list[str]
    methods: list[str]
    grid: dict[str, list[Any]] = pydantic.Field(default_factory=dict)
    settings: dict[str, dict[str, Any]] = pydantic.Field(default_factory=dict)
    realisations: int = pydantic.Field(1, ge=1)
    seed: int = pydantic.Field(0, ge=0)
    max_steps: int | None = pydantic.Field(None, ge=1)
    relations: dict[str, str] = pydantic.Field(default_factory=dict)
    preset: str | None = None
    seeds: list[int] | None = None
    summary: str | None = None
    out: str | None = None

    @pydantic.model_validator(mode="before")
    @classmethod
    def _realisations_from_seeds(cls, data):
        if isinstance(data, dict) and isinstance(data.get("seeds"), list):
            if data.get("realisations") is None:
                data = {**data, "realisations": len(data["seeds"])}
        return data

    @pydantic.model_validator(mode="after")
    def _check_seeds(self):
        if self.seeds is not None:
            if not self.seeds or min(self.seeds) < 0 or len(set(self.seeds)) < len(self.seeds):
                raise ValueError("seeds must be distinct integers >= 0, at least one")
            if self.realisations > len(self.seeds):
                raise ValueError(
                    f"realisations {self.realisations} is more than the {len(self.seeds)} seeds"
                )
        return self

    def identity(self) -> dict:
        """The JSON form that defines the sweep (``out`` and ``summary`` excluded, and
        ``preset`` and ``seeds`` when unset, so that the specs stored before they existed still
        match), as stored in ``spec.json``."""
        exclude = {"out", "summary"}
        exclude |= {name for name in ("preset", "seeds") if getattr(self, name) is None}
        return json.loads(json.dumps(self.model_dump(exclude=exclude), sort_keys=True))


@dataclass(frozen=True)
class RunTask:
    """One run of a sweep: the arguments of :func:`tslam.run.run` and where it sits in the grid."""

    run_id: str
    index: int  # position in the expansion
    log: str
    method: str
    settings: dict  # requested settings (fixed ones and grid values) for this method
    noise_level: float | None  # None: the run's default
    params: dict  # the grid values of this point (only the keys that apply to this method)
    realisation: int
    seed: int
    max_steps: int | None = None
    relations: str | None = None
    preset: str | None = None  # the preset whose settings lie under ``settings`` (tslam.presets)


@dataclass
class SweepOutcome:
    """What :func:`run_sweep` did; ``str()`` is a one-line summary."""

    out: Path
    n_runs: int
    n_skipped: int  # already in the store
    n_ok: int  # ran now and succeeded
    n_failed: int  # ran now and failed
    wall_s: float
    n_workers: int
    failed: list = field(default_factory=list)  # run ids
    n_stale: int = 0  # stored runs made by other code (redone or kept, per ``stale``)

    def __str__(self) -> str:
        text = (
            f"sweep {self.out}: {self.n_runs} runs; {self.n_skipped} already done, "
            f"{self.n_ok + self.n_failed} ran now ({self.n_ok} ok, {self.n_failed} failed) "
            f"in {self.wall_s:.1f} s on {self.n_workers} worker(s); "
            f"tables: tslam table {self.out}"
        )
        if self.n_stale:
            text += f"\n{self.n_stale} stored run(s) had been made by other code"
        if self.failed:
            text += f"\nfailed runs: {', '.join(self.failed[:10])}" + (
                " ..." if len(self.failed) > 10 else ""
            )
        return text


# ---------------------------------------------------------------- the spec
def _check_keys(data, path) -> None:
    """Every mapping key in a sweep file is a name (a string), however deep."""
    stack = [data]
    while stack:
        item = stack.pop()
        if isinstance(item, dict):
            for key, value in item.items():
                if not isinstance(key, str):
                    raise FormatError(path, f"the key {str(key)[:24]!r} is not a name (a string)")
                stack.append(value)
        elif isinstance(item, list):
            stack.extend(item)


def _exists(path: Path) -> bool:
    """Whether ``path`` exists; False for a name the system cannot even look up (too long, a
    NUL byte), which a sweep file may hold."""
    try:
        return path.exists()
    except (OSError, ValueError):
        return False


def _no_alias_loader():
    """PyYAML's safe loader, refusing aliases (``*name``): a few hundred bytes of nested
    aliases expand to billions of nodes (a "billion laughs"); a sweep file never needs them."""
    import yaml

    class Loader(yaml.SafeLoader):
        def compose_node(self, parent, index):
            if self.check_event(yaml.AliasEvent):
                event = self.peek_event()
                raise yaml.composer.ComposerError(
                    None, None, "aliases (*name) are not allowed in a sweep file", event.start_mark
                )
            return super().compose_node(parent, index)

    return Loader


def build_spec(data: dict, where: str) -> SweepSpec:
    """A :class:`SweepSpec` from a mapping; a bad field is a UsageError naming ``where``."""
    try:
        return SweepSpec(**data)
    except pydantic.ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(p) for p in err["loc"]) or "spec"
        raise UsageError(f"{where}: {loc!r}: {err['msg']}") from None
    except TypeError as exc:
        raise UsageError(f"{where}: {exc}") from None


def suite_logs(suite, where: str) -> list[str]:
    """The logs of a benchmark suite section: every ``sim:WORLD:BEHAVIOUR:WHISKS@SEED`` of its
    ``worlds`` x ``behaviours`` x the seeds named by ``run`` (``evaluation_seeds``, the default,
    or ``tuning_seeds``; the two sets must not share a seed), in that order."""
    if not isinstance(suite, dict):
        raise UsageError(f"{where}: 'suite' must be a mapping (worlds:, behaviours:, ...)")
    known = {"worlds", "behaviours", "whisks", "tuning_seeds", "evaluation_seeds", "run"}
    if set(suite) - known:
        raise UsageError(f"{where}: suite: unknown keys {sorted(set(suite) - known)}")
    run = suite.get("run", "evaluation")
    if run not in ("evaluation", "tuning"):
        raise UsageError(f"{where}: suite.run must be 'evaluation' or 'tuning', got {run!r}")
    tuning = [int(s) for s in suite.get("tuning_seeds", [])]
    evaluation = [int(s) for s in suite.get("evaluation_seeds", [])]
    if set(tuning) & set(evaluation):
        raise UsageError(
            f"{where}: suite: seeds {sorted(set(tuning) & set(evaluation))} are both tuning and "
            "evaluation seeds"
        )
    seeds = evaluation if run == "evaluation" else tuning
    worlds, behaviours = suite.get("worlds") or [], suite.get("behaviours") or []
    if not (worlds and behaviours and seeds):
        raise UsageError(f"{where}: suite needs worlds, behaviours and {run}_seeds")
    whisks = int(suite.get("whisks", 2857))
    return [f"sim:{w}:{b}:{whisks}@{s}" for w in worlds for b in behaviours for s in seeds]


def load_spec_file(path: str | Path) -> SweepSpec:
    """A sweep spec from YAML. Relative log and relations paths are taken from the file's folder
    (a dataset name such as ``shrewbot-arena`` stays a name)."""
    import yaml

    from tslam import datasets

    path = Path(path)
    text = read_text(path, "sweep file")
    try:
        data = yaml.load(text, Loader=_no_alias_loader())  # noqa: S506 (a safe loader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = None if mark is None else mark.line + 1
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise FormatError(path, f"not valid YAML ({problem})", line) from None
    except RecursionError:
        raise FormatError(path, "not valid YAML (nested too deeply)") from None
    if not isinstance(data, dict):
        raise FormatError(path, "a sweep file is a YAML mapping (logs:, methods:, grid:, ...)")
    _check_keys(data, path)
    base = path.resolve().parent

    def local(p):
        p = str(p)
        if datasets.is_simulated(p) or p in datasets.REAL or Path(p).is_absolute():
            return p
        return str(base / p) if _exists(base / p) or not _exists(Path(p)) else p

    if "suite" in data:
        suite = data.pop("suite")
        data["logs"] = suite_logs(suite, str(path)) + list(data.get("logs") or [])
    if isinstance(data.get("logs"), str):
        data["logs"] = [data["logs"]]
    if isinstance(data.get("methods"), str):
        data["methods"] = [m.strip() for m in data["methods"].split(",")]
    if isinstance(data.get("logs"), list):
        data["logs"] = [local(p) for p in data["logs"]]
    if isinstance(data.get("relations"), dict):
        data["relations"] = {local(k): local(v) for k, v in data["relations"].items()}
    if isinstance(data.get("grid"), dict):
        data["grid"] = {k: (v if isinstance(v, list) else [v]) for k, v in data["grid"].items()}
    if data.get("out") is not None and not Path(str(data["out"])).is_absolute():
        data["out"] = str(base / str(data["out"]))
    if isinstance(data.get("summary"), str):
        module, sep, function = data["summary"].rpartition(":")
        if sep and module.endswith(".py") and not Path(module).is_absolute():
            data["summary"] = f"{base / module}:{function}"
    return build_spec(data, str(path))


# ---------------------------------------------------------------- expansion and validation
def _canonical_key(key: str) -> str:
    return ALIASES.get(key, key)


def _method_fields(name: str) -> tuple[type, set | None]:
    from tslam.backends.base import resolve_backend, settings_model
    from tslam.run import check_method_name

    check_method_name(name)
    cls = resolve_backend(name)
    model = settings_model(cls)
    return cls, (None if model is None else set(model.model_fields))


def _run_seed(seed: int, realisation: int) -> int:
    state = np.random.SeedSequence(seed, spawn_key=(realisation,)).generate_state(1, np.uint64)
    return int(state[0] >> np.uint64(1))


def _run_id(method: str, realisation: int, identity: dict) -> str:
    digest = hashlib.sha1(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:10]
    slug = "".join(c if c.isalnum() or c in "-_" else "-" for c in method).strip("-")
    return f"{slug}-r{realisation:03d}-{digest}"


def _check_noise_level(value) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise UsageError(f"grid noise_level: {value!r} is not a number")
    if not 0.0 <= value <= 1.0:  # compared as it is: a huge int does not fit a float
        raise UsageError(f"grid noise_level: {value!r} is outside [0, 1]")
    return float(value)


def expand(spec: SweepSpec, check_logs: bool = True, unavailable: str = "error") -> list[RunTask]:
    """All runs of a sweep, in a fixed order, after checking everything that can be checked.

    Order: realisation, then log, then method, then the grid's points (keys in the order given,
    the last varying fastest). Raises :class:`UsageError` naming the problem for an unknown
    method, an unknown grid key or setting, a bad value, or (with ``check_logs``) a missing log;
    no run starts before this has passed.

    ``unavailable="record"`` (the demo's choice) keeps a method whose back-end cannot be
    imported: its runs are expanded with no settings of their own (only ``noise_level`` applies)
    and each fails on its worker with the import error, which the store records.
    """
    if unavailable not in ("error", "record"):
        raise ValueError(f"unavailable must be 'error' or 'record', not {unavailable!r}")
    from tslam import datasets
    from tslam.backends.base import validate_settings

    if not spec.methods:
        raise UsageError("the sweep has no methods")
    if not spec.logs:
        raise UsageError("the sweep has no logs")
    for what, items in (("method", spec.methods), ("log", spec.logs)):
        dup = sorted({x for x in items if items.count(x) > 1})
        if dup:
            raise UsageError(f"{what} {dup[0]!r} is listed twice")
    grid: dict[str, list] = {}
    for key, values in spec.grid.items():
        canonical = _canonical_key(key)
        if canonical in grid:
            raise UsageError(f"grid key {key!r} is given twice (as {canonical!r})")
        if not values:
            raise UsageError(f"grid key {key!r} has no values")
        if len({json.dumps(v, sort_keys=True) for v in values}) != len(values):
            raise UsageError(f"grid key {key!r} repeats a value: {values}")
        grid[canonical] = list(values)
    if "noise_level" in grid:
        grid["noise_level"] = [_check_noise_level(v) for v in grid["noise_level"]]

    classes, fields = {}, {}
    for method in spec.methods:
        try:
            classes[method], fields[method] = _method_fields(method)
        except UsageError as exc:
            if unavailable == "error":
                raise
            log.warning("%s; its runs will be recorded as failed", exc)
            classes[method], fields[method] = None, set()
    for method in spec.settings:
        if method not in spec.methods:
            raise UsageError(f"settings are given for {method!r}, which is not among the methods")
    preset_settings: dict[str, dict] = {}
    if spec.preset is not None:
        from tslam import presets

        preset = presets.load(spec.preset)
        preset_settings = {m: preset.methods[m] for m in spec.methods if m in preset.methods}
        if not preset_settings:
            raise UsageError(
                f"preset {spec.preset!r} has settings for {', '.join(sorted(preset.methods))}, "
                f"none of the sweep's methods"
            )
    for key in grid:
        if key in RUN_KEYS:
            continue
        if not any(f is not None and key in f for f in fields.values()):
            known = "; ".join(
                f"{m}: {', '.join(sorted(f)) if f else 'none'}" for m, f in fields.items()
            )
            raise UsageError(
                f"grid key {key!r} is not a setting of any method ({known}; "
                f"or {', '.join(RUN_KEYS)})"
            )
    fixed = {}
    for method in spec.methods:
        fixed[method] = {_canonical_key(k): v for k, v in spec.settings.get(method, {}).items()}
        clash = sorted(set(fixed[method]) & set(grid))
        if clash:
            raise UsageError(f"{method!r}: {clash[0]!r} is both a fixed setting and a grid key")
        # a preset's settings lie under the fixed settings and the grid
        under = {
            k: v
            for k, v in preset_settings.get(method, {}).items()
            if k not in fixed[method] and k not in grid
        }
        fixed[method] = {**under, **fixed[method]}
        if classes[method] is not None:
            validate_settings(method, classes[method], fixed[method])

    if check_logs:
        for name in spec.logs:
            datasets.resolve(name)
        for name, path in spec.relations.items():
            if name not in spec.logs:
                raise UsageError(f"relations are given for {name!r}, which is not among the logs")
            if not Path(path).exists():
                raise UsageError(f"relations file for {name!r} not found: {path}")

    limits.check_runs(_count_runs(spec, grid, classes, fields), "the sweep")
    checked: set[str] = set()
    tasks: list[RunTask] = []
    random = [m for m in spec.methods if not getattr(classes[m], "deterministic", False)]
    for r in range(spec.realisations if random else 1):
        seed = spec.seeds[r] if spec.seeds is not None else _run_seed(spec.seed, r)
        for log_name in spec.logs:
            for method in spec.methods:
                if r > 0 and getattr(classes[method], "deterministic", False):
                    continue  # the same numbers whatever the seed: one realisation is all
                keys = [
                    k for k in grid if k in RUN_KEYS or (fields[method] and k in fields[method])
                ]
                for combo in itertools.product(*(grid[k] for k in keys)):
                    params = dict(zip(keys, combo, strict=True))
                    settings = {
                        **fixed[method],
                        **{k: v for k, v in params.items() if k not in RUN_KEYS},
                    }
                    if r == 0 and classes[method] is not None:
                        _check_task(method, classes[method], settings, spec.max_steps, checked)
                    noise = params.get("noise_level")
                    identity = dict(
                        log=log_name,
                        method=method,
                        settings=settings,
                        noise_level=noise,
                        realisation=r,
                        seed=seed,
                        max_steps=spec.max_steps,
                        relations=spec.relations.get(log_name),
                    )
                    tasks.append(
                        RunTask(
                            run_id=_run_id(method, r, identity),
                            index=len(tasks),
                            params=params,
                            preset=spec.preset if method in preset_settings else None,
                            **identity,
                        )
                    )
    return tasks


def _count_runs(spec: SweepSpec, grid: dict, classes: dict, fields: dict) -> int:
    """How many runs :func:`expand` makes, counted without making them."""
    total = 0
    for method in spec.methods:
        points = 1
        for key, values in grid.items():
            if key in RUN_KEYS or (fields[method] and key in fields[method]):
                points *= len(values)
        once = getattr(classes[method], "deterministic", False)
        total += (1 if once else spec.realisations) * points
    return total * len(spec.logs)


def _check_task(method: str, cls, settings: dict, max_steps, checked: set) -> None:
    """Each distinct (method, settings) of a sweep: its settings valid, finite, and within the
    memory cap (:mod:`tslam.limits`), before any run starts."""
    from tslam.backends.base import validate_settings
    from tslam.run import check_settings

    key = json.dumps([method, settings], sort_keys=True, default=str)
    if key in checked:
        return
    checked.add(key)
    check_settings(method, settings)
    effective = validate_settings(method, cls, settings)
    check_settings(method, effective)
    limits.check_run(method, effective, max_steps, f"{method} with {settings or 'its defaults'}")


# ---------------------------------------------------------------- the store
def read_store(folder: str | Path, repair: bool = False) -> list[dict]:
    """The store's records, one per run id (the last record wins), in file order.

    A last line without its newline or that is not valid JSON is what a sweep killed mid-write
    leaves: it is ignored (``repair=True`` also cuts it from the file). A bad line anywhere else
    is corruption and raises :class:`FormatError` with its line number.
    """
    path = Path(folder) / STORE_FILE
    if not path.exists():
        return []
    data = path.read_bytes()
    lines = data.split(b"\n")  # the last piece is b"" when the file ends with a newline
    records: dict[str, dict] = {}
    good_end = 0
    for i, line in enumerate(lines):
        if i == len(lines) - 1:
            if line.strip():
                log.warning("%s: dropping a half-written last line (%d bytes)", path, len(line))
            break
        if line.strip():
            try:
                record = json.loads(line)
            except ValueError as exc:
                raise FormatError(path, f"not valid JSON ({exc.msg})", line=i + 1) from None
            if not isinstance(record, dict) or "run_id" not in record:
                raise FormatError(path, "not a run record (no run_id)", line=i + 1)
            records.pop(record["run_id"], None)
            records[record["run_id"]] = record
        good_end += len(line) + 1
    if repair and good_end < len(data):
        with open(path, "r+b") as fh:
            fh.truncate(good_end)
    return list(records.values())


def load_spec(folder: str | Path) -> dict:
    path = Path(folder) / SPEC_FILE
    try:
        return json.loads(path.read_text())
    except OSError:
        raise UsageError(f"{folder} is not a sweep folder (no {SPEC_FILE})") from None
    except ValueError as exc:
        raise FormatError(path, f"not valid JSON ({exc})") from None


SUMMARY_FILE = "summary.json"


def load_summary_function(ref: str) -> Callable[[Path], dict]:
    """The function named by a sweep's ``summary``: ``package.module:function`` (imported) or
    ``path/to/file.py:function`` (loaded from that file, which need not be importable)."""
    import importlib
    import importlib.util

    module_name, sep, function = ref.rpartition(":")
    if not (sep and module_name and function.isidentifier()):
        raise UsageError(f"summary {ref!r} is not module:function or file.py:function")
    if module_name.endswith(".py"):
        path = Path(module_name)
        if not path.is_file():
            raise UsageError(f"summary {ref!r}: no file {path}")
        name = "tslam_summary_" + hashlib.sha1(str(path.resolve()).encode()).hexdigest()[:12]
        loader_spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(loader_spec)
        loader_spec.loader.exec_module(module)
    else:
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:
            raise UsageError(f"summary {ref!r}: cannot import {module_name} ({exc})") from None
    fn = getattr(module, function, None)
    if not callable(fn):
        raise UsageError(f"summary {ref!r}: {module_name} has no function {function!r}")
    return fn


def write_summary(ref: str, folder: str | Path) -> Path:
    """Call the summary function ``ref`` on the sweep ``folder`` (it reads the store and the run
    folders) and write what it returns, with its name, to ``folder/summary.json``."""
    from tslam.report import write_json

    folder = Path(folder)
    summary = load_summary_function(ref)(folder)
    if not isinstance(summary, dict):
        raise TslamError(f"summary {ref!r} returned {type(summary).__name__}, not a dict")
    path = folder / SUMMARY_FILE
    write_json(path, {"summary_function": ref.rpartition(":")[2], **summary})
    return path


def _prepare_folder(out: Path, spec: SweepSpec) -> None:
    identity = spec.identity()
    spec_path = out / SPEC_FILE
    if spec_path.exists():
        stored = load_spec(out)
        if stored != identity:
            diff = sorted(
                k for k in set(stored) | set(identity) if stored.get(k) != identity.get(k)
            )
            raise UsageError(
                f"{out} holds another sweep (its {SPEC_FILE} differs in {', '.join(diff)}); "
                f"use another --out, or remove the folder to start again"
            )
        return
    if out.exists() and any(out.iterdir()):
        raise UsageError(f"{out} is not empty and is not a sweep folder (no {SPEC_FILE})")
    out.mkdir(parents=True, exist_ok=True)
    tmp = spec_path.with_name(SPEC_FILE + ".partial")
    tmp.write_text(json.dumps(identity, indent=2, sort_keys=True) + "\n")
    tmp.replace(spec_path)


def _task_record(task: RunTask) -> dict:
    return {
        "run_id": task.run_id,
        "index": task.index,
        "log": task.log,
        "method": task.method,
        "settings": task.settings,
        "noise_level": task.noise_level,
        "params": task.params,
        "realisation": task.realisation,
        "seed": task.seed,
    }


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
    record = _task_record(task)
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
    _prepare_folder(out, spec)
    with _locked(out):
        return _run_tasks(
            out, tasks, scheduler, n_workers, progress, client, retry_failed, on_record, stale
        )


@contextlib.contextmanager
def _locked(out: Path):
    """Hold the sweep folder's lock: one sweep at a time writes a store. The lock goes with
    the process that holds it, so a killed sweep leaves nothing to clean up."""
    import fcntl

    with open(out / LOCK_FILE, "a") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise UsageError(f"another sweep is running into {out} (wait for it)") from None
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _joined(code: str | None, method_code: str | None) -> str | None:
    """tslam's fingerprint, with ``+`` the back-end file's where there is one."""
    return code if code is None or method_code is None else f"{code}+{method_code}"


def record_code(record: dict) -> str | None:
    """The fingerprint of the code that made a stored run's result: tslam's, and for a
    back-end from outside tslam ``+`` that of its source file (None: a failed run, or one made
    before results carried it)."""
    v = (record.get("result") or {}).get("versions") or {}
    return _joined(v.get("tslam_code"), v.get("method_code"))


def current_code(method: str) -> str:
    """What :func:`record_code` gives for a run of ``method`` made now, by a fresh process."""
    from tslam.run import code_fingerprint, method_fingerprint

    return _joined(code_fingerprint(), method_fingerprint(method, fresh=True))


def stale_runs(records: Iterable[dict]) -> list[str]:
    """The run ids of successful ``records`` whose result was made by other code than a run of
    its method made now would be (:func:`current_code`); records that carry no fingerprint
    (made before there was one) are stale too."""
    records = [r for r in records if r.get("status") == "ok"]
    now = {m: current_code(m) for m in {r.get("method") for r in records}}
    return [r["run_id"] for r in records if record_code(r) != now[r.get("method")]]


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
