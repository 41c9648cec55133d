"""CARMEN laser logs (``.clf`` / ``.log``): odometry and laser scans, plain, gzip, bzip2 or xz.

A CARMEN log is text, one message a line: ``NAME fields... ipc_timestamp ipc_hostname
logger_timestamp``. The reader parses these messages and skips (but counts) every other
type, ``#`` comments and blank lines:

- ``ODOM x y theta tv rv accel``: the base's odometry pose (metres, radians; the odometry
  frame) and its velocities (m/s, rad/s, m/s^2).
- ``FLASER num_readings r_1 .. r_n x y theta odom_x odom_y odom_theta`` (and ``RLASER``, the
  rear laser, when asked for): the old laser format. ``x y theta`` is the laser's pose and
  ``odom_x odom_y odom_theta`` the robot's odometry pose when the scan was taken. It carries
  no beam geometry; we use CARMEN's own guess (``carmen_string_to_robot_laser_message_orig``
  in CARMEN's ``readlog.c``): the first beam at -pi/2 (the robot's right), an increment of
  1 degree for 180 or 181 readings, 0.5 degree for 360 or 361, 0.25 degree for 400 or 401,
  and pi / (n - 1) for any other n. So 180 readings span -90 .. +89 degrees. (GMapping's
  CARMEN reader lays 180 beams out differently, at -90 .. -1 and +1 .. +90 degrees; we
  follow CARMEN.) FLASER has no maximum range either: ``flaser_max_range`` (default 80 m,
  CARMEN's value) stands in for it.
- ``ROBOTLASER1 laser_type start_angle field_of_view angular_resolution maximum_range accuracy
  remission_mode num_readings r_1 .. r_n num_remissions m_1 .. m_k laser_x laser_y
  laser_theta robot_x robot_y robot_theta tv rv forward_safety_dist side_safety_dist
  turn_axis`` (and ``ROBOTLASER2`` when asked for): the new format, with its own geometry;
  beam ``i`` points at ``start_angle + i * angular_resolution`` in the laser frame.

Every line must have exactly the fields its type needs, followed by the three trailing
fields; every numeric field must be a finite number. Anything else raises
:class:`tslam.errors.FormatError` with the file, the 1-based line number and the field.

**Timestamps.** A scan's time ``t`` is its ``ipc_timestamp`` (seconds since the epoch), the
first of the three trailing fields: the Freiburg reference relations of the Intel log are keyed
by it (every relation timestamp equals the ``ipc_timestamp`` of a FLASER line, to the last
printed digit). ``logger_timestamp`` (seconds since the logger started) is kept as
``t_logger``. Timestamps are message arrival times and may go backwards; ``order="file"``
(the default) keeps the file's order, which is the true order for the Intel log (docs/definitions.md, section 9), and
``order="time"`` sorts scans and odometry by ``t`` (a stable sort, so ties keep file order).
Either way ``meta`` records the policy and how many timestamps went backwards in file order.

**Ranges.** Metres, float64, shape ``(N, B)`` where ``B`` is the largest beam count in the log;
a scan with fewer beams is padded with NaN after its last beam (``n_beams`` holds the true
count). A reading ``>= max_range`` of its scan is a no-return (the Intel log writes 81.83 m for
these); :meth:`CarmenLog.returns` gives the mask of real returns.
"""

from __future__ import annotations

import bz2
import gzip
import logging
import lzma
import math
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tslam.errors import MAX_MAGNITUDE, FormatError, UsageError

log = logging.getLogger(__name__)

__all__ = [
    "CarmenLog",
    "CarmenOdometry",
    "LASER_MESSAGES",
    "ORDERS",
    "flaser_angle_increment",
    "read_carmen",
]

#: Laser message types the reader can parse. ``R*`` / ``*2`` are the rear laser.
LASER_MESSAGES = ("FLASER", "RLASER", "ROBOTLASER1", "ROBOTLASER2")
ORDERS = ("file", "time")
#: CARMEN's maximum range for old-format (FLASER) scans, metres.
FLASER_MAX_RANGE = 80.0

_N_TRAILING = 3  # ipc_timestamp ipc_hostname logger_timestamp
_BYTES_PER_TEXT_BYTE = 10  # memory of the parsed log per byte of its text, about
_ODOM_FIELDS = ("x", "y", "theta", "tv", "rv", "accel")
_POSE_FIELDS = ("x", "y", "theta", "odom_x", "odom_y", "odom_theta")
_RL_HEADER = (
    "laser_type",
    "start_angle",
    "field_of_view",
    "angular_resolution",
    "maximum_range",
    "accuracy",
    "remission_mode",
)
_RL_TAIL = (
    "laser_x",
    "laser_y",
    "laser_theta",
    "robot_x",
    "robot_y",
    "robot_theta",
    "tv",
    "rv",
    "forward_safety_dist",
    "side_safety_dist",
    "turn_axis",
)
_TRAILING = ("ipc_timestamp", "ipc_hostname", "logger_timestamp")


