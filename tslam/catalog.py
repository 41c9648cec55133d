"""What tslam ships, as data: datasets, methods, presets, arenas, whisker arrays, and every setting
of a method with its default and meaning (read from the same pydantic model that validates it).

``tslam list datasets|methods|presets|arenas|arrays`` and ``tslam settings METHOD`` print these;
each function returns plain rows (dicts) so a library user can read them too.
"""

from __future__ import annotations

import inspect
import json
import typing

from tslam.errors import UsageError

KINDS = ("datasets", "methods", "presets", "arenas", "arrays")


def datasets() -> list[dict]:
    """The named datasets: simulated ones (made on first use into the cache) and real ones."""
    from tslam import datasets as ds

    rows = []
    for name, args in ds.SIMULATED.items():
        rows.append(
            {
                "name": name,
                "kind": "simulated",
                "what": f"{args['arena']} arena, {args['array']} array, {args['behaviour']}, "
                f"{args['n_whisks']} whisks, simulator seed {args['seed']} (NAME@SEED: another)",
                "where": str(ds.cache_dir()),
            }
        )
    for name, (log_file, rel_file) in ds.REAL.items():
        rows.append(
            {
                "name": name,
                "kind": "real",
                "what": f"CARMEN laser log {log_file}, reference relations {rel_file}",
                "where": str(ds.REPO_DATASETS),
            }
        )
    return rows


def methods() -> list[dict]:
    """The built-in back-ends (any ``package.module:Class`` works too)."""
    from tslam.backends.base import BUILTIN, resolve_backend, settings_model

    rows = []
    for name, target in BUILTIN.items():
        cls = resolve_backend(name)
        model = settings_model(cls)
        doc = inspect.getdoc(inspect.getmodule(cls)) or inspect.getdoc(cls) or ""
        rows.append(
            {
                "name": name,
                "class": target,
                "what": doc.split("\n\n")[0].replace("\n", " "),
                "settings": 0 if model is None else len(model.model_fields),
                "deterministic": bool(getattr(cls, "deterministic", False)),
            }
        )
    return rows


def presets() -> list[dict]:
    from tslam import presets as presets_mod

    return [
        {
            "name": p.name,
            "methods": ", ".join(sorted(p.methods)),
            "what": p.description,
            "provenance": p.provenance,
            "settings": p.methods,
        }
        for p in presets_mod.load_all()
    ]


def _robot_files(folder: str) -> list[dict]:
    from tslam.robot import datafile

    rows = []
    for name in datafile.packaged(folder):
        data, _ = datafile.read_json(name, folder, folder.rstrip("s"))
        meta = data.get("meta", {}) if isinstance(data, dict) else {}
        rows.append({"name": name, "what": " ".join(str(meta.get("description", "")).split())})
    return rows


def arenas() -> list[dict]:
    return _robot_files("arenas")


def arrays() -> list[dict]:
    return _robot_files("arrays")


def listing(kind: str) -> list[dict]:
    """The rows of ``kind``, one of :data:`KINDS`."""
    if kind not in KINDS:
        raise UsageError(f"tslam list: nothing called {kind!r} (use one of {', '.join(KINDS)})")
    return globals()[kind]()


# ---------------------------------------------------------------- settings
def _type_name(annotation) -> str:
    origin = typing.get_origin(annotation)
    if origin is typing.Literal:
        return " | ".join(repr(a) for a in typing.get_args(annotation))
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        return " | ".join(_type_name(a) for a in typing.get_args(annotation))
    if origin is not None:
        args = ", ".join(_type_name(a) for a in typing.get_args(annotation) if a is not Ellipsis)
        suffix = ", ..." if Ellipsis in typing.get_args(annotation) else ""
        return f"{getattr(origin, '__name__', str(origin))}[{args}{suffix}]"
    if annotation is type(None):
        return "None"
    return getattr(annotation, "__name__", str(annotation))


def _bounds(field) -> str:
    parts = []
    for meta in field.metadata:
        for attr, sign in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")):
            value = getattr(meta, attr, None)
            if value is not None:
                parts.append(f"{sign} {value}")
    return ", ".join(parts)


def settings(method: str) -> list[dict]:
    """Every setting of ``method``: name, type, default, bounds and meaning, from the pydantic
    ``Settings`` model its back-end validates with (empty for a back-end without settings)."""
    from tslam.backends.base import resolve_backend, settings_model

    model = settings_model(resolve_backend(method))
    if model is None:
        return []
    rows = []
    for name, field in model.model_fields.items():
        default = field.get_default(call_default_factory=True)
        rows.append(
            {
                "name": name,
                "type": _type_name(field.annotation),
                "default": plain(default),
                "bounds": _bounds(field),
                "meaning": " ".join((field.description or "").split()),
            }
        )
    return rows


# ---------------------------------------------------------------- text
def plain(value):
    """A setting's default as JSON-able data (a nested settings model as its fields)."""
    dump = getattr(value, "model_dump", None)
    return plain(dump()) if dump is not None else value


def _show(value) -> str:
    if isinstance(value, str):
        return value
    return json.dumps(plain(value), default=str)


def _clip(text: str, width: int) -> str:
    return text if len(text) <= width else text[: width - 3] + "..."


def format_rows(rows: list[dict], columns: list[str], max_width: int = 48) -> str:
    """Rows as aligned text columns, each but the last (left to wrap) clipped to ``max_width``."""
    if not rows:
        return "(none)"
    cells = [
        [
            _show(r.get(c, "")) if c == columns[-1] else _clip(_show(r.get(c, "")), max_width)
            for c in columns
        ]
        for r in rows
    ]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(columns)]
    widths[-1] = 0
    lines = ["  ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True)).rstrip()]
    lines += [
        "  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)).rstrip() for row in cells
    ]
    return "\n".join(lines)


_COLUMNS = {
    "datasets": ["name", "kind", "what"],
    "methods": ["name", "class", "settings", "what"],
    "presets": ["name", "methods", "what"],
    "arenas": ["name", "what"],
    "arrays": ["name", "what"],
}


def format_listing(kind: str) -> str:
    rows = listing(kind)
    text = format_rows(rows, _COLUMNS[kind])
    if kind == "datasets":
        text += (
            "\n\nSimulated datasets are made on first use (10-30 s) and cached in "
            f"{rows[0]['where']} (set TSLAM_CACHE to move it); any other --log is a path."
        )
    elif kind == "presets":
        text += "\n\n" + "\n".join(f"{r['name']}: {r['provenance']}" for r in rows)
        text += "\n\nUse: tslam run --preset NAME ... (settings given with --set win)."
    elif kind == "methods":
        text += "\n\nAny package.module:Class with a step() method is a method too."
    return text


def format_settings(method: str) -> str:
    rows = settings(method)
    if not rows:
        return f"{method} has no settings"
    text = format_rows(rows, ["name", "type", "default", "bounds", "meaning"])
    return text + "\n\nSet one with --set NAME=VALUE; --json shows the defaults in full."
