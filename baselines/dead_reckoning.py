"""The smallest back-end there is, written against tslam's public API only: dead reckoning.

It has no settings, no map and ignores the whiskers: each step composes the odometry onto the
last pose. Its estimate is the input's, so its Omega and zeta are 1 (the paper's unity line).
Run it as ``--methods baselines.dead_reckoning:Backend``.
"""

import numpy as np

from tslam.geometry import compose


class Backend:
    deterministic = True  # no random numbers: a sweep runs one realisation of it

    def __init__(self, context, rng):
        self.pose = np.array(context.initial_pose, dtype=float)

    def step(self, step):
        self.pose = compose(self.pose, step.odometry)
        return self.pose
