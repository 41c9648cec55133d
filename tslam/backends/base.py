"""The back-end protocol: what a back-end receives per step and what it reports.

A back-end is any class with this shape (no base class to inherit)::

    class Backend:
        Settings = MySettings            # optional: a pydantic model, one field per setting

        def __init__(self, context: RunContext, rng: numpy.random.Generator, **settings): ...
        def step(self, step: Step) -> numpy.ndarray: ...      # the online pose (3,) after it
        def smoothed(self) -> numpy.ndarray | None: ...       # optional: (N, 3) after all steps
        def map(self) -> GridMap | None: ...                  # optional: the final map
        def diagnostics(self) -> dict: ...                    # optional: JSON-able extras
        def covariance(self) -> numpy.ndarray: ...            # optional: (3, 3) of the online pose

The pipeline (:mod:`tslam.run`) builds it with :func:`make_backend`, which validates the
settings against ``Settings`` (unknown names and bad values are errors) and passes them as plain
keyword arguments, so a back-end never sees a config object. Then it calls ``step`` once per
step of the log, in order, and records the returned pose as the online estimate at that step.

Frames: ``Step.odometry`` is the motion from the previous step to this one, in the previous
step's frame (so dead reckoning is ``pose = compose(pose, step.odometry)``); ``contacts`` and
``free`` are points in the robot (head) frame of this step, metres. ``observation`` is the
sensor's own reading (:mod:`tslam.sensors`) for back-ends that model a sensor; every other
back-end reads ``contacts`` and ``free`` alone.
"""

from __future__ import annotations

import importlib
import os
import sys
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
import pydantic

from tslam.errors import UsageError

_EMPTY = np.zeros((0, 2))


@dataclass(frozen=True)
class GridMap:
    """A 2-D grid of contact probabilities.

    ``probability[iy, ix]`` is the probability that a whisker tip (or a beam end) in that cell
    reports a contact. Cell ``[0, 0]`` has its lower-left corner at ``origin`` (world metres);
    cells are ``resolution`` metres square, x along columns, y along rows.
    """

    probability: np.ndarray
    origin: np.ndarray
    resolution: float

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """``(xmin, xmax, ymin, ymax)`` for ``matplotlib.pyplot.imshow(..., origin='lower')``."""
        ny, nx = self.probability.shape
        x0, y0 = self.origin
        return (x0, x0 + nx * self.resolution, y0, y0 + ny * self.resolution)


@dataclass(frozen=True)
class Step:
    """One step of a log, as every back-end sees it."""

    index: int
    t: float  # seconds
    odometry: np.ndarray  # (3,) motion since the previous step, previous step's frame
    odometry_sigma: np.ndarray  # (3,) standard deviation of each odometry channel (m, m, rad)
    contacts: np.ndarray = field(default_factory=lambda: _EMPTY)  # (K, 2) sensed contacts
    free: np.ndarray = field(default_factory=lambda: _EMPTY)  # (M, 2) points sensed free
    deflection: np.ndarray | None = None  # (K,) contact strength, where the sensor gives one
    # the sensor's typed reading (tslam.sensors: WhiskerSweep, LaserScan), or None
    observation: Any = None
    extras: dict = field(default_factory=dict)  # annotations (scan odometry's match); unread


@dataclass(frozen=True)
class RunContext:
    """What a back-end may know before the first step."""

    sensor: str  # the name of the sensor that made the log (tslam.sensors.SENSORS)
    initial_pose: np.ndarray  # (3,) pose at step 0 (ground truth where known, else zeros)
    n_steps: int
    noise_level: float  # the paper's lambda
    odometry_sigma: np.ndarray  # (3,) nominal per-step odometry sigma at this noise level
    arena: Any = None  # the true world (tslam.robot.arena.Arena) where known; for localisation
    array: Any = None  # the whisker array (tslam.robot.array.WhiskerArray) for whisker logs
    sensor_range: float = 0.2  # metres: the farthest a contact can be from the head
    meta: dict = field(default_factory=dict)


@runtime_checkable
class Backend(Protocol):
    def step(self, step: Step) -> np.ndarray: ...


BUILTIN = {
    "dead-reckoning": "tslam.backends.dead_reckoning:DeadReckoning",
    "pf": "tslam.backends.particle_filter:ParticleFilter",
    "graph": "tslam.backends.pose_graph:PoseGraph",
    "scan-matching": "tslam.backends.scan_matching:ScanMatching",
}


def _import(module_name: str):
    """Import a back-end's module; a module in the working folder (``my_backend.py``) is found
    too, as ``python -m`` would find it, though the ``tslam`` script does not put it on the path."""
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        cwd = os.getcwd()
        top = module_name.split(".")[0]
        if cwd in sys.path or exc.name != top:
            raise
        sys.path.append(cwd)
        return importlib.import_module(module_name)


def resolve_backend(name: str) -> type:
    """A built-in name (``pf``, ``graph``, ``dead-reckoning``, ``scan-matching``) or
    ``package.module:Class``."""
    target = BUILTIN.get(name, name)
    if ":" not in target:
        raise UsageError(
            f"unknown method {name!r}: use one of {', '.join(BUILTIN)} or 'package.module:Class'"
        )
    module_name, _, attr = target.partition(":")
    try:
        module = _import(module_name)
    except ModuleNotFoundError as exc:
        raise UsageError(f"method {name!r}: cannot import module {module_name!r} ({exc})") from None
    cls = getattr(module, attr, None)
    if cls is None:
        raise UsageError(f"method {name!r}: module {module_name!r} has no {attr!r}")
    if not callable(getattr(cls, "step", None)):
        raise UsageError(f"method {name!r}: {target} has no step() method")
    return cls


def settings_model(cls: type) -> type[pydantic.BaseModel] | None:
    return getattr(cls, "Settings", None)


def validate_settings(name: str, cls: type, settings: dict | None) -> dict:
    """The effective settings: defaults filled in, values checked, unknown names refused."""
    settings = dict(settings or {})
    model = settings_model(cls)
    if model is None:
        return settings
    unknown = sorted(set(settings) - set(model.model_fields))
    if unknown:
        raise UsageError(
            f"method {name!r} has no setting {', '.join(map(repr, unknown))} "
            f"(its settings: {', '.join(sorted(model.model_fields))})"
        )
    try:
        return model(**settings).model_dump()
    except pydantic.ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err["loc"])
        raise UsageError(f"method {name!r}: setting {where!r}: {err['msg']}") from None


def make_backend(name: str, settings: dict | None, context: RunContext, rng: np.random.Generator):
    """Build a back-end by name with validated settings; returns ``(backend, settings)``."""
    cls = resolve_backend(name)
    effective = validate_settings(name, cls, settings)
    return cls(context, rng, **effective), effective
