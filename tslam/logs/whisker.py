"""The whisker log: one file per run of a whiskered robot, format ``tslam-whisker-log`` v1.

A log is a NumPy ``.npz`` archive (a zip of ``.npy`` arrays) holding the arrays below and one
UTF-8 JSON document, ``meta``, that carries the format name and version, the whisker array's
geometry (so the log describes its own robot) and free-form provenance (simulator settings,
seed, arena). ``N`` is the number of whisks, ``W`` the number of whiskers, ``S = 10`` the swept
tip points per whisker. Frames: world poses follow ``tslam.geometry``; points are in the head
frame of the whisk (x forward, y left; metres), the head being still during a whisk.

=================  ============  =======  =============================================
array              shape         dtype    meaning
=================  ============  =======  =============================================
``t``              (N,)          float64  time of the whisk's end, seconds, increasing
``pose_gt``        (N, 3)        float64  ground-truth pose at the whisk (optional)
``odom_raw``       (N, 3)        float64  raw odometry increment from whisk n-1 to n, in
                                          the head frame of whisk n-1; row 0 is zero
``contact``        (N, W)        bool     the whisker touched something in this whisk
``contact_est``    (N, W, 2)     float64  estimated contact (the whisker tip at contact);
                                          NaN where there is no contact
``contact_true``   (N, W, 2)     float64  true contact point (optional); NaN likewise
``sweep_tips``     (N, W, S, 2)  float64  tip positions swept during the whisk, ending at
                                          the contact where there is one
``deflection``     (N, W)        float64  deflection magnitude at contact (0 if none),
                                          radians of shaft bend
=================  ============  =======  =============================================

``load`` checks every shape, dtype, NaN rule and that time increases, and rejects a malformed
or truncated file with a :class:`tslam.errors.FormatError` naming the file, the array and the
first offending index.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tslam.errors import MAX_MAGNITUDE, FormatError
from tslam.robot.array import WhiskerArray

FORMAT_NAME = "tslam-whisker-log"
FORMAT_VERSION = 1
N_SWEEP_POINTS = 10

_REQUIRED = ("t", "odom_raw", "contact", "contact_est", "sweep_tips", "deflection")
_OPTIONAL = ("pose_gt", "contact_true")


@dataclass
class WhiskerLog:
    """A whisker log in memory. See the module docstring for shapes and frames."""

    t: np.ndarray
    odom_raw: np.ndarray
    contact: np.ndarray
    contact_est: np.ndarray
    sweep_tips: np.ndarray
    deflection: np.ndarray
    array: WhiskerArray
    pose_gt: np.ndarray | None = None
    contact_true: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        validate(self, "<memory>")

    @property
    def n_whisks(self) -> int:
        return len(self.t)

    @property
    def n_whiskers(self) -> int:
        return self.array.n_whiskers

    @property
    def has_ground_truth(self) -> bool:
        return self.pose_gt is not None

    def slice(self, stop: int) -> WhiskerLog:
        """The first ``stop`` whisks as a log of their own."""
        opt = {
            k: (None if getattr(self, k) is None else getattr(self, k)[:stop]) for k in _OPTIONAL
        }
        return WhiskerLog(
            **{k: getattr(self, k)[:stop] for k in _REQUIRED},
            **opt,
            array=self.array,
            meta=dict(self.meta),
        )


def _fail(path, message):
    raise FormatError(path, message)


def _first_bad(mask: np.ndarray) -> str:
    idx = np.argwhere(mask)[0]
    return "[" + ", ".join(str(int(i)) for i in idx) + "]"


def validate(log: WhiskerLog, path) -> None:
    """Check shapes, dtypes, NaNs and monotonic time; raise FormatError on the first problem."""
    n = len(np.asarray(log.t))
    w = log.array.n_whiskers
    s = N_SWEEP_POINTS
    spec = {
        "t": ((n,), np.floating),
        "odom_raw": ((n, 3), np.floating),
        "contact": ((n, w), np.bool_),
        "contact_est": ((n, w, 2), np.floating),
        "sweep_tips": ((n, w, s, 2), np.floating),
        "deflection": ((n, w), np.floating),
        "pose_gt": ((n, 3), np.floating),
        "contact_true": ((n, w, 2), np.floating),
    }
    for name, (shape, kind) in spec.items():
        value = getattr(log, name)
        if value is None:
            if name in _REQUIRED:
                _fail(path, f"array '{name}' is missing")
            continue
        value = np.asarray(value)
        if value.shape != shape:
            _fail(
                path,
                f"array '{name}' has shape {value.shape}, expected {shape} "
                f"(N={n} whisks, W={w} whiskers)",
            )
        if not np.issubdtype(value.dtype, kind):
            _fail(path, f"array '{name}' has dtype {value.dtype}, expected {np.dtype(kind).name}")
        setattr(log, name, value)
    if n == 0:
        _fail(path, "the log has no whisks")
    for name in ("t", "odom_raw", "sweep_tips", "deflection", "pose_gt"):
        value = getattr(log, name)
        if value is not None and not np.all(np.isfinite(value)):
            _fail(
                path, f"array '{name}' has a non-finite value at {_first_bad(~np.isfinite(value))}"
            )
    for name in (
        "t",
        "odom_raw",
        "sweep_tips",
        "deflection",
        "pose_gt",
        "contact_est",
        "contact_true",
    ):
        value = getattr(log, name)
        if value is None:
            continue
        with np.errstate(invalid="ignore"):
            huge = np.abs(value) >= MAX_MAGNITUDE
        if np.any(huge):
            _fail(path, f"array '{name}' has a value of 1e154 or more at {_first_bad(huge)}")
    dt = np.diff(log.t)
    if np.any(dt <= 0):
        i = int(np.argmax(dt <= 0)) + 1
        _fail(path, f"time does not increase at whisk {i} (t={log.t[i - 1]!r} then {log.t[i]!r})")
    for name in ("contact_est", "contact_true"):
        value = getattr(log, name)
        if value is None:
            continue
        finite = np.isfinite(value).all(-1)
        bad = finite != log.contact
        if np.any(bad):
            _fail(
                path,
                f"array '{name}' must be finite exactly where 'contact' is true; "
                f"first mismatch at [whisk, whisker] {_first_bad(bad)}",
            )
    if np.any(log.deflection < 0):
        _fail(path, f"array 'deflection' is negative at {_first_bad(log.deflection < 0)}")


def save(log: WhiskerLog, path: str | Path) -> Path:
    """Write a log; the bytes depend only on its contents (no timestamps in the archive)."""
    path = Path(path)
    validate(log, path)
    meta = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "array": log.array.to_dict(),
        **{k: v for k, v in log.meta.items() if k not in ("format", "version", "array")},
    }
    arrays = {
        k: np.ascontiguousarray(getattr(log, k))
        for k in _REQUIRED + _OPTIONAL
        if getattr(log, k) is not None
    }
    arrays["meta"] = np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    # ZipInfo with a fixed date keeps the file byte-identical for identical contents.
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for key in sorted(arrays):
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            with zf.open(info, "w") as fh:
                np.lib.format.write_array(fh, arrays[key], allow_pickle=False)
    tmp.replace(path)
    return path


def _read_member(fh, file_size: int, path, key: str) -> np.ndarray:
    """One ``.npy`` member, its header checked against the member's size before any array is
    allocated (a header may declare any shape)."""
    fmt = np.lib.format
    try:
        version = fmt.read_magic(fh)
        if version == (1, 0):
            shape, fortran, dtype = fmt.read_array_header_1_0(fh)
        elif version in ((2, 0), (3, 0)):
            shape, fortran, dtype = fmt.read_array_header_2_0(fh)
        else:
            raise ValueError(f"unknown .npy version {version}")
    except Exception as exc:  # noqa: BLE001 (numpy parses the header as Python literals)
        _fail(path, f"array '{key}' cannot be read: its header is malformed ({exc})")
    if not all(isinstance(n, int) and n >= 0 for n in shape):
        _fail(path, f"array '{key}' has a malformed shape {shape!r}")
    if dtype.hasobject:
        _fail(path, f"array '{key}' holds Python objects, which a whisker log never does")
    n_items = 1
    for extent in shape:
        n_items *= int(extent)
    declared = n_items * dtype.itemsize
    held = file_size - fh.tell()
    if declared != held:
        _fail(
            path,
            f"array '{key}' declares shape {shape} of {dtype} ({declared:,} bytes) but holds "
            f"{held:,} bytes",
        )
    buffer = fh.read(held)
    order = "F" if fortran else "C"
    return np.frombuffer(buffer, dtype=dtype).reshape(shape, order=order).copy()


def load(path: str | Path) -> WhiskerLog:
    """Read and validate a log; any problem raises FormatError naming the file and the place."""
    path = Path(path)
    if not path.exists():
        raise FormatError(path, "no such file")
    try:
        with zipfile.ZipFile(path) as zf:
            bad = zf.testzip()
            if bad is not None:
                _fail(path, f"member '{bad}' is corrupt (CRC mismatch)")
            names = {n[:-4]: n for n in zf.namelist() if n.endswith(".npy")}
            if "meta" not in names:
                _fail(path, "not a tslam whisker log: the 'meta' document is missing")
            from tslam import limits

            sizes = sum(zf.getinfo(member).file_size for member in names.values())
            limits.check_memory(sizes, f"reading {path}", {"its arrays": sizes})
            data = {}
            for key, member in names.items():
                with zf.open(member) as fh:
                    data[key] = _read_member(fh, zf.getinfo(member).file_size, path, key)
    except zipfile.BadZipFile:
        _fail(path, "not a whisker log, or truncated (not a readable .npz archive)")
    except (EOFError, OSError) as exc:
        _fail(path, f"truncated or unreadable: {exc}")
    try:
        meta = json.loads(data.pop("meta").tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        _fail(path, f"the 'meta' document is not valid JSON ({exc})")
    if not isinstance(meta, dict):
        _fail(path, f"the 'meta' document is a JSON {type(meta).__name__}, not an object")
    if meta.get("format") != FORMAT_NAME:
        _fail(path, f"meta.format is {meta.get('format')!r}, expected {FORMAT_NAME!r}")
    if meta.get("version") != FORMAT_VERSION:
        _fail(
            path,
            f"meta.version is {meta.get('version')!r}; this tslam reads version {FORMAT_VERSION}",
        )
    if "array" not in meta:
        _fail(path, "meta.array (the whisker array's geometry) is missing")
    array = WhiskerArray.from_dict(meta.pop("array"), f"{path}: meta.array")
    meta.pop("format")
    meta.pop("version")
    unknown = set(data) - set(_REQUIRED) - set(_OPTIONAL)
    if unknown:
        _fail(path, f"unknown arrays {sorted(unknown)}")
    for key in _REQUIRED:
        if key not in data:
            _fail(path, f"array '{key}' is missing")
    log = WhiskerLog.__new__(WhiskerLog)
    for key in _REQUIRED + _OPTIONAL:
        setattr(log, key, data.get(key))
    log.array, log.meta = array, meta
    validate(log, path)
    return log
