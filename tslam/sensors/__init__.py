"""Sensors: each turns its logs into a :class:`tslam.sources.Source` for the back-ends.

One module per sensor (:mod:`tslam.sensors.whisker`, :mod:`tslam.sensors.laser`) holds its
typed observation (what :attr:`Step.observation <tslam.backends.base.Step.observation>` carries:
a :class:`~tslam.sensors.whisker.WhiskerSweep`, a :class:`~tslam.sensors.laser.LaserScan`), its
geometry and its source. A sensor module has two functions::

    def claims(log, options: OpenOptions) -> bool: ...   # a Path, or a log object in memory
    def open_log(log, options: OpenOptions) -> Source: ...

:data:`SENSORS` lists the modules; :func:`tslam.sources.open_source` asks them in order and
opens a log with the first that claims it. Adding a sensor is a module and one line here
(docs/adding_a_sensor.md).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

from tslam.errors import UsageError

#: Sensor name -> its module, asked in this order whether it reads a log. The laser comes last:
#: it takes any other file as a CARMEN log (a CARMEN log has no fixed suffix).
SENSORS = {
    "whisker": "tslam.sensors.whisker",
    "laser": "tslam.sensors.laser",
}


@dataclass(frozen=True)
class OpenOptions:
    """How :func:`tslam.sources.open_source` was asked to open a log."""

    name: str  # the log's name in results: the dataset name or path given, "<memory>" for objects
    noise_level: float | None = 1.0  # the paper's lambda; None: the sensor's default
    relations: object = None  # tslam.logs.relations.Relations to score against, or None
    max_steps: int | None = None  # only the first steps of the log
    topics: dict | None = None  # a ROS bag's topics (tslam.logs.rosbag.read_laser_bag's keywords)


def sensor_for(log: Path | object, options: OpenOptions) -> tuple[str, ModuleType]:
    """``(name, module)`` of the first sensor in :data:`SENSORS` that claims ``log``."""
    for name, module_name in SENSORS.items():
        module = importlib.import_module(module_name)
        if module.claims(log, options):
            return name, module
    what = log if isinstance(log, Path) else f"a {type(log).__name__} object"
    raise UsageError(f"no sensor reads {what} (sensors: {', '.join(SENSORS)})")
