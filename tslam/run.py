"""One run: (log, method, settings, noise level, seed) -> one self-describing :class:`RunResult`.

The pipeline owns everything around the back-end: it opens the log, builds the back-end with
validated settings and a generator seeded from ``seed``, feeds it every step while timing each
one, computes the metrics of the online and (where there is one) the smoothed estimate, and
records the versions of tslam and its main dependencies, and a fingerprint of tslam's own
source (:func:`code_fingerprint`; for a back-end from outside tslam also of the file that
defines it, :func:`method_fingerprint`: a sweep resumed after the code changed tells its runs
apart by them). A result is saved as one folder:

- ``result.json``: method, seed, log, noise level, settings, metrics, metrics_smoothed, timing,
  peak_rss_mb, versions, diagnostics, the odometry model;
- ``trajectories.npz``: the exact arrays (t, poses, poses_smoothed, ground_truth, odometry,
  and ``covariances`` (N, 3, 3) of the online poses where the back-end has a ``covariance()``:
  then the online metrics also hold :func:`tslam.metrics.consistency`'s NEES figures);
- ``poses.tum``, ``poses_smoothed.tum``, ``ground_truth.tum``, ``odometry.tum``: the same in TUM
  format for other tools (``odometry.tum`` is the dead reckoning of the back-ends' input);
- ``map.npz``: the final map, where the back-end has one.

:meth:`RunResult.load` reads the folder back unchanged.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import resource
import time
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path

import numpy as np

from tslam import __version__, limits, metrics, sources
from tslam.backends.base import GridMap, make_backend, resolve_backend, settings_model
from tslam.errors import TslamError, UsageError, check_number, doing

log = logging.getLogger(__name__)

_VERSIONED = ("numpy", "scipy", "gtsam", "open3d", "evo", "numba", "dask")


def code_fingerprint(root: str | Path | None = None) -> str:
    """A digest (16 hex digits) of every ``.py`` file under ``root`` (default: the installed
    ``tslam`` package): SHA-256 over each file's path relative to ``root`` and its bytes, in
    sorted path order. Any edit to tslam's code changes it; the file system's order does not.
    Methods loaded from elsewhere (``module:Class``) are not covered."""
    if root is None:
        return _OWN_FINGERPRINT
    root = Path(root)
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py"), key=lambda q: q.relative_to(root).as_posix()):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0")
        digest.update(path.read_bytes() + b"\0")
    return digest.hexdigest()[:16]


# taken when this module is imported, so that it describes the code this process runs even if
# the files change afterwards
_OWN_FINGERPRINT = code_fingerprint(Path(__file__).resolve().parent)


_METHOD_CODE: dict[str, str | None] = {}


def method_fingerprint(method: str, fresh: bool = False) -> str | None:
    """A digest (16 hex digits) of the source file that defines the back-end ``method`` when it
    comes from outside tslam (``package.module:Class``); None for one inside tslam, which
    :func:`code_fingerprint` covers, or one without a source file. The file alone counts, not
    what it imports.

    The digest is taken the first time this process asks for it (right after the module is
    imported to run it), so that it describes the code the process runs even if the file
    changes afterwards; ``fresh=True`` reads the file as it is now, i.e. what a new process
    would run."""
    if not fresh and method in _METHOD_CODE:
        return _METHOD_CODE[method]
    import inspect

    from tslam.backends.base import resolve_backend

    try:
        source = inspect.getsourcefile(resolve_backend(method))
    except TypeError:  # a class without a Python source file
        source = None
    digest = None
    if source is not None:
        path = Path(source).resolve()
        if not path.is_relative_to(Path(__file__).resolve().parent):
            digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    if not fresh:
        _METHOD_CODE[method] = digest
    return digest


def versions() -> dict:
    out = {"tslam": __version__, "tslam_code": code_fingerprint()}
    for name in _VERSIONED:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def peak_rss_mb() -> float:
    """Peak resident set size of this process since :func:`reset_peak_rss` (or since it
    started), MiB: Linux's ``VmHWM``, else ``ru_maxrss`` (never reset)."""
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def reset_peak_rss() -> bool:
    """Start :func:`peak_rss_mb`'s peak again from the present resident size (Linux: ``5`` to
    ``/proc/self/clear_refs``), so that each run in a long-lived sweep worker reports its own
    peak; returns whether it could."""
    try:
        with open("/proc/self/clear_refs", "w") as refs:
            refs.write("5")
        return True
    except OSError:
        return False


