"""Dead reckoning: the first back-end, and the reference every metric compares against."""

from __future__ import annotations

import numpy as np
import pydantic

from tslam import geometry, odometry
from tslam.backends.base import RunContext, Step


class DeadReckoning:
    """Integrates the input odometry from the initial pose; ignores the sensors."""

    deterministic = True  # no random numbers: a sweep runs one realisation

    class Settings(pydantic.BaseModel):
        model_config = pydantic.ConfigDict(extra="forbid")

    def __init__(self, context: RunContext, rng: np.random.Generator):
        self._pose = np.asarray(context.initial_pose, dtype=float).copy()
        self._cov = np.zeros((3, 3))

    def step(self, step: Step) -> np.ndarray:
        if step.index > 0:  # the first step's odometry is zero: the initial pose is given
            self._cov = odometry.propagate_covariance(
                self._pose, step.odometry, self._cov, step.odometry_sigma
            )
        self._pose = geometry.compose(self._pose, step.odometry)
        return self._pose

    def covariance(self) -> np.ndarray:
        """First-order covariance of the pose from the odometry model's sigmas (world frame;
        zero at the start, where the initial pose is given)."""
        return self._cov.copy()
