"""The whisker array: its observation (one whisk's :class:`WhiskerSweep`), the shafts' geometry,
and its source (docs/definitions.md section 4).

The odometry model is fitted on the log itself (as the paper does) when it has ground truth;
the input motion is the paper's eq. (1) mix at the noise level ``lambda``, with noise statistic
``lambda sigma``. Step ``n`` carries the estimated contacts of the whiskers that touched
something, the 10 swept tip points of those that did not, and the whole sweep.

Logs: a whisker log (``.npz``, :mod:`tslam.logs.whisker`), a ROS bag in the whisker layout
(docs/rosbags.md), or a :class:`~tslam.logs.whisker.WhiskerLog` in memory.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tslam import datasets, odometry
from tslam.backends.base import RunContext, Step
from tslam.errors import UsageError
from tslam.sources import Source


@dataclass(frozen=True)
class WhiskerSweep:
    """One whisk of a whisker array, head frame, metres.

    ``tips (W, S, 2)``: each whisker's tip at the ``S`` samples of its sweep, the last one at
    the contact where it touched; ``contact (W,)`` bool: the whisker touched something (in the
    order of ``Step.contacts``); ``bases (W, 2)`` and ``lengths (W,)``: the shafts, from base to
    tip, and their lengths in the floor plane.
    """

    tips: np.ndarray
    contact: np.ndarray
    bases: np.ndarray
    lengths: np.ndarray


def shaft_points(
    sweep: WhiskerSweep, fractions, pressed_deg: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points along the shafts: ``(W, S, F, 2)`` head frame, each whisker's shaft at each of
    its ``S`` sweep samples at ``fractions`` of the way from its base to its tip; ``(W, S)``
    which samples were swept free; and ``(W,)`` which touching whiskers were *pressed*: their
    sweep spans under ``pressed_deg`` degrees (first to last tip, seen from the base), so they
    touched from the start of it (the simulator then reports the contact at the start angle and
    every sample of the sweep lies at or in the surface). Swept free: every sample but a
    touching whisker's last (the contact), and none of a pressed whisker's."""
    tips = np.asarray(sweep.tips, dtype=float)
    hit = np.asarray(sweep.contact, dtype=bool)
    base = np.asarray(sweep.bases, dtype=float)
    f = np.asarray(fractions, dtype=float)
    pts = base[:, None, None, :] + (tips[:, :, None, :] - base[:, None, None, :]) * f[:, None]
    first, last = tips[:, 0] - base, tips[:, -1] - base
    span = np.abs(
        np.arctan2(first[:, 0] * last[:, 1] - first[:, 1] * last[:, 0], np.sum(first * last, 1))
    )
    pressed = hit & (span < np.radians(pressed_deg))
    swept = np.ones(tips.shape[:2], dtype=bool)
    swept[hit, -1] = False
    swept[pressed] = False
    return pts, swept, pressed


def contacts_from_deflection(
    sweep: WhiskerSweep, contacts: np.ndarray, deflection: np.ndarray, overshoot_rad: float
) -> np.ndarray:
    """Contacts ``(K, 2)`` moved from the whisker tip to the radial distance their bending
    implies.

    A whisker whose base turns on by ``overshoot_rad`` after contact bends by about
    ``overshoot * l / r`` (``l`` its floor length, ``r`` the base-to-contact distance), so
    ``r = l * overshoot / deflection`` (clipped to ``[0, l]``); the contact is put at ``r``
    along the line from the base to the tip. ``deflection (K,)`` belongs to the touching
    whiskers in order; where the counts disagree the contacts are returned unchanged.
    """
    hit = np.asarray(sweep.contact, dtype=bool)
    bases = np.asarray(sweep.bases, dtype=float)[hit]
    length = np.asarray(sweep.lengths, dtype=float)[hit]
    deflection = np.asarray(deflection, dtype=float).reshape(-1)
    if len(bases) != len(contacts) or len(deflection) != len(contacts):
        return contacts
    d = contacts - bases
    norm = np.hypot(d[:, 0], d[:, 1])
    r = np.where(deflection > 0, length * overshoot_rad / np.maximum(deflection, 1e-12), length)
    r = np.minimum(r, norm)
    scale = np.where(norm > 0, r / np.maximum(norm, 1e-12), 1.0)
    return bases + d * scale[:, None]


def contact_origins(sweep: WhiskerSweep, n_contacts: int, side: str = "beyond") -> np.ndarray:
    """Where each of ``n_contacts`` contacts was approached from, ``(K, 2)`` head frame:
    ``"beyond"``, the touching whisker's base; ``"ahead"``, the last free sample of its sweep
    before the contact (the tip was moving from there). Zeros where the sweep does not match
    the contacts (another count, or a sweep of one sample)."""
    hit = np.asarray(sweep.contact, dtype=bool)
    origin = np.zeros((n_contacts, 2))
    if side == "ahead":
        tips = np.asarray(sweep.tips, dtype=float)[hit]
        if len(tips) == n_contacts and tips.shape[1] >= 2:
            origin = tips[:, -2]
    else:
        bases = np.asarray(sweep.bases, dtype=float)[hit]
        if len(bases) == n_contacts:
            origin = bases
    return origin


def source(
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
        sensor="whisker",
        initial_pose=initial.copy(),
        n_steps=n,
        noise_level=noise_level,
        odometry_sigma=sigma,
        arena=arena,
        array=log.array,
        sensor_range=float(log.array.floor_length.max()),
        meta={"log": name},
    )
    bases = np.asarray(log.array.base, dtype=float)[:, :2]
    lengths = np.asarray(log.array.floor_length, dtype=float)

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
                observation=WhiskerSweep(log.sweep_tips[i], hit, bases, lengths),
            )

    if relations is None and log.has_ground_truth:
        from tslam.logs.relations import relations_from_ground_truth

        relations = relations_from_ground_truth(log.t, log.pose_gt)
    return Source(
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


def claims(log, options) -> bool:
    """A :class:`~tslam.logs.whisker.WhiskerLog`, a whisker log file (``.npz``), or a ROS bag
    in the whisker layout (when no laser topics are named)."""
    from tslam.logs import whisker

    if not isinstance(log, Path):
        return isinstance(log, whisker.WhiskerLog)
    if datasets.is_whisker_log(log):
        return True
    if datasets.is_rosbag(log) and not options.topics:
        from tslam.logs import rosbag

        return rosbag.has_whisker_layout(log)
    return False


def open_log(log, options) -> Source:
    """The source of a log :func:`claims` accepts, at ``options.noise_level`` (None: 1)."""
    lam = 1.0 if options.noise_level is None else options.noise_level
    if isinstance(log, Path) and datasets.is_whisker_log(log):
        from tslam.logs import whisker

        log = whisker.load(log)
    elif isinstance(log, Path):
        from tslam.logs import rosbag

        log = rosbag.read_whisker_bag(log)
    return source(log, lam, options.name, options.max_steps, options.relations)
