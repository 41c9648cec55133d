"""Whisker arrays as data: bases, rest angles, lengths and sweeps of each whisker.

Head frame: x forward (the nose, or fovea, points along +x), y to the left, z up, origin at the
tracked point (the head projected onto the floor). The paper's (u, v) head frame with the head
along +v is converted at the file boundary, never inside the maths.

Each whisker ``i`` is a straight rod from ``base[i]`` (metres, 3-D, head frame). At whisker angle
``a`` (radians, about the vertical axis through its base) its direction is
``(cos(elev) cos(yaw), cos(elev) sin(yaw), sin(elev))`` with
``yaw = rest_yaw[i] + protraction[i] a``; a whisk sweeps ``a`` from ``-sweep[i]`` (retracted)
to ``+sweep[i]`` (protracted). ``protraction`` is ``-1`` for a whisker at rest on the left
(``rest_yaw > 0``) and ``+1`` otherwise, so that the whiskers of both sides sweep from back to
front together, mirror images of each other, as a rodent's and Shrewbot's do. Its floor
projection has length ``length[i] * cos(elevation[i])``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tslam.errors import FormatError, TslamError
from tslam.robot import datafile


@dataclass(frozen=True)
class WhiskerArray:
    """A whisker array. Arrays of shape ``(W,)`` or ``(W, 3)``, metres and radians."""

    name: str
    base: np.ndarray  # (W, 3) whisker base positions, head frame
    rest_yaw: np.ndarray  # (W,) rest direction about z, head frame, radians
    elevation: np.ndarray  # (W,) elevation above the floor plane, radians
    length: np.ndarray  # (W,) metres
    sweep: np.ndarray  # (W,) half amplitude of the whisk, radians
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        w = len(self.base)
        for name in ("base", "rest_yaw", "elevation", "length", "sweep"):
            value = np.asarray(getattr(self, name), dtype=float)
            shape = (w, 3) if name == "base" else (w,)
            if value.shape != shape:
                raise TslamError(
                    f"whisker array {self.name!r}: {name} has shape {value.shape}, expected {shape}"
                )
            if not np.all(np.isfinite(value)):
                raise TslamError(f"whisker array {self.name!r}: {name} has non-finite values")
            object.__setattr__(self, name, value)
        if w == 0:
            raise TslamError(f"whisker array {self.name!r} has no whiskers")
        if np.any(self.length <= 0):
            raise TslamError(f"whisker array {self.name!r}: length must be positive")
        if np.any(self.sweep < 0) or np.any(self.sweep > np.pi):
            raise TslamError(f"whisker array {self.name!r}: sweep must be in [0, pi]")

    @property
    def n_whiskers(self) -> int:
        return len(self.base)

    @property
    def protraction(self) -> np.ndarray:
        """``(W,)`` sign of ``d yaw / d a``: ``-1`` on the left (``rest_yaw > 0``), else
        ``+1``; a growing whisker angle ``a`` always turns a whisker towards the front."""
        return np.where(self.rest_yaw > 0, -1.0, 1.0)

    @property
    def floor_length(self) -> np.ndarray:
        """Length of each whisker's projection onto the floor, ``(W,)`` metres."""
        return self.length * np.cos(self.elevation)

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "whiskers": [
                {
                    "base_m": self.base[i].tolist(),
                    "rest_yaw_deg": float(np.degrees(self.rest_yaw[i])),
                    "elevation_deg": float(np.degrees(self.elevation[i])),
                    "length_m": float(self.length[i]),
                    "sweep_deg": float(np.degrees(self.sweep[i])),
                }
                for i in range(self.n_whiskers)
            ],
            "meta": self.meta,
        }

    @classmethod
    def from_dict(cls, d: dict, source: str = "<dict>") -> WhiskerArray:
        """Build an array from its file form; a missing or bad field names itself."""
        if not isinstance(d, dict):
            raise FormatError(source, "a whisker array must be a JSON object")
        if "name" not in d or not isinstance(d["name"], str):
            raise FormatError(source, "field 'name' (a string) is missing")
        whiskers = d.get("whiskers")
        if not isinstance(whiskers, list) or not whiskers:
            raise FormatError(source, "field 'whiskers' must be a non-empty list")
        cols: dict[str, list] = {
            k: [] for k in ("base_m", "rest_yaw_deg", "elevation_deg", "length_m", "sweep_deg")
        }
        for i, wk in enumerate(whiskers):
            if not isinstance(wk, dict):
                raise FormatError(source, f"whiskers[{i}] must be an object")
            for key in cols:
                if key not in wk:
                    raise FormatError(source, f"whiskers[{i}].{key} is missing")
                value = wk[key]
                ok = (
                    (
                        isinstance(value, list)
                        and len(value) == 3
                        and all(
                            isinstance(v, int | float) and not isinstance(v, bool) for v in value
                        )
                    )
                    if key == "base_m"
                    else isinstance(value, int | float) and not isinstance(value, bool)
                )
                if not ok:
                    want = "a list of 3 numbers" if key == "base_m" else "a number"
                    raise FormatError(source, f"whiskers[{i}].{key} must be {want}, got {value!r}")
                cols[key].append(value)
        meta = d.get("meta", {})
        if not isinstance(meta, dict):
            raise FormatError(source, "field 'meta' must be an object")
        footprint = meta.get("footprint_m")
        if footprint is not None and not (
            isinstance(footprint, list)
            and footprint
            and all(
                isinstance(c, list)
                and len(c) == 3
                and all(isinstance(v, int | float) and not isinstance(v, bool) for v in c)
                and c[2] > 0
                for c in footprint
            )
        ):
            raise FormatError(
                source, "meta.footprint_m must be a list of circles [x, y, r] in metres, r > 0"
            )
        try:
            return cls(
                name=d["name"],
                base=np.array(cols["base_m"], dtype=float),
                rest_yaw=np.radians(cols["rest_yaw_deg"]),
                elevation=np.radians(cols["elevation_deg"]),
                length=np.array(cols["length_m"], dtype=float),
                sweep=np.radians(cols["sweep_deg"]),
                meta=dict(meta),
            )
        except TslamError as exc:
            raise FormatError(source, str(exc)) from None


def load_array(name_or_path: str | Path) -> WhiskerArray:
    """A packaged array by name (``shrewbot``, ``whiskeye``) or an array JSON file by path."""
    data, source = datafile.read_json(name_or_path, "arrays", "whisker array")
    return WhiskerArray.from_dict(data, source)


def packaged_arrays() -> list[str]:
    return datafile.packaged("arrays")
