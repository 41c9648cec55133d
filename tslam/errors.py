"""The one exception type of the library; the CLI turns it into a one-line error.

:func:`doing` names what the code is doing (``"reading x.g2o"``) on any exception that passes
through it, and :func:`describe` turns an exception, ours or a foreseeable foreign one (the OS,
numpy, GTSAM, JSON, YAML, a decoder), into one line.
"""

from __future__ import annotations

import contextlib
import math


class TslamError(Exception):
    """A problem the user can act on: bad input, a malformed file, an unknown setting."""


class FormatError(TslamError):
    """A file that cannot be read: names the file, the place in it and what is wrong."""

    def __init__(self, path, message: str, line: int | None = None):
        self.path = str(path)
        self.line = line
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {message}")


class UsageError(TslamError):
    """A request that cannot be understood: an unknown method, setting, dataset or argument."""


#: The largest magnitude a number read from a file may have: its square still fits in a float
#: (1e154 ** 2 overflows), so distances and squared errors stay finite.
MAX_MAGNITUDE = 1e154

_DOING = "_tslam_doing"


@contextlib.contextmanager
def doing(activity: str):
    """Mark any exception raised inside with ``activity`` (the innermost mark wins), so that
    the one-line error says what was being done: ``reading x.g2o: ...``."""
    try:
        yield
    except Exception as exc:
        if getattr(exc, _DOING, None) is None:
            try:
                setattr(exc, _DOING, activity)
            except AttributeError:  # an exception type without a __dict__
                pass
        raise


def activity_of(exc: BaseException) -> str | None:
    """What :func:`doing` recorded on ``exc``, or None."""
    return getattr(exc, _DOING, None)


def check_number(value, what: str) -> float:
    """``value`` as a float if it is a finite number (not a bool) under :data:`MAX_MAGNITUDE`
    in magnitude; else :class:`UsageError` naming ``what``."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise UsageError(f"{what}: {value!r} is not a number")
    try:
        number = float(value)
    except OverflowError:
        number = math.inf
    if not math.isfinite(number) or abs(number) >= MAX_MAGNITUDE:
        raise UsageError(f"{what}: {value!r} is not a finite number below {MAX_MAGNITUDE:g}")
    return number


def line_of(data: bytes, position: int) -> int:
    """The 1-based line number of byte ``position`` in ``data``."""
    return data.count(b"\n", 0, position) + 1


def decode_utf8(data: bytes, path) -> str:
    """``data`` as UTF-8 text; a byte that is not UTF-8 is a :class:`FormatError` naming its line."""
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = line_of(data, exc.start)
        byte = data[exc.start : exc.start + 1].hex()
        raise FormatError(path, f"not UTF-8 text (byte 0x{byte})", line=line) from None


def read_text(path, what: str = "file") -> str:
    """The UTF-8 text of the file at ``path``; an unreadable file (missing, a directory, no
    permission) or a byte that is not UTF-8 is a :class:`FormatError` naming it (and the line)."""
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except OSError as exc:
        raise FormatError(path, f"cannot read the {what}: {exc.strerror or exc}") from None
    return decode_utf8(data, path)


def _first_line(text: str) -> str:
    lines = [line.strip() for line in str(text).splitlines() if line.strip()]
    return lines[0] if lines else ""


def describe(exc: BaseException) -> str:
    """One line for ``exc``: what was being done (:func:`doing`), then what went wrong, in the
    words of the input rather than of the library that failed."""
    what = _explain(exc)
    activity = activity_of(exc)
    return f"{activity}: {what}" if activity and not isinstance(exc, TslamError) else what


def _explain(exc: BaseException) -> str:
    if isinstance(exc, TslamError):
        return _first_line(exc) or type(exc).__name__
    if isinstance(exc, MemoryError):
        return "out of memory (lower the sizes asked for, or see TSLAM_MEMORY_CAP_GB)"
    if isinstance(exc, UnicodeDecodeError):
        return f"not UTF-8 text (byte at position {exc.start})"
    if isinstance(exc, OSError):
        where = f": {exc.filename}" if exc.filename is not None else ""
        return f"{exc.strerror or _first_line(exc) or type(exc).__name__}{where}"
    name = type(exc).__name__
    module = type(exc).__module__ or ""
    text = _first_line(exc)
    if module.startswith("yaml"):
        return f"not valid YAML: {text}"
    if name == "JSONDecodeError":
        return f"not valid JSON: {text}"
    if "Indeterminate linear system" in text:  # GTSAM's word for a singular system
        return (
            f"GTSAM: {text} (a variable that the factors do not pin down, or an information "
            "matrix of extreme magnitude)"
        )
    if text == "map::at" and isinstance(exc, IndexError):  # a C++ std::out_of_range, from GTSAM
        return (
            "GTSAM failed looking up a variable (std::map::at): its LAGO initialisation fails "
            "so on some graphs"
        )
    if name == "LinAlgError":
        return f"a numerical failure (numpy.linalg: {text})"
    return f"{name}: {text}" if text else name
