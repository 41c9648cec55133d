"""The range front-end: a laser scan becomes observations of the same kind as whisker contacts.

A laser beam is a whisker that reaches far (docs/definitions.md section 9). Each beam of a
scan gives

- a **contact** at its end, in the robot frame, unless the reading is a no-return (at or beyond
  the scan's maximum range, or beyond ``max_range_m`` when that is set lower), or shorter than
  ``min_range_m`` (the laser's own housing, dust), or farther than ``contact_max_range_m``
  (far returns are few and their position is least certain);
- **free points** along it, ``free_spacing_m`` apart from ``free_start_m`` up to
  ``free_stop_m`` short of its end (a return) or up to ``free_max_range_m`` (a no-return, or a
  long return): the space the beam crossed.

Decimation keeps a run fast: contacts come from every ``beam_stride``-th beam, free points from
every ``free_beam_stride``-th beam. The scan matcher (:mod:`tslam.matching.scan_odometry`) sees
every ``match_beam_stride``-th beam's end (the ``points`` of each step's
:class:`~tslam.sensors.laser.LaserScan`, robot frame).

Settings for laser logs live in a packaged YAML file, ``tslam/data/config/laser.yaml`` (sections
``front_end``, ``scan_odometry`` and one per back-end, ``backends``); :func:`load_config` reads
it, or a user's file of the same shape, into :class:`LaserConfig`.
"""

from __future__ import annotations

import logging
from importlib import resources
from pathlib import Path

import numpy as np
import pydantic
import yaml

from tslam import geometry
from tslam.errors import FormatError

log = logging.getLogger(__name__)

__all__ = [
    "FrontEndSettings",
    "LaserConfig",
    "Scans",
    "beam_ends",
    "free_points",
    "load_config",
]


class FrontEndSettings(pydantic.BaseModel):
    """How a scan becomes contacts and free points (see the module docstring)."""

    model_config = pydantic.ConfigDict(extra="forbid")

    beam_stride: int = pydantic.Field(1, ge=1, description="contacts from every n-th beam")
    min_range_m: float = pydantic.Field(0.05, ge=0, description="shorter readings are dropped")
    max_range_m: float | None = pydantic.Field(
        None, gt=0, description="readings beyond count as no-returns (None: the scan's own)"
    )
    contact_max_range_m: float | None = pydantic.Field(
        None, gt=0, description="no contact from a return farther than this (None: any)"
    )
    free_beam_stride: int = pydantic.Field(4, ge=1, description="free points from every n-th beam")
    free_spacing_m: float = pydantic.Field(0.25, gt=0, description="free points this far apart")
    free_start_m: float = pydantic.Field(0.25, ge=0, description="first free point's range")
    free_stop_m: float = pydantic.Field(0.15, ge=0, description="stop this short of a return")
    free_max_range_m: float = pydantic.Field(
        8.0, ge=0, description="no free point beyond this range, returns and no-returns alike"
    )
    match_beam_stride: int = pydantic.Field(1, ge=1, description="scan-matcher points: n-th beam")


class LaserConfig(pydantic.BaseModel):
    """A laser configuration file: the front-end, the scan odometry and per-back-end settings."""

    model_config = pydantic.ConfigDict(extra="forbid")

    front_end: FrontEndSettings = FrontEndSettings()
    odometry_sigma: tuple[float, float, float] = (0.05, 0.05, 0.02)  # per step, m, m, rad
    scan_odometry: dict = pydantic.Field(default_factory=dict)
    backends: dict[str, dict] = pydantic.Field(default_factory=dict)

    def backend_settings(self, method: str) -> dict:
        """The settings this file gives ``method`` (``pf``, ``graph``, ...), or ``{}``."""
        return dict(self.backends.get(method) or {})


def default_config_path() -> Path:
    return Path(str(resources.files("tslam") / "data" / "config" / "laser.yaml"))


def load_config(path: str | Path | None = None) -> LaserConfig:
    """Read a laser configuration (default: the packaged ``laser.yaml``).

    Raises :class:`tslam.errors.FormatError` naming the file and the bad key or value.
    """
    path = default_config_path() if path is None else Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except (OSError, UnicodeDecodeError) as exc:
        raise FormatError(path, f"cannot read: {exc}") from None
    except yaml.YAMLError as exc:
        line = getattr(getattr(exc, "problem_mark", None), "line", None)
        raise FormatError(path, f"not YAML: {exc}", None if line is None else line + 1) from None
    if not isinstance(data, dict):
        raise FormatError(path, "expected a mapping with front_end, scan_odometry, backends")
    try:
        config = LaserConfig(**data)
    except pydantic.ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err["loc"])
        raise FormatError(path, f"{where}: {err['msg']}") from None
    from tslam.matching import scan_odometry

    try:
        scan_odometry.Settings(**config.scan_odometry)
    except pydantic.ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err["loc"])
        raise FormatError(path, f"scan_odometry.{where}: {err['msg']}") from None
    return config