@dataclass
class RunResult:
    method: str
    log: str
    seed: int
    noise_level: float
    settings: dict
    t: np.ndarray
    poses: np.ndarray
    metrics: dict
    timing: dict
    peak_rss_mb: float
    versions: dict
    poses_smoothed: np.ndarray | None = None
    metrics_smoothed: dict | None = None
    ground_truth: np.ndarray | None = None
    odometry: np.ndarray | None = None
    map: GridMap | None = None
    diagnostics: dict = field(default_factory=dict)
    odometry_model: dict | None = None
    step_times_ms: np.ndarray | None = None
    covariances: np.ndarray | None = None  # (N, 3, 3) of the online poses, if the back-end says
    preset: dict | None = None  # the preset used: its name and the settings it gave (tslam.presets)

    def summary(self) -> dict:
        """The JSON part of the result (everything but the arrays)."""
        return {
            "method": self.method,
            "log": self.log,
            "seed": self.seed,
            "noise_level": self.noise_level,
            "settings": self.settings,
            "metrics": self.metrics,
            "metrics_smoothed": self.metrics_smoothed,
            "timing": self.timing,
            "peak_rss_mb": self.peak_rss_mb,
            "versions": self.versions,
            "diagnostics": self.diagnostics,
            "odometry_model": self.odometry_model,
            "preset": self.preset,
            "n_steps": int(len(self.t)),
        }

    def save(self, folder: str | Path, overwrite: bool = True) -> Path:
        """Write the result's folder. The files of a run already in it are removed first, so
        none of the old run's stays beside the new one's; ``overwrite=False`` refuses such a
        folder instead (:func:`check_out_folder`; ``tslam run`` without ``--overwrite``)."""
        from tslam.logs.tum import write_tum

        folder = Path(folder)
        for old in check_out_folder(folder, overwrite):
            old.unlink()
        folder.mkdir(parents=True, exist_ok=True)
        arrays = {"t": self.t, "poses": self.poses}
        for name in ("poses_smoothed", "ground_truth", "odometry", "step_times_ms", "covariances"):
            if getattr(self, name) is not None:
                arrays[name] = getattr(self, name)
        np.savez_compressed(folder / "trajectories.npz", **arrays)
        write_tum(folder / "poses.tum", self.t, self.poses)
        for name in ("poses_smoothed", "ground_truth", "odometry"):
            if getattr(self, name) is not None:
                write_tum(folder / f"{name}.tum", self.t, getattr(self, name))
        if self.map is not None:
            np.savez_compressed(
                folder / "map.npz",
                probability=self.map.probability,
                origin=self.map.origin,
                resolution=self.map.resolution,
            )
        summary = jsonable(self.summary())
        undefined = {
            path: {"value": repr(value), "reason": self._reason(path, value)}
            for path, value in _nonfinite(summary)
        }
        if undefined:
            summary["undefined"] = undefined
        text = json.dumps(
            jsonable(summary, nonfinite=None), indent=2, sort_keys=True, allow_nan=False
        )
        (folder / "result.json").write_text(text + "\n")
        return folder

    def _reason(self, path: str, value: float) -> str:
        part, _, key = path.partition(".")
        if part in ("metrics", "metrics_smoothed") and "." not in key:
            return _why_undefined(key, value, getattr(self, part) or {}, [], len(self.t))
        return "not a finite number"

    @classmethod
    def load(cls, folder: str | Path) -> RunResult:
        folder = Path(folder)
        try:
            summary = json.loads((folder / "result.json").read_text())
            arrays = dict(np.load(folder / "trajectories.npz"))
        except (OSError, ValueError) as exc:
            raise TslamError(f"{folder}: not a readable run result ({exc})") from None
        grid = None
        if (folder / "map.npz").exists():
            with np.load(folder / "map.npz") as m:
                grid = GridMap(m["probability"], m["origin"], float(m["resolution"]))
        summary.pop("n_steps", None)
        for path, entry in summary.pop("undefined", {}).items():
            _restore(summary, path, float(entry["value"]))
        return cls(
            **summary,
            t=arrays["t"],
            poses=arrays["poses"],
            poses_smoothed=arrays.get("poses_smoothed"),
            ground_truth=arrays.get("ground_truth"),
            odometry=arrays.get("odometry"),
            step_times_ms=arrays.get("step_times_ms"),
            covariances=arrays.get("covariances"),
            map=grid,
        )


#: The files a run's folder may hold (:meth:`RunResult.save`).
RUN_FILES = (
    "result.json",
    "trajectories.npz",
    "poses.tum",
    "poses_smoothed.tum",
    "ground_truth.tum",
    "odometry.tum",
    "map.npz",
)