@dataclass
class CarmenOdometry:
    """The ``ODOM`` messages of a log, ``M`` of them, in the log's order policy.

    ``t`` (M,) ipc timestamps, s; ``t_logger`` (M,) logger timestamps, s; ``pose`` (M, 3)
    odometry poses ``(x, y, theta)`` in the odometry frame, m and rad; ``tv`` (M,) m/s,
    ``rv`` (M,) rad/s, ``accel`` (M,) m/s^2; ``line`` (M,) 1-based line numbers in the file.
    """

    t: np.ndarray
    t_logger: np.ndarray
    pose: np.ndarray
    tv: np.ndarray
    rv: np.ndarray
    accel: np.ndarray
    line: np.ndarray

    def __len__(self) -> int:
        return len(self.t)


@dataclass
class CarmenLog:
    """The laser scans of a CARMEN log, ``N`` of them, and its odometry.

    Per scan (first axis ``N``, in the order given by ``meta["order"]``):

    ==================  =======  =======  ===============================================
    field               shape    dtype    meaning
    ==================  =======  =======  ===============================================
    ``t``               (N,)     float64  the scan's ipc timestamp, s (relations use it)
    ``t_logger``        (N,)     float64  the logger's timestamp, s since logging began
    ``odom_pose``       (N, 3)   float64  robot odometry pose at the scan (odometry frame)
    ``laser_pose``      (N, 3)   float64  laser pose at the scan (odometry frame)
    ``ranges``          (N, B)   float64  readings, m; NaN after a scan's last beam
    ``n_beams``         (N,)     int64    readings in each scan
    ``angle_min``       (N,)     float64  angle of beam 0 in the laser frame, rad
    ``angle_increment`` (N,)     float64  angle between beams, rad (counter-clockwise)
    ``max_range``       (N,)     float64  readings >= this are no-returns, m
    ``message``         (N,)     str      the message type (``FLASER``, ``ROBOTLASER1``..)
    ``line``            (N,)     int64    1-based line number in the file
    ==================  =======  =======  ===============================================

    ``odom`` holds the ``ODOM`` messages. ``meta`` holds ``path``, ``order``, ``counts`` (lines
    per message type, ``#`` for comments, ``""`` for blank lines), ``laser_messages`` (the
    types read as scans), ``n_backward_scans`` and ``n_backward_odom`` (timestamps smaller
    than the one before, in file order), ``max_backward_s`` (largest such step over scans and
    odometry), ``flaser_max_range`` and ``params`` (``PARAM`` name -> value text).
    """

    t: np.ndarray
    t_logger: np.ndarray
    odom_pose: np.ndarray
    laser_pose: np.ndarray
    ranges: np.ndarray
    n_beams: np.ndarray
    angle_min: np.ndarray
    angle_increment: np.ndarray
    max_range: np.ndarray
    message: np.ndarray
    line: np.ndarray
    odom: CarmenOdometry
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t)

    def beam_angles(self) -> np.ndarray:
        """Beam angles in the laser frame, rad, shape (N, B); NaN after a scan's last beam."""
        i = np.arange(self.ranges.shape[1])
        angles = self.angle_min[:, None] + i[None, :] * self.angle_increment[:, None]
        return np.where(i[None, :] < self.n_beams[:, None], angles, np.nan)

    def returns(self) -> np.ndarray:
        """(N, B) bool: the beam exists, is positive and is shorter than its scan's max range."""
        with np.errstate(invalid="ignore"):
            return (self.ranges > 0.0) & (self.ranges < self.max_range[:, None])


def flaser_angle_increment(n_readings: int) -> float:
    """CARMEN's guessed angle between beams of an old-format scan of ``n_readings``, rad."""
    if n_readings in (180, 181):
        return math.pi / 180.0
    if n_readings in (360, 361):
        return math.pi / 360.0
    if n_readings in (400, 401):
        return math.pi / 720.0
    return math.pi / (n_readings - 1) if n_readings > 1 else 0.0


