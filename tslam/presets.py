"""Presets: named bundles of back-end settings shipped with tslam, each with where it comes from.

A preset is one YAML file in ``tslam/data/presets/`` (its name is the file's stem)::

    description: what the settings do, in a sentence
    provenance: where they come from (the paper, a tuning run, a measured figure and its script)
    extends: another-preset          # optional: start from its settings
    methods:                         # per method, the settings it gives
      pf: {mode: localisation, n_particles: 100}

``methods_from_laser_config: true`` takes ``methods`` from the ``backends:`` section of the
packaged ``laser.yaml`` instead, so the laser settings live in one file.

``tslam run --preset NAME`` and ``tslam bench --preset NAME`` put a preset's settings under the
ones given on the command line; the run records ``preset`` (its name and the settings it gave)
in ``result.json``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import yaml

from tslam.errors import FormatError, UsageError

_KEYS = {"description", "provenance", "extends", "methods", "methods_from_laser_config"}


@dataclass(frozen=True)
class Preset:
    """A named bundle of settings: ``methods`` maps a method name to the settings it gives."""

    name: str
    description: str
    provenance: str
    methods: dict[str, dict] = field(default_factory=dict)
    extends: str | None = None

    def settings_for(self, method: str) -> dict:
        """The settings this preset gives ``method``; a usage error if it gives it none."""
        if method not in self.methods:
            raise UsageError(
                f"preset {self.name!r} has settings for {', '.join(sorted(self.methods))}, "
                f"not for method {method!r}"
            )
        return dict(self.methods[method])

    def record(self, method: str) -> dict:
        """What a run records of the preset it used: the name and the settings it gave."""
        return {"name": self.name, "settings": self.settings_for(method)}


def presets_folder() -> Path:
    return Path(str(resources.files("tslam") / "data" / "presets"))


def names() -> list[str]:
    """The shipped presets' names, sorted."""
    return sorted(p.stem for p in presets_folder().glob("*.yaml"))


def _read(name: str) -> dict:
    path = presets_folder() / f"{name}.yaml"
    if not path.is_file():
        raise UsageError(f"unknown preset {name!r}: use one of {', '.join(names())}")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        line = getattr(getattr(exc, "problem_mark", None), "line", None)
        raise FormatError(path, f"not YAML: {exc}", None if line is None else line + 1) from None
    if not isinstance(data, dict):
        raise FormatError(path, "a preset is a mapping (description, provenance, methods)")
    unknown = sorted(set(data) - _KEYS)
    if unknown:
        raise FormatError(path, f"unknown key {', '.join(map(repr, unknown))}")
    for key in ("description", "provenance"):
        if not isinstance(data.get(key), str) or not data[key].strip():
            raise FormatError(path, f"{key!r}: a non-empty text is required")
    methods = data.get("methods") or {}
    if not isinstance(methods, dict) or not all(isinstance(v, dict) for v in methods.values()):
        raise FormatError(path, "'methods': a mapping of method name to a mapping of settings")
    return data


def load(name: str, _seen: tuple[str, ...] = ()) -> Preset:
    """The preset ``name``, with what it ``extends`` merged under its own settings."""
    if name in _seen:
        raise FormatError(
            presets_folder() / f"{name}.yaml", f"extends itself ({' -> '.join(_seen)})"
        )
    data = _read(name)
    methods: dict[str, dict] = {}
    parent = data.get("extends")
    if parent is not None:
        for method, settings in load(parent, (*_seen, name)).methods.items():
            methods[method] = dict(settings)
    if data.get("methods_from_laser_config"):
        from tslam import laser

        for method, settings in laser.load_config().backends.items():
            methods[method] = {**methods.get(method, {}), **(settings or {})}
    for method, settings in (data.get("methods") or {}).items():
        methods[method] = {**methods.get(method, {}), **settings}
    return Preset(
        name=name,
        description=" ".join(data["description"].split()),
        provenance=" ".join(data["provenance"].split()),
        methods=methods,
        extends=parent,
    )


def load_all() -> list[Preset]:
    return [load(name) for name in names()]