def check_out_folder(folder, overwrite: bool = False) -> list[Path]:
    """Check a run's output folder before the run: :class:`UsageError` if it is a file, or if
    it holds a run's files and not ``overwrite``. Returns those files (for ``overwrite`` to
    remove); other files in the folder are left alone."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise UsageError(f"--out {folder} is a file, not a folder")
    old = [folder / name for name in RUN_FILES if (folder / name).exists()]
    if old and not overwrite:
        raise UsageError(
            f"--out {folder} holds another run ({old[0].name}); give --overwrite to replace it, "
            "or another folder"
        )
    return old


_KEEP = object()


def _nonfinite(obj, prefix: str = ""):
    """``(path, value)`` of every NaN or infinity in a JSON-able ``obj``; a path joins dict keys
    and list indexes with dots (``metrics.zeta_1800s``)."""
    if isinstance(obj, dict):
        for key, value in obj.items():
            yield from _nonfinite(value, f"{prefix}{key}.")
    elif isinstance(obj, list):
        for i, value in enumerate(obj):
            yield from _nonfinite(value, f"{prefix}{i}.")
    elif isinstance(obj, float) and not math.isfinite(obj):
        yield prefix[:-1], obj


def _restore(summary: dict, path: str, value: float) -> None:
    """Put ``value`` back at ``path`` (:func:`_nonfinite`), where result.json holds null."""
    *parents, last = path.split(".")
    node = summary
    for part in parents:
        node = node[int(part)] if isinstance(node, list) else node.get(part)
        if node is None:
            return
    if isinstance(node, list):
        node[int(last)] = value
    elif isinstance(node, dict) and node.get(last, 0) is None:
        node[last] = value


def jsonable(obj, nonfinite=_KEEP):
    """``obj`` with numpy arrays and scalars as plain lists and numbers, keys as strings.

    ``nonfinite``: leave NaN and infinities as they are (the default; ``json`` writes them as
    ``NaN``), or give a value to write in their place (``None`` for strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v, nonfinite) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v, nonfinite) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist(), nonfinite)
    if isinstance(obj, np.generic):
        obj = obj.item()
    if nonfinite is not _KEEP and isinstance(obj, float) and not math.isfinite(obj):
        return nonfinite
    return obj


def well_conditioned(covs: np.ndarray, rcond: float = 1e-12) -> np.ndarray:
    """``covs (N, 3, 3)`` with NaN where a covariance is not positive definite to working
    precision (smallest eigenvalue <= ``rcond`` times the largest: a cloud of 2 or 3 particles
    spans fewer than 3 dimensions), so that NEES leaves those steps out instead of failing."""
    covs = np.array(covs, dtype=float)
    finite = np.all(np.isfinite(covs), axis=(1, 2))
    ok = finite.copy()
    if finite.any():
        eig = np.linalg.eigvalsh(covs[finite])
        ok[finite] = eig[:, 0] > rcond * np.maximum(eig[:, -1], 0.0)
    covs[~ok] = np.nan
    return covs


def explained_metrics(evaluate, t_est, est, **kwargs) -> dict:
    """``evaluate(t_est, est, **kwargs)`` (:func:`tslam.metrics.evaluate`), with ``undefined``:
    for each figure that came out NaN or infinite, why (the warnings the metrics logged, or
    what about the input makes it so). For strict JSON output, which writes those as null."""
    import logging as logging_

    class Keep(logging_.Handler):
        def __init__(self):
            super().__init__(logging_.WARNING)
            self.messages: list[str] = []

        def emit(self, record):
            self.messages.append(record.getMessage())

    keep = Keep()
    metrics_log = logging_.getLogger("tslam.metrics")
    metrics_log.addHandler(keep)
    try:
        out = evaluate(t_est, est, **kwargs)
    finally:
        metrics_log.removeHandler(keep)
    n_poses = len(np.asarray(t_est).reshape(-1))
    undefined = {
        key: _why_undefined(key, value, out, keep.messages, n_poses)
        for key, value in out.items()
        if isinstance(value, float) and not math.isfinite(value)
    }
    if undefined:
        out["undefined"] = undefined
    return out


