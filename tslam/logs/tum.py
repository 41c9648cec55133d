"""TUM trajectory files: one pose a line, ``t x y z qx qy qz qw``.

The format of the TUM RGB-D benchmark, read by evo and most SLAM tools: a timestamp (seconds),
a position (metres) and a unit quaternion (``qw`` last). Lines starting with ``#`` are comments
and blank lines are skipped; fields are separated by white space (commas are accepted too).
tslam's poses are planar, so :func:`tslam.geometry.to_tum` writes ``z = 0`` and the yaw as a
rotation about +z, and reading keeps x, y and the yaw of the quaternion (z, roll and pitch are
dropped). Timestamps are kept as they are, in file order: they need not increase (CARMEN logs
stamp scans with arrival times that sometimes go backwards).

Values are written with Python's shortest exact representation (``repr``), so a write then a
read gives back the same floats bit for bit (the yaw up to the quaternion round trip, ~1e-16).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tslam.errors import MAX_MAGNITUDE, FormatError, read_text
from tslam.geometry import from_tum, to_tum

__all__ = ["read_tum", "write_tum"]

FIELDS = ("t", "x", "y", "z", "qx", "qy", "qz", "qw")
_QUAT_NORM_TOL = 1e-2


def _parse_row(path, line_no: int, text: str, names: tuple[str, ...]) -> list[float]:
    """Parse one data line into floats, or raise :class:`FormatError` naming the field."""
    fields = text.replace(",", " ").split()
    if len(fields) != len(names):
        raise FormatError(
            path,
            f"expected {len(names)} fields ({' '.join(names)}), got {len(fields)}",
            line=line_no,
        )
    values = []
    for name, field in zip(names, fields, strict=True):
        try:
            value = float(field)
        except ValueError:
            raise FormatError(
                path, f"field {name!r}: {field!r} is not a number", line=line_no
            ) from None
        if not np.isfinite(value):
            raise FormatError(path, f"field {name!r}: {field!r} is not finite", line=line_no)
        if abs(value) >= MAX_MAGNITUDE:
            raise FormatError(
                path, f"field {name!r}: {field!r} is not below {MAX_MAGNITUDE:g}", line=line_no
            )
        if not field.isascii():
            raise FormatError(
                path, f"field {name!r}: {field!r} is not a number (ASCII digits)", line=line_no
            )
        values.append(value)
    return values


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory file.

    Returns ``(t, poses)``: timestamps ``(N,)`` in seconds and planar poses ``(N, 3)``
    ``(x, y, theta)`` (metres, radians, wrapped to [-pi, pi)). Quaternions are normalised; one
    whose norm is off 1 by more than 1 % is rejected. Raises :class:`FormatError` with the line
    number for a malformed line (a value that is not a finite ASCII number below 1e154, a byte
    that is not UTF-8), and for a file without any pose or that cannot be read.
    """
    path = Path(path)
    text = read_text(path, "trajectory")
    rows = []
    for line_no, line in enumerate(text.split("\n"), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        row = _parse_row(path, line_no, stripped, FIELDS)
        norm = float(np.linalg.norm(row[4:8]))
        if abs(norm - 1.0) > _QUAT_NORM_TOL:
            raise FormatError(
                path, f"quaternion (qx qy qz qw) has norm {norm:.6g}, not 1", line=line_no
            )
        row[4:8] = [q / norm for q in row[4:8]]
        rows.append(row)
    if not rows:
        raise FormatError(path, "no poses in the file")
    return from_tum(np.array(rows, dtype=float))


def write_tum(path: str | Path, t, poses, header: str | None = None) -> Path:
    """Write timestamps ``(N,)`` and planar poses ``(N, 3)`` as a TUM trajectory file.

    ``header`` (optional, may span lines) is written as ``#`` comment lines before the column
    names. Values use ``repr``, the shortest text that reads back to the same float.
    """
    path = Path(path)
    rows = to_tum(t, poses)
    lines = [f"# {text}" for text in (header.splitlines() if header else [])]
    lines.append("# " + " ".join(FIELDS))
    lines.extend(" ".join(repr(float(v)) for v in row) for row in rows)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
