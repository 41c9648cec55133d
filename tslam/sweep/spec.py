"""What a sweep is: its spec (a YAML file or ``tslam bench``'s options), checked and
expanded into a deterministic list of runs (the package doc)."""

from __future__ import annotations

import hashlib
import itertools
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pydantic

from tslam import limits
from tslam.errors import FormatError, UsageError, read_text

log = logging.getLogger(__name__)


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