def _why_undefined(key: str, value: float, out: dict, messages: list[str], n_poses: int) -> str:
    said = [m for m in messages if m.split(":")[0].split("_")[0] in key]
    if key.startswith("relations_"):
        n = out.get("relations_n", 0)
        if n == 0:
            return "no relation matches the estimate: no pose within 0.1 s of its timestamps"
        if "_std_" in key and n < 2:
            return f"a standard deviation needs 2 relations; {n} matched"
    if n_poses < 2 and key.startswith(("omega", "zeta", "E_")):
        return (
            f"{n_poses} pose: the alignment of one pose leaves no error, so Omega (E / E_in) "
            "and zeta are 0 / 0, undefined; they need two poses or more"
        )
    if said:
        return "; ".join(said)
    if key.startswith("omega"):
        if math.isinf(value):
            return "the input's error E_in is 0, so the ratio is infinite"
        return "the estimate's error and the input's are both 0: 0 / 0"
    if key.startswith("zeta"):
        return "the run is not longer than the interval T_zeta"
    if key.startswith("nees"):
        return "no step has a positive definite covariance"
    return "undefined for this input"


def default_noise_level(settings: dict) -> float:
    """Mapping only is the paper's ``lambda = 0``; everything else defaults to ``lambda = 1``."""
    return 0.0 if settings.get("mode") == "mapping" else 1.0


#: Intervals T (s) at which every run also reports zeta(T), for the paper's Fig. 2 (zeta vs T).
ZETA_CURVE_S = (60.0, 300.0, 600.0, 900.0, 1200.0, 1500.0, 2100.0, 2400.0, 2700.0, 3000.0)


def run(
    log,
    method: str,
    settings: dict | None = None,
    noise_level: float | None = None,
    seed: int = 0,
    relations=None,
    max_steps: int | None = None,
    progress: bool = False,
    preset: str | None = None,
) -> RunResult:
    """Run ``method`` on ``log`` (a dataset name, a path or a log object) and score it.

    ``settings`` are the back-end's (``n_particles``, ``p_prior``, ``mode``, ...);
    ``noise_level`` is the paper's lambda (default 1, or 0 for ``mode=mapping``);
    ``seed`` seeds the back-end's generator through ``numpy.random.SeedSequence``. A source
    may carry per-method default settings (``context.meta["backend_settings"]``; laser logs
    carry ``backends:`` of ``laser.yaml``): they are the defaults under ``settings``. A
    ``preset`` (a name of :mod:`tslam.presets`) lies between the two: above the source's
    defaults, under ``settings``.
    """
    if preset is not None:
        from tslam import presets

        record = presets.load(preset).record(method)
        merged = {**record["settings"], **(settings or {})}
        result = run(log, method, merged, noise_level, seed, relations, max_steps, progress)
        result.preset = record
        return result
    settings = dict(settings or {})
    check_request(method, settings, noise_level, seed, max_steps)
    reset_peak_rss()  # this run's own peak, also in a worker that ran others before
    lam = default_noise_level(settings) if noise_level is None else float(noise_level)
    with doing(f"reading {getattr(log, 'name', None) or log}"):
        src = sources.open_source(log, lam, relations, max_steps)
    defaults = src.context.meta.get("backend_settings", {}).get(method, {})
    settings = {**defaults, **settings}
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    effective = _validated(method, settings)
    check_settings(method, effective)  # as the back-end will see them ("inf" is a float too)
    limits.check_run(method, effective, src.n_steps, f"{method} on {src.name or 'the log'}")
    with doing(f"starting {method}"):
        backend, effective = make_backend(method, settings, src.context, rng)
    with doing(f"running {method} on {src.name or 'the log'}"):
        return _run_steps(src, method, backend, effective, seed, progress)


def _validated(method: str, settings: dict) -> dict:
    from tslam.backends.base import validate_settings

    return validate_settings(method, resolve_backend(method), settings)