def _read_text(path: Path) -> str:
    """The decompressed text of a log; the compression is told by the magic bytes."""
    try:
        with open(path, "rb") as f:
            head = f.read(6)
    except OSError as e:
        raise FormatError(path, f"cannot read: {e.strerror or e}") from e
    if head[:2] == b"\x1f\x8b":
        opener, kind = gzip.open, "gzip"
    elif head[:3] == b"BZh":
        opener, kind = bz2.open, "bzip2"
    elif head == b"\xfd7zXZ\x00":
        opener, kind = lzma.open, "xz"
    else:
        opener, kind = open, None
    from tslam import limits

    # the parsed log holds about 10 bytes per byte of text (a float object per number); read
    # no more text than the memory cap allows
    most = int(limits.memory_cap_bytes() / _BYTES_PER_TEXT_BYTE)
    try:
        with opener(path, "rb") as f:
            data = f.read(most + 1)
        if len(data) > most:
            limits.check_memory(
                (most + 1) * _BYTES_PER_TEXT_BYTE,
                f"reading {path}",
                {f"more than {most:,} bytes of text, parsed": (most + 1) * _BYTES_PER_TEXT_BYTE},
            )
    except EOFError as e:
        raise FormatError(path, f"truncated {kind} file: {e}") from e
    except (OSError, lzma.LZMAError, zlib.error, ValueError) as e:
        what = f"corrupt {kind} file" if kind else "cannot read"
        raise FormatError(path, f"{what}: {e}") from e
    # latin-1 maps every byte, so a stray byte shows up as a bad field with its line number.
    return data.decode("latin-1")


