"""A toy range sensor added to tslam in one module, as docs/adding_a_sensor.md describes.

The sensor: a ring of ``n_beams`` range finders on a robot's base (a low-resolution lidar,
or a ring of sonars with narrow beams), in a room of straight walls. The module holds what a
sensor needs: its log (:class:`RangeRingLog`, a file format, ``.ring``, and a simulator so the
test has ground truth), its geometry (ray casting, beam ends, free points), its source
(:func:`source`), which turns the log into what every back-end reads, a
:class:`tslam.sources.Source`, and the two functions of :mod:`tslam.sensors` (:func:`claims`,
:func:`open_log`). With its line in ``tslam.sensors.SENSORS`` ``tslam run --log room.ring``
runs it.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from tslam import geometry, odometry
from tslam.backends.base import RunContext, Step
from tslam.errors import FormatError, UsageError
from tslam.sensors.laser import LaserScan
from tslam.sources import Source

#: The room: walls as segments ((x0, y0), (x1, y1)), metres. A 6 m x 4 m room and a pillar.
WALLS = np.array(
    [
        [[-3.0, -2.0], [3.0, -2.0]],
        [[3.0, -2.0], [3.0, 2.0]],
        [[3.0, 2.0], [-3.0, 2.0]],
        [[-3.0, 2.0], [-3.0, -2.0]],
        [[0.8, -0.3], [1.4, -0.3]],
        [[1.4, -0.3], [1.4, 0.3]],
        [[1.4, 0.3], [0.8, 0.3]],
        [[0.8, 0.3], [0.8, -0.3]],
    ]
)


@dataclass
class RangeRingLog:
    """``N`` readings of a ring of ``B`` range finders.

    ``t (N,)`` s; ``ranges (N, B)`` m, ``inf`` where a beam met nothing within ``max_range``;
    ``angles (B,)`` rad, the beams' directions in the robot frame; ``odom_pose (N, 3)`` the
    robot's raw odometry poses; ``pose_gt (N, 3)`` its true poses (world frame).
    """

    t: np.ndarray
    ranges: np.ndarray
    angles: np.ndarray
    max_range: float
    odom_pose: np.ndarray
    pose_gt: np.ndarray
    range_sigma: float


def save(log: RangeRingLog, path) -> None:
    """Write ``log`` to ``path`` (a ``.ring`` file: a NumPy archive of its fields)."""
    with open(path, "wb") as f:
        np.savez(f, **asdict(log))


def load(path) -> RangeRingLog:
    """Read a ``.ring`` file; a file that is not one is a :class:`FormatError`."""
    try:
        with np.load(path) as data:
            fields = {k: data[k] for k in RangeRingLog.__dataclass_fields__}
    except (OSError, ValueError, KeyError) as exc:
        raise FormatError(path, f"not a range-ring log: {exc}") from None
    return RangeRingLog(
        **{
            **fields,
            "max_range": float(fields["max_range"]),
            "range_sigma": float(fields["range_sigma"]),
        }
    )


def ray_cast(origin, directions, walls=WALLS, max_range: float = np.inf) -> np.ndarray:
    """Distance ``(B,)`` from ``origin (2,)`` along unit ``directions (B, 2)`` to the nearest
    wall, ``inf`` if none is hit within ``max_range``."""
    p, r = np.asarray(origin, float), np.asarray(directions, float)
    a, s = walls[:, 0], walls[:, 1] - walls[:, 0]
    cross = r[:, None, 0] * s[None, :, 1] - r[:, None, 1] * s[None, :, 0]  # (B, S)
    d = a[None] - p[None, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (d[..., 0] * s[None, :, 1] - d[..., 1] * s[None, :, 0]) / cross
        u = (d[..., 0] * r[:, None, 1] - d[..., 1] * r[:, None, 0]) / cross
    hit = (np.abs(cross) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1)
    dist = np.where(hit, t, np.inf).min(axis=1)
    return np.where(dist <= max_range, dist, np.inf)


def beam_ends(ranges, angles) -> np.ndarray:
    """End points ``(B, 2)`` of beams of ``ranges`` at ``angles``, robot frame."""
    return np.stack([ranges * np.cos(angles), ranges * np.sin(angles)], -1)


def free_points(ranges, angles, max_range: float, spacing: float = 0.25) -> np.ndarray:
    """Points ``(M, 2)`` along each beam up to 0.15 m short of its end (or to ``max_range``
    where it met nothing), ``spacing`` apart: the space the beam crossed."""
    reach = np.where(np.isfinite(ranges), ranges - 0.15, max_range)
    d = np.arange(spacing, max_range + 1e-9, spacing)
    beam, k = np.nonzero(d[None, :] <= reach[:, None])
    return np.stack([d[k] * np.cos(angles[beam]), d[k] * np.sin(angles[beam])], -1)


def simulate(n_steps: int = 240, n_beams: int = 36, seed: int = 0) -> RangeRingLog:
    """The robot drives twice round the pillar on an ellipse; odometry drifts (5 % in distance,
    2 % in turn, a small steady bias in heading), ranges have 1 cm noise."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 4 * np.pi, n_steps)
    x, y = 0.6 + 1.9 * np.cos(s), 1.3 * np.sin(s)
    heading = np.arctan2(1.3 * np.cos(s), -1.9 * np.sin(s))
    gt = np.stack([x, y, heading], -1)
    true_inc = odometry.increments(gt)
    noise = rng.normal(size=true_inc.shape) * [0.05, 0.02, 0.02] * np.abs(true_inc)
    noisy = true_inc + noise + [0.0, 0.0, 0.004]
    noisy[0] = 0.0
    odom = odometry.dead_reckoning(np.zeros(3), noisy)
    angles = np.linspace(-np.pi, np.pi, n_beams, endpoint=False)
    max_range, sigma = 5.0, 0.01
    ranges = np.empty((n_steps, n_beams))
    for i, pose in enumerate(gt):
        world = pose[2] + angles
        true = ray_cast(pose[:2], np.stack([np.cos(world), np.sin(world)], -1), max_range=max_range)
        ranges[i] = true + rng.normal(size=n_beams) * sigma
    return RangeRingLog(
        t=np.arange(n_steps) * 0.2,
        ranges=ranges,
        angles=angles,
        max_range=max_range,
        odom_pose=odom,
        pose_gt=gt,
        range_sigma=sigma,
    )


