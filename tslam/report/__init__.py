"""Figures, tables and result files."""

from __future__ import annotations

import json
from pathlib import Path


def write_json(path, obj, *, sort_keys: bool = False) -> Path:
    """``obj`` as JSON (indent 2, a final newline) at ``path``, its folders made; the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=2, sort_keys=sort_keys) + "\n")
    return path
