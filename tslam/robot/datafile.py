"""The robot's data files (arenas, whisker arrays): packaged by name, or any JSON file by path."""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

from tslam.errors import FormatError, TslamError


def packaged(folder: str) -> list[str]:
    """The names of the packaged ``tslam/data/<folder>/*.json`` files, sorted."""
    where = resources.files("tslam") / "data" / folder
    return sorted(p.name[:-5] for p in where.iterdir() if p.name.endswith(".json"))


def read_json(name_or_path, folder: str, kind: str) -> tuple[dict, str]:
    """``(data, source)``: the JSON of the packaged file ``name_or_path`` in ``folder``, or of
    the file at that path (a ``.json`` name, or one that exists). ``kind`` names the thing in
    errors ("arena"); ``source`` is what a :class:`FormatError` about its content should name."""
    path = Path(name_or_path)
    if path.suffix != ".json" and not path.exists():
        ref = resources.files("tslam") / "data" / folder / f"{name_or_path}.json"
        if not ref.is_file():
            raise TslamError(
                f"unknown {kind} {str(name_or_path)!r} (packaged: {', '.join(packaged(folder))})"
            )
        text, source = ref.read_text(), f"{name_or_path}.json"
    else:
        try:
            text, source = path.read_text(), str(path)
        except OSError as exc:
            raise TslamError(f"cannot read {kind} {path}: {exc.strerror}") from None
    try:
        return json.loads(text), source
    except json.JSONDecodeError as exc:
        raise FormatError(source, f"not valid JSON ({exc.msg})", line=exc.lineno) from None