class _Parser:
    """Turns the lines of one log into arrays; raises FormatError at the first bad line."""

    def __init__(self, path: Path, laser_messages, flaser_max_range: float, ends_in_newline):
        self.path = path
        self.laser_messages = frozenset(laser_messages)
        self.flaser_max_range = float(flaser_max_range)
        self.ends_in_newline = ends_in_newline
        self.n_lines = 0
        self.counts: dict[str, int] = {}
        self.params: dict[str, str] = {}
        # Scans: numbers (t, t_logger, laser pose 3, odom pose 3, angle_min, inc, max_range).
        self.scan_numbers: list[list[float]] = []
        self.scan_ranges: list[list[float]] = []
        self.scan_message: list[str] = []
        self.scan_line: list[int] = []
        # Odometry: (t, t_logger, x, y, theta, tv, rv, accel).
        self.odom_numbers: list[list[float]] = []
        self.odom_line: list[int] = []

    def fail(self, lineno: int, message: str):
        if lineno == self.n_lines and not self.ends_in_newline:
            message += " (the file ends without a newline: truncated?)"
        raise FormatError(self.path, message, line=lineno)

    def numbers(self, fields, names, lineno: int, offset: int) -> list[float]:
        """``fields`` as finite floats; ``names(i)`` names field ``offset + i``.

        Field numbers count from 1 after the message name. A sum of magnitudes below
        :data:`~tslam.errors.MAX_MAGNITUDE` proves every value finite and in range, which keeps
        the common case to one pass.
        """
        try:
            values = list(map(float, fields))
            if sum(map(abs, values)) < MAX_MAGNITUDE:
                return values
        except ValueError:
            pass
        for i, s in enumerate(fields):
            try:
                v = float(s)
            except ValueError:
                v = None
            if v is None or not abs(v) < MAX_MAGNITUDE:
                if v is None:
                    kind = "not a number"
                elif not math.isfinite(v):
                    kind = "not a finite number"
                else:
                    kind = f"{MAX_MAGNITUDE:g} or more in magnitude"
                self.fail(lineno, f"field {offset + i} ({names(i)}): {s!r} is {kind}")
        return values  # all in range; only their sum was not

    def count(self, fields, lineno: int, name: str, n_needed: int, detail: str = ""):
        if len(fields) - 1 != n_needed:
            self.fail(
                lineno,
                f"{name}{detail} needs {n_needed} fields after its name, found {len(fields) - 1}",
            )

    def integer(self, fields, index: int, lineno: int, name: str, what: str) -> int:
        if index >= len(fields):
            self.fail(lineno, f"{name} ends before field {index} ({what})")
        try:
            n = int(fields[index])
        except ValueError:
            n = -1
        if n < 0:
            self.fail(
                lineno, f"field {index} ({what}): {fields[index]!r} is not a non-negative integer"
            )
        return n

    def trailing(self, fields, lineno: int, first: int) -> tuple[float, float]:
        """The ipc and logger timestamps of the trailing fields starting at ``first``."""
        (t,) = self.numbers([fields[first]], lambda i: _TRAILING[0], lineno, first)
        (t_logger,) = self.numbers([fields[first + 2]], lambda i: _TRAILING[2], lineno, first + 2)
        return t, t_logger

    def odom(self, fields, lineno: int):
        self.count(fields, lineno, "ODOM", len(_ODOM_FIELDS) + _N_TRAILING)
        values = self.numbers(fields[1:7], lambda i: _ODOM_FIELDS[i], lineno, 1)
        t, t_logger = self.trailing(fields, lineno, 7)
        self.odom_numbers.append([t, t_logger, *values])
        self.odom_line.append(lineno)

    def flaser(self, fields, lineno: int, name: str):
        n = self.integer(fields, 1, lineno, name, "num_readings")
        self.count(fields, lineno, name, 1 + n + 6 + _N_TRAILING, f" with num_readings={n}")
        ranges = self.numbers(fields[2 : 2 + n], lambda i: f"range {i + 1}", lineno, 2)
        poses = self.numbers(fields[2 + n : 8 + n], lambda i: _POSE_FIELDS[i], lineno, 2 + n)
        t, t_logger = self.trailing(fields, lineno, 8 + n)
        self.scan_numbers.append(
            [t, t_logger, *poses, -math.pi / 2, flaser_angle_increment(n), self.flaser_max_range]
        )
        self.scan_ranges.append(ranges)
        self.scan_message.append(name)
        self.scan_line.append(lineno)

    def robotlaser(self, fields, lineno: int, name: str):
        if len(fields) < 9:
            self.fail(lineno, f"{name} ends after {len(fields) - 1} fields, before num_readings")
        header = self.numbers(fields[1:8], lambda i: _RL_HEADER[i], lineno, 1)
        n = self.integer(fields, 8, lineno, name, "num_readings")
        k = self.integer(fields, 9 + n, lineno, name, "num_remissions")
        n_needed = 7 + 1 + n + 1 + k + len(_RL_TAIL) + _N_TRAILING
        self.count(fields, lineno, name, n_needed, f" with num_readings={n}, num_remissions={k}")
        ranges = self.numbers(fields[9 : 9 + n], lambda i: f"range {i + 1}", lineno, 9)
        self.numbers(fields[10 + n : 10 + n + k], lambda i: f"remission {i + 1}", lineno, 10 + n)
        first = 10 + n + k
        tail = self.numbers(
            fields[first : first + len(_RL_TAIL)], lambda i: _RL_TAIL[i], lineno, first
        )
        t, t_logger = self.trailing(fields, lineno, first + len(_RL_TAIL))
        _, start_angle, _, resolution, max_range, _, _ = header
        if max_range <= 0:
            self.fail(lineno, f"field 5 (maximum_range): {fields[5]!r} is not positive")
        self.scan_numbers.append([t, t_logger, *tail[:6], start_angle, resolution, max_range])
        self.scan_ranges.append(ranges)
        self.scan_message.append(name)
        self.scan_line.append(lineno)

    def param(self, fields):
        if len(fields) >= 2:
            self.params[fields[1]] = " ".join(fields[2 : max(2, len(fields) - 2)])

    def parse(self, lines):
        self.n_lines = len(lines)
        for lineno, text in enumerate(lines, start=1):
            fields = text.split()
            if not fields:
                name = ""
            elif fields[0].startswith("#"):
                name = "#"
            else:
                name = fields[0]
                if name == "ODOM":
                    self.odom(fields, lineno)
                elif name in self.laser_messages:
                    if name.startswith("ROBOTLASER"):
                        self.robotlaser(fields, lineno, name)
                    else:
                        self.flaser(fields, lineno, name)
                elif name == "PARAM":
                    self.param(fields)
            self.counts[name] = self.counts.get(name, 0) + 1


def _n_backward(t: np.ndarray) -> tuple[int, float]:
    """How many timestamps are smaller than the one before, and the largest such step, s."""
    if len(t) < 2:
        return 0, 0.0
    step = np.diff(t)
    back = step < 0
    return int(back.sum()), float(-step[back].min()) if back.any() else 0.0


