"""The laser range finder: its observation (one :class:`LaserScan`) and its source.

One step per laser scan: the odometry increment between consecutive scans' odometry poses, the
beam end points (no-return readings dropped) as contacts and points along the beams as free
points, in the robot frame. The geometry that makes them, and its settings (``laser.yaml``),
is :mod:`tslam.laser`'s front-end.

Logs: a CARMEN log (:mod:`tslam.logs.carmen`: any file no other sensor claims), a ROS bag of
``sensor_msgs/LaserScan`` and odometry (:mod:`tslam.logs.rosbag`), or a
:class:`~tslam.logs.carmen.CarmenLog` in memory (a bag reads into one too).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tslam import datasets, odometry
from tslam.backends.base import RunContext, Step
from tslam.errors import FormatError, UsageError
from tslam.sources import Source


@dataclass(frozen=True)
class LaserScan:
    """One scan, beam by beam (``B`` beams).

    ``ranges (B,)`` m as read (NaN: no beam); ``angles (B,)`` rad, laser frame; ``valid (B,)``
    bool: the beam returned from something (neither a no-return nor too short); ``mount (3,)``:
    the laser's pose in the robot frame; ``points (P, 2)``: the returns the scan matcher sees,
    robot frame, in beam order.
    """

    ranges: np.ndarray
    angles: np.ndarray
    valid: np.ndarray
    mount: np.ndarray
    points: np.ndarray


def source(
    carmen_log,
    name: str = "",
    relations=None,
    max_steps: int | None = None,
    odometry_sigma=None,
    config=None,
) -> Source:
    """A CARMEN log (``tslam.logs.carmen.CarmenLog``): one step per laser scan.

    ``config`` is a :class:`tslam.laser.LaserConfig` (default: the packaged ``laser.yaml``):
    its ``front_end`` turns each scan into contacts (beam ends), free points (along the beams)
    and the :class:`LaserScan` ``points`` for the scan matcher (:mod:`tslam.laser`); its
    ``scan_odometry`` section goes to the back-ends as ``context.meta["scan_odometry"]``.
    ``odometry_sigma`` (m, m, rad per step) defaults to the config's.
    """
    from tslam import laser

    config = laser.load_config() if config is None else config
    if len(carmen_log.t) == 0:
        where = carmen_log.meta.get("path", name or "the log")
        raise FormatError(where, "no laser scans (FLASER or ROBOTLASER1 lines): nothing to run")
    n = len(carmen_log.t) if max_steps is None else min(max_steps, len(carmen_log.t))
    t = np.asarray(carmen_log.t[:n], dtype=float)
    odom = np.asarray(carmen_log.odom_pose[:n], dtype=float)
    inc = odometry.increments(odom)
    scans = laser.Scans(carmen_log, config.front_end, n)
    sigma = np.asarray(
        config.odometry_sigma if odometry_sigma is None else odometry_sigma, dtype=float
    )
    context = RunContext(
        sensor="laser",
        initial_pose=np.zeros(3),
        n_steps=n,
        noise_level=1.0,
        odometry_sigma=sigma,
        sensor_range=float(np.max(carmen_log.max_range[:n])) if n else 0.0,
        meta={
            "log": name,
            "front_end": config.front_end.model_dump(),
            "scan_odometry": dict(config.scan_odometry),
            "backend_settings": {k: dict(v or {}) for k, v in config.backends.items()},
        },
    )

    def make_steps() -> Iterator[Step]:
        for i in range(n):
            contacts, free, points = scans.observations(i)
            scan = LaserScan(
                scans.ranges[i], scans.angles[i], scans.returned[i], scans.laser_in_robot[i], points
            )
            yield Step(
                index=i,
                t=float(t[i]),
                odometry=inc[i],
                odometry_sigma=sigma,
                contacts=contacts,
                free=free,
                observation=scan,
            )

    return Source(
        name=name,
        t=t,
        odometry_input=inc,
        input_poses=odometry.dead_reckoning(np.zeros(3), inc),
        context=context,
        make_steps=make_steps,
        relations=relations,
        meta=dict(carmen_log.meta),
    )


def claims(log, options) -> bool:
    """A :class:`~tslam.logs.carmen.CarmenLog`, or any file: a ROS bag or a CARMEN log."""
    from tslam.logs import carmen

    return isinstance(log, Path) or isinstance(log, carmen.CarmenLog)


def open_log(log, options) -> Source:
    """The source of a CARMEN log or a ROS bag (by ``options.topics``, default ``/scan`` and
    ``/odom``); a laser log has no noise level to set."""
    if options.noise_level not in (None, 1.0):
        raise UsageError("--noise-level applies to whisker logs with ground truth only")
    if isinstance(log, Path) and datasets.is_rosbag(log):
        from tslam.logs import rosbag

        log = rosbag.read_laser_bag(log, **(options.topics or {}))
    elif isinstance(log, Path):
        from tslam.logs import carmen

        log = carmen.read_carmen(log)
    return source(log, options.name, options.relations, options.max_steps)
