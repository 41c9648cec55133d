"""A sweep's folder: the store of finished runs, the spec it was made with, its lock, the
summary function, and which stored runs other code made (the package doc)."""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
from collections.abc import Callable, Iterable
from pathlib import Path

from tslam.errors import FormatError, TslamError, UsageError
from tslam.sweep.spec import LOCK_FILE, SPEC_FILE, STORE_FILE, RunTask, SweepSpec

log = logging.getLogger(__name__)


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


def prepare_folder(out: Path, spec: SweepSpec) -> None:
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


def task_record(task: RunTask) -> dict:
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


@contextlib.contextmanager
def locked(out: Path):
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