def read_carmen(
    path,
    order: str = "file",
    laser_messages=("FLASER", "ROBOTLASER1"),
    flaser_max_range: float = FLASER_MAX_RANGE,
) -> CarmenLog:
    """Read a CARMEN log (plain, ``.gz``, ``.bz2`` or ``.xz``, told by its magic bytes).

    ``order``: ``"file"`` keeps the file's order (default; the true order for the Intel log,
    whose timestamps are arrival times), ``"time"`` sorts scans and odometry by timestamp with
    a stable sort. ``laser_messages``: the message types read as scans (default the front
    laser, ``FLASER`` and ``ROBOTLASER1``; add ``RLASER``/``ROBOTLASER2`` for the rear one).
    ``flaser_max_range``: the maximum range, m, given to FLASER/RLASER scans, which carry none.

    Raises :class:`FormatError` (file and 1-based line) on a malformed line, a non-number or
    non-finite number in a numeric field, or a truncated or corrupt compressed file.
    """
    path = Path(path)
    if order not in ORDERS:
        raise UsageError(f"unknown order {order!r} (choose from {', '.join(ORDERS)})")
    unknown = set(laser_messages) - set(LASER_MESSAGES)
    if unknown:
        raise UsageError(
            f"unknown laser message types {sorted(unknown)} (known: {', '.join(LASER_MESSAGES)})"
        )
    if not (flaser_max_range > 0):
        raise UsageError(f"flaser_max_range must be positive, got {flaser_max_range}")

    text = _read_text(path)
    lines = text.split("\n")
    ends_in_newline = lines[-1] == ""
    if ends_in_newline:
        lines.pop()
    parser = _Parser(path, laser_messages, flaser_max_range, ends_in_newline)
    parser.parse(lines)

    n_scans = len(parser.scan_numbers)
    numbers = np.array(parser.scan_numbers, dtype=np.float64).reshape(n_scans, 11)
    n_beams = np.array([len(r) for r in parser.scan_ranges], dtype=np.int64)
    width = int(n_beams.max()) if n_scans else 0
    if n_scans and np.all(n_beams == width):
        ranges = np.array(parser.scan_ranges, dtype=np.float64).reshape(n_scans, width)
    else:
        ranges = np.full((n_scans, width), np.nan)
        for i, r in enumerate(parser.scan_ranges):
            ranges[i, : len(r)] = r
    odom_numbers = np.array(parser.odom_numbers, dtype=np.float64).reshape(-1, 8)
    scan_line = np.array(parser.scan_line, dtype=np.int64)
    odom_line = np.array(parser.odom_line, dtype=np.int64)
    message = np.array(parser.scan_message, dtype="<U11")

    n_back_scans, max_back_scans = _n_backward(numbers[:, 0])
    n_back_odom, max_back_odom = _n_backward(odom_numbers[:, 0])
    if n_back_scans or n_back_odom:
        log.info(
            "%s: %d scan and %d odometry timestamps go backwards in file order (order=%s)",
            path,
            n_back_scans,
            n_back_odom,
            order,
        )
    present = sorted({m for m in parser.scan_message})
    if "FLASER" in present and "ROBOTLASER1" in present:
        log.warning("%s holds both FLASER and ROBOTLASER1 scans; both are read", path)

    if order == "time":
        scan_order = np.argsort(numbers[:, 0], kind="stable")
        odom_order = np.argsort(odom_numbers[:, 0], kind="stable")
        numbers, ranges, n_beams = numbers[scan_order], ranges[scan_order], n_beams[scan_order]
        scan_line, message = scan_line[scan_order], message[scan_order]
        odom_numbers, odom_line = odom_numbers[odom_order], odom_line[odom_order]

    odom = CarmenOdometry(
        t=odom_numbers[:, 0].copy(),
        t_logger=odom_numbers[:, 1].copy(),
        pose=odom_numbers[:, 2:5].copy(),
        tv=odom_numbers[:, 5].copy(),
        rv=odom_numbers[:, 6].copy(),
        accel=odom_numbers[:, 7].copy(),
        line=odom_line,
    )
    meta = {
        "path": str(path),
        "order": order,
        "counts": dict(parser.counts),
        "laser_messages": list(laser_messages),
        "n_lines": parser.n_lines,
        "n_scans": n_scans,
        "n_odom": len(odom),
        "n_backward_scans": n_back_scans,
        "n_backward_odom": n_back_odom,
        "max_backward_s": max(max_back_scans, max_back_odom),
        "flaser_max_range": float(flaser_max_range),
        "params": dict(parser.params),
    }
    return CarmenLog(
        t=numbers[:, 0].copy(),
        t_logger=numbers[:, 1].copy(),
        laser_pose=numbers[:, 2:5].copy(),
        odom_pose=numbers[:, 5:8].copy(),
        ranges=ranges,
        n_beams=n_beams,
        angle_min=numbers[:, 8].copy(),
        angle_increment=numbers[:, 9].copy(),
        max_range=numbers[:, 10].copy(),
        message=message,
        line=scan_line,
        odom=odom,
        meta=meta,
    )
