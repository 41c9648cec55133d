"""The robot's data files (arenas, whisker arrays): packaged by name, or any JSON file by path."""

from __future__ import annotations

import json
import math
from importlib import resources
from pathlib import Path

from tslam.errors import MAX_MAGNITUDE, FormatError, TslamError, UsageError, decode_utf8


def packaged(folder: str) -> list[str]:
    """The names of the packaged ``tslam/data/<folder>/*.json`` files, sorted."""
    where = resources.files("tslam") / "data" / folder
    return sorted(p.name[:-5] for p in where.iterdir() if p.name.endswith(".json"))


def read_json(name_or_path, folder: str, kind: str) -> tuple[dict, str]:
    """``(data, source)``: the JSON of the packaged file ``name_or_path`` in ``folder``, or of
    the file at that path (a ``.json`` name, or one that exists). ``kind`` names the thing in
    errors ("arena"); ``source`` is what a :class:`FormatError` about its content should name.

    An unknown name is a :class:`UsageError`; a file that cannot be read, is not UTF-8 JSON, or
    holds a number that is not finite or is 1e154 or more in magnitude, a :class:`FormatError`
    (with the line where known)."""
    path = Path(name_or_path)
    if path.suffix != ".json" and not path.exists():
        ref = resources.files("tslam") / "data" / folder / f"{name_or_path}.json"
        if not str(name_or_path) or not ref.is_file():
            raise UsageError(
                f"unknown {kind} {str(name_or_path)!r} (packaged: {', '.join(packaged(folder))})"
            )
        data, source = ref.read_bytes(), f"{name_or_path}.json"
    else:
        try:
            data, source = path.read_bytes(), str(path)
        except OSError as exc:
            raise TslamError(f"cannot read {kind} {path}: {exc.strerror or exc}") from None
    text = decode_utf8(data, source)
    try:
        value = json.loads(text, parse_constant=_no_constant, parse_int=_bounded_int)
    except json.JSONDecodeError as exc:
        raise FormatError(source, f"not valid JSON ({exc.msg})", line=exc.lineno) from None
    except _OutOfRange as exc:
        raise FormatError(source, f"{exc} (numbers are finite, below {MAX_MAGNITUDE:g})") from None
    except RecursionError:
        raise FormatError(source, "nested too deeply") from None
    check_finite(value, source)
    return value, source


class _OutOfRange(ValueError):
    pass


def _no_constant(name: str):
    raise _OutOfRange(f"{name} is not a finite number")


def _bounded_int(text: str) -> int:
    if len(text.lstrip("-")) > 18:  # 10**18: far past any count or size here
        raise _OutOfRange(f"the integer {text[:24]} is too large")
    return int(text)


def check_finite(data, source: str) -> None:
    """Every float in the JSON ``data`` finite and below :data:`MAX_MAGNITUDE` in magnitude."""
    stack = [data]
    while stack:
        item = stack.pop()
        if isinstance(item, dict):
            stack.extend(item.values())
        elif isinstance(item, list):
            stack.extend(item)
        elif isinstance(item, float) and not (math.isfinite(item) and abs(item) < MAX_MAGNITUDE):
            raise FormatError(source, f"the number {item!r} is not finite or is too large")
