"""Scan matching: dead reckoning over the scan-matched increments, no map and no loop closure.

Kümmerle et al. 2009's "scan matching" row: each step's odometry refined by its scan
(:class:`tslam.matching.scan_odometry.ScanOdometry`, settings from the log's ``scan_odometry``
section) and chained from the initial pose. Laser logs (or any log whose steps carry scans).
"""

from __future__ import annotations

import numpy as np
import pydantic

from tslam import geometry
from tslam.backends.base import RunContext, Step
from tslam.matching import scan_odometry


class ScanMatching:
    """Back-end ``scan-matching`` (see the module doc)."""

    deterministic = True  # no random numbers: a sweep runs one realisation

    class Settings(pydantic.BaseModel):
        model_config = pydantic.ConfigDict(extra="forbid")

    def __init__(self, context: RunContext, rng: np.random.Generator):
        self._pose = np.asarray(context.initial_pose, dtype=float).copy()
        self._odometry = scan_odometry.for_context(context)

    def step(self, step: Step) -> np.ndarray:
        step = self._odometry.refine(step)
        self._pose = geometry.compose(self._pose, step.odometry)
        return self._pose

    def diagnostics(self) -> dict:
        return self._odometry.diagnostics()