def check_request(method, settings: dict, noise_level=None, seed=0, max_steps=None) -> None:
    """Refuse (:class:`UsageError`) what cannot be run, before anything is read: a method name
    that is not a built-in or ``package.module:Class``, a setting that is not finite or a bool
    where the back-end wants a number, a noise level outside [0, 1], a negative seed."""
    check_method_name(method)
    if noise_level is not None:
        lam = check_number(noise_level, "noise_level")
        if not 0.0 <= lam <= 1.0:
            raise UsageError(f"noise_level must be in [0, 1], got {noise_level!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise UsageError(f"seed must be a non-negative integer, got {seed!r}")
    if max_steps is not None and (
        isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1
    ):
        raise UsageError(f"max_steps must be a positive integer, got {max_steps!r}")
    check_settings(method, settings)


def check_method_name(method) -> None:
    """A built-in name or ``package.module:Class`` with Python identifiers only (no paths)."""
    from tslam.backends.base import BUILTIN

    if not isinstance(method, str) or not method:
        raise UsageError(f"a method is a name or package.module:Class, got {method!r}")
    if method in BUILTIN:
        return
    module, sep, attr = method.partition(":")
    parts = module.split(".")
    if not sep or not attr.isidentifier() or not all(p.isidentifier() for p in parts):
        raise UsageError(
            f"unknown method {method!r}: use one of {', '.join(BUILTIN)} or "
            "'package.module:Class' (Python names, not a path)"
        )


def check_settings(method: str, settings: dict) -> None:
    """Every number in ``settings`` finite (and below :data:`tslam.errors.MAX_MAGNITUDE`), and
    no bool given for a setting the back-end's ``Settings`` declares as a number."""
    model = settings_model(resolve_backend(method)) if settings else None
    for key, value in settings.items():
        _check_finite(value, f"method {method!r}: setting {key!r}")
        field = None if model is None else model.model_fields.get(key)
        if isinstance(value, bool) and field is not None and not _takes_bool(field.annotation):
            raise UsageError(f"method {method!r}: setting {key!r}: {value!r} is not a number")


def _check_finite(value, what: str) -> None:
    if isinstance(value, float | int) and not isinstance(value, bool):
        check_number(value, what)
    elif isinstance(value, list | tuple):
        for item in value:
            _check_finite(item, what)
    elif isinstance(value, dict):
        for item in value.values():
            _check_finite(item, what)


def _takes_bool(annotation) -> bool:
    import typing

    if annotation is bool:
        return True
    return any(_takes_bool(a) for a in typing.get_args(annotation))


def _run_steps(src, method, backend, effective, seed, progress) -> RunResult:
    poses = np.empty((src.n_steps, 3))
    step_ms = np.empty(src.n_steps)
    steps = src.steps()
    if progress:
        from tqdm import tqdm

        steps = tqdm(steps, total=src.n_steps, desc=f"{method}", unit="step", leave=False)
    clock = time.perf_counter
    start, cpu_start = clock(), time.process_time()
    uncertainty = getattr(backend, "covariance", None)
    covs = np.full((src.n_steps, 3, 3), np.nan) if uncertainty is not None else None
    for step in steps:
        t0 = clock()
        pose = backend.step(step)
        step_ms[step.index] = (clock() - t0) * 1e3
        poses[step.index] = pose
        if covs is not None:
            covs[step.index] = uncertainty()
    finish = getattr(backend, "smoothed", None)
    t0 = clock()
    smoothed = finish() if finish is not None else None
    smoothing_s = clock() - t0
    total_s = clock() - start
    cpu_s = time.process_time() - cpu_start  # this process's CPU: the steps and the smoothing
    grid = backend.map() if hasattr(backend, "map") else None
    diagnostics = backend.diagnostics() if hasattr(backend, "diagnostics") else {}

    def score(est):
        ref = (src.t, src.ground_truth) if src.ground_truth is not None else None
        inp = (src.t, src.input_poses) if src.ground_truth is not None else None
        return metrics.evaluate(
            src.t,
            est,
            reference=ref,
            odometry=inp,
            relations=src.relations,
            zeta_curve_s=ZETA_CURVE_S,
        )

    timing = {
        "ms_per_step_median": float(np.median(step_ms)),
        "ms_per_step_p95": float(np.percentile(step_ms, 95)),
        "ms_per_step_mean": float(np.mean(step_ms)),
        "smoothing_s": smoothing_s,
        "total_s": total_s,
        "cpu_s": cpu_s,
    }
    online = score(poses)
    if covs is not None and src.ground_truth is not None:
        online.update(metrics.consistency(poses, well_conditioned(covs), src.ground_truth))
    return RunResult(
        method=method,
        log=src.name,
        seed=int(seed),
        noise_level=src.context.noise_level,
        settings=effective,
        t=src.t,
        poses=poses,
        metrics=online,
        timing=timing,
        peak_rss_mb=peak_rss_mb(),
        versions={**versions(), "method_code": method_fingerprint(method)},
        poses_smoothed=None if smoothed is None else np.asarray(smoothed, float),
        metrics_smoothed=None if smoothed is None else score(np.asarray(smoothed, float)),
        ground_truth=src.ground_truth,
        odometry=src.input_poses,
        map=grid,
        diagnostics=diagnostics,
        odometry_model=None if src.odometry_model is None else src.odometry_model.to_dict(),
        step_times_ms=step_ms,
        covariances=covs,
    )