#: Per-back-end defaults for this sensor (a source carries them; tslam.run applies them).
BACKEND_SETTINGS = {
    "pf": {
        "n_particles": 30,
        "resample": "neff",
        "extent_m": 10.0,
        "resolution_m": 0.05,
        "p_prior": 0.3,
        "r_blob": 0.05,
        "free_strength": 0.4,
        "free_weight": 1.0,
        "likelihood_floor": 0.05,
    },
}


def source(
    log: RangeRingLog,
    name: str = "toy-range-ring",
    relations=None,
    max_steps: int | None = None,
    odometry_sigma=(0.03, 0.03, 0.02),
) -> Source:
    """The log as a :class:`tslam.sources.Source`: one step per reading of the ring."""
    n = len(log.t) if max_steps is None else min(max_steps, len(log.t))
    inc = odometry.increments(log.odom_pose[:n])
    sigma = np.asarray(odometry_sigma, dtype=float)
    context = RunContext(
        sensor="range-ring",
        initial_pose=log.pose_gt[0].copy(),
        n_steps=n,
        noise_level=1.0,
        odometry_sigma=sigma,
        sensor_range=log.max_range,
        meta={"log": name, "backend_settings": BACKEND_SETTINGS},
    )

    def make_steps() -> Iterator[Step]:
        for i in range(n):
            r = log.ranges[i]
            hit = np.isfinite(r)
            contacts = beam_ends(r[hit], log.angles[hit])
            # A range scan: the particle filter's one-sided blob starts at its mount, scan
            # odometry matches its points.
            scan = LaserScan(r, log.angles, hit, np.zeros(3), contacts)
            yield Step(
                index=i,
                t=float(log.t[i]),
                odometry=inc[i],
                odometry_sigma=sigma,
                contacts=contacts,
                free=free_points(r, log.angles, log.max_range),
                observation=scan,
            )

    initial = log.pose_gt[0]
    input_poses = odometry.dead_reckoning(initial, inc)
    return Source(
        name=name,
        t=log.t[:n].copy(),
        odometry_input=inc,
        input_poses=input_poses,
        context=context,
        make_steps=make_steps,
        ground_truth=log.pose_gt[:n].copy(),
        relations=relations,
    )


def claims(log, options) -> bool:
    """A :class:`RangeRingLog`, or a ``.ring`` file."""
    return isinstance(log, RangeRingLog) or (isinstance(log, Path) and log.suffix == ".ring")


def open_log(log, options) -> Source:
    """The source of a log :func:`claims` accepts (a real sensor: no noise level to set)."""
    if options.noise_level not in (None, 1.0):
        raise UsageError("a range-ring log has no noise level to set")
    if isinstance(log, Path):
        log = load(log)
    return source(log, options.name, options.relations, options.max_steps)


def contacts_in_world(log: RangeRingLog, i: int) -> np.ndarray:
    """Reading ``i``'s contacts placed by the true pose: they should lie on the walls."""
    r = log.ranges[i]
    hit = np.isfinite(r)
    return geometry.transform_points(log.pose_gt[i], beam_ends(r[hit], log.angles[hit]))