def beam_ends(ranges, angles) -> np.ndarray:
    """End points ``(..., 2)`` of beams of ``ranges`` (m) at ``angles`` (rad), laser frame."""
    ranges = np.asarray(ranges, dtype=float)
    return np.stack([ranges * np.cos(angles), ranges * np.sin(angles)], -1)


def free_points(ranges, angles, returned, no_return, s: FrontEndSettings) -> np.ndarray:
    """Free points ``(M, 2)`` (laser frame) along the beams of one scan.

    ``ranges (B,)`` metres (NaN for no beam), ``angles (B,)`` rad, ``returned (B,)`` bool: the
    beam ended on something, ``no_return (B,)`` bool: it reached its maximum range. Along a
    returned beam the points run from ``free_start_m`` to ``range - free_stop_m``; along a
    no-return beam to ``free_max_range_m``; never beyond ``free_max_range_m``; a beam that is
    neither (too short a reading) gives none. Only every ``free_beam_stride``-th beam is used.
    """
    ranges = np.asarray(ranges, dtype=float)
    sel = np.arange(0, len(ranges), s.free_beam_stride)
    r, a = ranges[sel], np.asarray(angles, float)[sel]
    hit, miss = np.asarray(returned, bool)[sel], np.asarray(no_return, bool)[sel]
    reach = np.where(hit, r - s.free_stop_m, np.where(miss, s.free_max_range_m, -np.inf))
    reach = np.minimum(reach, s.free_max_range_m)
    dists = np.arange(s.free_start_m, s.free_max_range_m + 1e-9, s.free_spacing_m)
    keep = dists[None, :] <= reach[:, None]
    beam, k = np.nonzero(keep)
    d = dists[k]
    return np.stack([d * np.cos(a[beam]), d * np.sin(a[beam])], -1)


class Scans:
    """The scans of a CARMEN log (``tslam.logs.carmen.CarmenLog``) turned into observations.

    ``laser_in_robot (N, 3)`` is each scan's laser pose in its robot frame. :meth:`observations`
    gives step ``i``'s contacts, free points and scan-matcher points, all in the robot frame.
    """

    def __init__(self, carmen_log, settings: FrontEndSettings, n: int | None = None):
        n = len(carmen_log.t) if n is None else n
        self.settings = s = settings
        self.ranges = np.asarray(carmen_log.ranges[:n], dtype=float)
        beams = np.arange(self.ranges.shape[1])
        self.angles = (
            np.asarray(carmen_log.angle_min[:n], float)[:, None]
            + np.asarray(carmen_log.angle_increment[:n], float)[:, None] * beams
        )
        max_range = np.asarray(carmen_log.max_range[:n], dtype=float)
        if s.max_range_m is not None:
            max_range = np.minimum(max_range, s.max_range_m)
        finite = np.isfinite(self.ranges)
        with np.errstate(invalid="ignore"):
            self.no_return = finite & (self.ranges >= max_range[:, None])
            self.returned = finite & ~self.no_return & (self.ranges >= s.min_range_m)
        odom = np.asarray(carmen_log.odom_pose[:n], dtype=float)
        self.laser_in_robot = geometry.ominus(np.asarray(carmen_log.laser_pose[:n], float), odom)
        self.ends = beam_ends(np.where(finite, self.ranges, 0.0), self.angles)
        self.n_beams = beams.size

    def __len__(self) -> int:
        return len(self.ranges)

    def observations(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(contacts (K, 2), free (M, 2), scan_points (P, 2))`` of scan ``i``, robot frame."""
        s = self.settings
        ok = self.returned[i]
        laser = self.laser_in_robot[i]
        contact_sel = ok.copy()
        if s.contact_max_range_m is not None:
            contact_sel &= self.ranges[i] <= s.contact_max_range_m
        contact_sel[np.arange(self.n_beams) % s.beam_stride != 0] = False
        match_sel = ok.copy()
        match_sel[np.arange(self.n_beams) % s.match_beam_stride != 0] = False
        contacts = geometry.transform_points(laser, self.ends[i][contact_sel])
        points = geometry.transform_points(laser, self.ends[i][match_sel])
        free = free_points(self.ranges[i], self.angles[i], ok, self.no_return[i], s)
        free = geometry.transform_points(laser, free) if len(free) else free.reshape(0, 2)
        return contacts, free, points
