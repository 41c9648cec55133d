"""Dead reckoning: the first back-end, and the reference every metric compares against."""

from __future__ import annotations

import numpy as np
import pydantic

from tslam import geometry
from tslam.backends.base import RunContext, Step


class DeadReckoning:
    """Integrates the input odometry from the initial pose; ignores the sensors."""

    deterministic = True  # no random numbers: a sweep runs one realisation

    class Settings(pydantic.BaseModel):
        model_config = pydantic.ConfigDict(extra="forbid")

    def __init__(self, context: RunContext, rng: np.random.Generator):
        self._pose = np.asarray(context.initial_pose, dtype=float).copy()

    def step(self, step: Step) -> np.ndarray:
        self._pose = geometry.compose(self._pose, step.odometry)
        return self._pose
