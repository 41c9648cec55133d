"""Turn a log into what every back-end sees: a :class:`~tslam.backends.base.RunContext` and a
sequence of :class:`~tslam.backends.base.Step`.

Whisker logs (docs/definitions.md section 4): the odometry model is fitted on the log itself (as the paper does) when
it has ground truth; the input motion is the paper's eq. (1) mix at the noise level ``lambda``,
with noise statistic ``lambda sigma``. Step ``n`` carries the estimated contacts of the whiskers
that touched something and the 10 swept tip points of those that did not.

CARMEN laser logs: one step per laser scan, the odometry increment between consecutive scans'
odometry poses, the beam end points (no-return readings dropped) as contacts and points along
the beams as free points, in the robot frame (:mod:`tslam.laser`, settings in ``laser.yaml``).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tslam import datasets, odometry
from tslam.backends.base import RunContext, Step
from tslam.errors import FormatError, UsageError


@dataclass
class Source:
    """A log made ready for a run."""

    kind: str  # "whisker" or "laser"
    name: str
    t: np.ndarray  # (N,) step times, seconds
    odometry_input: np.ndarray  # (N, 3) increments the back-ends receive (dPsi_IN)
    input_poses: np.ndarray  # (N, 3) dead reckoning of odometry_input (Psi_IN)
    context: RunContext
    make_steps: object  # callable () -> Iterator[Step]
    ground_truth: np.ndarray | None = None  # (N, 3) Psi_GT
    relations: object = None  # tslam.logs.relations.Relations
    odometry_model: odometry.OdometryModel | None = None
    meta: dict = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        return len(self.t)

    def steps(self) -> Iterator[Step]:
        return self.make_steps()


def whisker_source(
    log, noise_level: float = 1.0, name: str = "", max_steps: int | None = None, relations=None
) -> Source:
    """A whisker log (``tslam.logs.whisker.WhiskerLog``) at noise level ``lambda``."""
    if max_steps is not None:
        log = log.slice(max_steps)
    n = log.n_whisks
    if log.has_ground_truth:
        dpsi_gt = odometry.increments(log.pose_gt)
        model = odometry.fit_odometry_model(log.odom_raw, dpsi_gt)
        dpsi_in = odometry.mix_input(model.corrected(log.odom_raw), dpsi_gt, noise_level)
        initial = log.pose_gt[0]
    else:
        if noise_level != 1.0:
            raise UsageError("a log without ground truth can only be run at noise_level 1")
        model = odometry.OdometryModel.identity(log.meta.get("odometry_sigma", (0.0, 0.0, 0.0)))
        dpsi_in = log.odom_raw.copy()
        initial = np.zeros(3)
    sigma = noise_level * model.sigma
    arena = None
    if "arena" in log.meta:
        from tslam.robot.arena import Arena

        arena = Arena.from_dict(log.meta["arena"])
    context = RunContext(
        kind="whisker",
        initial_pose=initial.copy(),
        n_steps=n,
        noise_level=noise_level,
        odometry_sigma=sigma,
        arena=arena,
        array=log.array,
        sensor_range=float(log.array.floor_length.max()),
        meta={"log": name},
    )

    def make_steps() -> Iterator[Step]:
        for i in range(n):
            hit = log.contact[i]
            yield Step(
                index=i,
                t=float(log.t[i]),
                odometry=dpsi_in[i],
                odometry_sigma=sigma,
                contacts=log.contact_est[i][hit],
                deflection=log.deflection[i][hit],
                free=log.sweep_tips[i][~hit].reshape(-1, 2),
                extras={"sweep_tips": log.sweep_tips[i], "contact": hit},
            )

    if relations is None and log.has_ground_truth:
        from tslam.logs.relations import relations_from_ground_truth

        relations = relations_from_ground_truth(log.t, log.pose_gt)
    return Source(
        kind="whisker",
        name=name,
        t=log.t.copy(),
        odometry_input=dpsi_in,
        input_poses=odometry.dead_reckoning(initial, dpsi_in),
        context=context,
        make_steps=make_steps,
        ground_truth=log.pose_gt,
        relations=relations,
        odometry_model=model,
        meta=dict(log.meta),
    )


def laser_source(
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
    and ``extras["scan_points"]`` for the scan matcher (:mod:`tslam.laser`); its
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
        kind="laser",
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
            yield Step(
                index=i,
                t=float(t[i]),
                odometry=inc[i],
                odometry_sigma=sigma,
                contacts=contacts,
                free=free,
                extras={
                    "ranges": scans.ranges[i],
                    "angles": scans.angles[i],
                    "valid": scans.returned[i],
                    "laser_pose": scans.laser_in_robot[i],
                    "scan_points": points,
                },
            )

    return Source(
        kind="laser",
        name=name,
        t=t,
        odometry_input=inc,
        input_poses=odometry.dead_reckoning(np.zeros(3), inc),
        context=context,
        make_steps=make_steps,
        relations=relations,
        meta=dict(carmen_log.meta),
    )


def open_source(
    log,
    noise_level: float | None = 1.0,
    relations: str | Path | None = None,
    max_steps: int | None = None,
    topics: dict | None = None,
) -> Source:
    """A :class:`Source` from a dataset name, a path (whisker ``.npz``, CARMEN or ROS bag) or a
    log object (a :class:`Source` is returned as it is: e.g. a laser log opened with another
    ``laser.yaml``).

    ``relations`` (a path) overrides the relations that come with a named dataset. ``topics``
    (``scan_topic``, ``odom_topic``: :func:`tslam.logs.rosbag.read_laser_bag`'s keywords) names
    a ROS bag's topics; default ``/scan`` and ``/odom``. A bag in the whisker layout
    (``docs/rosbags.md``) opens as a whisker log.
    """
    from tslam.logs import relations as relations_io

    if isinstance(log, Source):
        return log
    rel = relations_io.read_relations(relations) if relations is not None else None
    if hasattr(log, "contact_est"):
        return whisker_source(
            log, 1.0 if noise_level is None else noise_level, "<memory>", max_steps, rel
        )
    path, shipped_rel = datasets.resolve(log)
    if topics and not datasets.is_rosbag(path):
        raise UsageError(f"{path} is not a ROS bag: topics apply to ROS bags only")
    if rel is None and shipped_rel is not None:
        rel = relations_io.read_relations(shipped_rel)
    if datasets.is_whisker_log(path):
        from tslam.logs import whisker

        lam = 1.0 if noise_level is None else noise_level
        return whisker_source(whisker.load(path), lam, str(log), max_steps, rel)
    if datasets.is_rosbag(path) and not topics:
        from tslam.logs import rosbag

        if rosbag.has_whisker_layout(path):
            lam = 1.0 if noise_level is None else noise_level
            return whisker_source(rosbag.read_whisker_bag(path), lam, str(log), max_steps, rel)
    if noise_level not in (None, 1.0):
        raise UsageError("--noise-level applies to whisker logs with ground truth only")
    if datasets.is_rosbag(path):
        from tslam.logs import rosbag

        bag = rosbag.read_laser_bag(path, **(topics or {}))
        return laser_source(bag, str(log), rel, max_steps)
    from tslam.logs import carmen

    return laser_source(carmen.read_carmen(path), str(log), rel, max_steps)
