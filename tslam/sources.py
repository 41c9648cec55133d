"""Turn a log into what every back-end sees: a :class:`~tslam.backends.base.RunContext` and a
sequence of :class:`~tslam.backends.base.Step`.

A :class:`Source` is a log made ready for a run. Each sensor (:mod:`tslam.sensors`) makes the
sources of its logs: :mod:`tslam.sensors.whisker` for whisker logs (the paper's noise level
``lambda`` mixes the input odometry), :mod:`tslam.sensors.laser` for CARMEN logs and ROS bags
of laser scans. :func:`open_source` finds the sensor of a dataset name, a path or a log object.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tslam import datasets, odometry
from tslam.backends.base import RunContext, Step
from tslam.errors import UsageError


@dataclass
class Source:
    """A log made ready for a run."""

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
    def sensor(self) -> str:
        """The name of the sensor that made it (``"whisker"``, ``"laser"``, a user's)."""
        return self.context.sensor

    @property
    def n_steps(self) -> int:
        return len(self.t)

    def steps(self) -> Iterator[Step]:
        return self.make_steps()


def whisker_source(
    log, noise_level: float = 1.0, name: str = "", max_steps: int | None = None, relations=None
) -> Source:
    """:func:`tslam.sensors.whisker.source`: a whisker log at noise level ``lambda``."""
    from tslam.sensors import whisker

    return whisker.source(log, noise_level, name, max_steps, relations)


def laser_source(carmen_log, name: str = "", relations=None, max_steps=None, **options) -> Source:
    """:func:`tslam.sensors.laser.source`: a CARMEN log (``odometry_sigma``, ``config``)."""
    from tslam.sensors import laser

    return laser.source(carmen_log, name, relations, max_steps, **options)


def open_source(
    log,
    noise_level: float | None = 1.0,
    relations: str | Path | None = None,
    max_steps: int | None = None,
    topics: dict | None = None,
) -> Source:
    """A :class:`Source` from a dataset name, a path (whisker ``.npz``, CARMEN or ROS bag) or a
    log object (a :class:`Source` is returned as it is: e.g. a laser log opened with another
    ``laser.yaml``), made by the first sensor of :data:`tslam.sensors.SENSORS` that claims it.

    ``relations`` (a path) overrides the relations that come with a named dataset. ``topics``
    (``scan_topic``, ``odom_topic``: :func:`tslam.logs.rosbag.read_laser_bag`'s keywords) names
    a ROS bag's topics; default ``/scan`` and ``/odom``. A bag in the whisker layout
    (``docs/rosbags.md``) opens as a whisker log.
    """
    from tslam import sensors
    from tslam.logs import relations as relations_io

    if isinstance(log, Source):
        return log
    rel = relations_io.read_relations(relations) if relations is not None else None
    if not isinstance(log, str | Path):
        options = sensors.OpenOptions("<memory>", noise_level, rel, max_steps, topics)
        return sensors.sensor_for(log, options)[1].open_log(log, options)
    path, shipped_rel = datasets.resolve(log)
    if topics and not datasets.is_rosbag(path):
        raise UsageError(f"{path} is not a ROS bag: topics apply to ROS bags only")
    if rel is None and shipped_rel is not None:
        rel = relations_io.read_relations(shipped_rel)
    options = sensors.OpenOptions(str(log), noise_level, rel, max_steps, topics)
    return sensors.sensor_for(path, options)[1].open_log(path, options)
