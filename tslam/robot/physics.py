"""The physics of one whisk, and of moving the head between whisks, in 2-D (docs/definitions.md, sections 2-3).

A whisk (the paper's section II-A): the head is still at ``pose``; every whisker sweeps its angle
``a`` from ``-sweep`` (retracted) to ``+sweep`` (protracted) and stops at its first contact
(active touch). The floor projection of whisker ``i`` at angle ``a`` is the segment from its base
``b_i`` to ``b_i + l_i (cos(y), sin(y))``, ``y = rest_i + p_i a``, ``l_i`` the floor length and
``p_i`` the array's protraction sign (-1 on the left), so both sides sweep from back to front. Contact is
computed exactly against the arena (:meth:`tslam.robot.arena.Arena.first_hit`): the sweep is
sampled at ``n_samples`` angles, the first sample whose shaft enters solid space brackets the
contact, and ``n_rounds`` rounds of ``n_refine`` samples inside the bracket narrow it to
``2 sweep / (n_samples - 1) / (n_refine + 1)**n_rounds`` (0.01 deg, 0.03 mm at the tip, with the
defaults). A head farther than :func:`reach` from all solid space skips the search. An obstacle that enters and leaves the sweep between two samples
(thinner than ~2.5 deg of arc, 7 mm at the tip of the longest whisker) can be missed.

What is logged per whisker (head frame of the whisk, metres):

- ``contact_true``: where the shaft first meets the obstacle at the contact angle (the point of
  the shaft nearest the base that touches it; the tip when the tip makes the contact).
- ``contact_est``: the robot's estimate, the whisker tip at the *measured* contact angle (the
  true angle plus Gaussian angle noise, ``angle_sigma_deg``). It lies on or beyond the obstacle.
- ``sweep_tips``: 10 tip positions at angles evenly spaced from ``-sweep`` to the measured end
  angle (the contact angle, or ``+sweep``); the last is ``contact_est`` where there is a contact.
- ``deflection``: radians of shaft bend at the base. Model: the motor runs on for a reaction
  latency after contact, an ``overshoot_deg`` of base rotation; the shaft, held at the contact,
  bends by that rotation times ``l / r`` (``r`` the base-to-contact distance along the floor
  projection: a contact near the base bends the shaft more), capped at ``l / r = 5``, times a
  log-normal sensor noise of ``deflection_sigma`` (relative).

Sensor noise (:class:`SensorNoise`, defaults documented there): angle noise; missed contacts (a
whisker that stops on an obstacle but reports no contact; its sweep tips still end where it
stopped, and its truth is NaN, as the log format wants); spurious contacts (a free whisker that
reports a contact at a random angle; ``contact_true`` then equals ``contact_est``: there is
nothing there). Both kinds are flagged in :class:`Whisk` so the simulator can list them.

The head: a set of circles in the head frame (the array's ``meta.footprint_m``, else one circle
round the whisker bases) that must never enter solid space. :func:`path_is_free` checks the whole
swept path of a motion, not only its end.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from tslam import geometry
from tslam.robot.arena import Arena
from tslam.robot.array import WhiskerArray

N_TIPS = 10


@dataclass(frozen=True)
class SensorNoise:
    """Sensor noise of the whisker array. Defaults are ours (the paper gives none):

    - ``angle_sigma_deg = 1.0``: standard deviation of the measured whisker angle at contact
      (Shrewbot's whisker angle is read from a Hall-effect encoder; 1 deg is 2.8 mm at the tip
      of the longest whisker).
    - ``p_miss = 0.02``: probability that a true contact is not reported.
    - ``p_spurious = 0.002``: probability, per whisker and whisk without contact, of a reported
      contact where there is nothing (vibration, the whisker brushing the floor).
    - ``deflection_sigma = 0.1``: relative (log-normal) noise on the deflection magnitude.
    - ``overshoot_deg = 3.0``: base rotation after contact before the protraction stops.
    """

    angle_sigma_deg: float = 1.0
    p_miss: float = 0.02
    p_spurious: float = 0.002
    deflection_sigma: float = 0.1
    overshoot_deg: float = 3.0

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def noiseless(cls) -> SensorNoise:
        return cls(angle_sigma_deg=0.0, p_miss=0.0, p_spurious=0.0, deflection_sigma=0.0)


@dataclass(frozen=True)
class Whisk:
    """One whisk's observations, head frame of the whisk. ``W`` whiskers."""

    contact: np.ndarray  # (W,) bool, as reported
    contact_est: np.ndarray  # (W, 2) tip at the measured contact angle; NaN without contact
    contact_true: np.ndarray  # (W, 2) true contact point; NaN without contact
    sweep_tips: np.ndarray  # (W, 10, 2)
    deflection: np.ndarray  # (W,) radians, 0 without contact
    missed: np.ndarray  # (W,) bool: touched something, reported nothing
    spurious: np.ndarray  # (W,) bool: reported a contact, touched nothing


def _shafts(array, pose, angles):
    """World segments ``(p0, p1)``, each ``(W, ..., 2)``, of the floor-projected shafts at
    whisker angles ``(W, ...)``."""
    angles = np.asarray(angles, float)
    extra = (1,) * (angles.ndim - 1)
    base = geometry.transform_points(pose, array.base[:, :2]).reshape((-1,) + extra + (2,))
    yaw = (
        pose[2]
        + array.rest_yaw.reshape((-1,) + extra)
        + array.protraction.reshape((-1,) + extra) * angles
    )
    length = array.floor_length.reshape((-1,) + extra)
    p1 = base + length[..., None] * np.stack([np.cos(yaw), np.sin(yaw)], -1)
    return np.broadcast_to(base, p1.shape), p1


def tip_positions(array: WhiskerArray, angles) -> np.ndarray:
    """Head-frame tip positions ``(W, ..., 2)`` at whisker angles ``(W, ...)`` (radians)."""
    angles = np.asarray(angles, float)
    extra = (1,) * (angles.ndim - 1)
    yaw = array.rest_yaw.reshape((-1,) + extra) + array.protraction.reshape((-1,) + extra) * angles
    length = array.floor_length.reshape((-1,) + extra)
    base = array.base[:, :2].reshape((-1,) + extra + (2,))
    return base + length[..., None] * np.stack([np.cos(yaw), np.sin(yaw)], -1)


def contact_angles(
    arena: Arena,
    array: WhiskerArray,
    pose,
    n_samples: int = 41,
    n_refine: int = 15,
    n_rounds: int = 2,
) -> tuple[np.ndarray, np.ndarray]:
    """The noiseless whisk: first contact angle of each whisker and the true contact point.

    Returns ``angle`` ``(W,)`` (radians about the rest yaw; NaN where the whisker sweeps free)
    and ``point`` ``(W, 2)`` (world frame; NaN likewise). A whisker already touching at
    ``-sweep`` has its contact at ``-sweep``.
    """
    pose = np.asarray(pose, float)
    w = array.n_whiskers
    angle = np.full(w, np.nan)
    point = np.full((w, 2), np.nan)
    solids = arena.near(pose[:2], reach(array))
    if solids.empty:
        return angle, point
    u = np.linspace(-1.0, 1.0, n_samples)
    angles = array.sweep[:, None] * u[None, :]  # (W, K)
    p0, p1 = _shafts(array, pose, angles)
    hit = solids.first_hit(p0, p1) <= 1.0  # (W, K)
    touched = hit.any(1)
    if not touched.any():
        return angle, point
    idx = np.flatnonzero(touched)
    k = hit[idx].argmax(1)
    hi = angles[idx, k]
    lo = np.where(k > 0, angles[idx, np.maximum(k - 1, 0)], hi)
    sub = _SubArray(array, idx)
    # Refine the bracket [lo (free), hi (touching)] by sampling it n_refine times per round.
    v = np.linspace(0.0, 1.0, n_refine + 2)[1:-1]
    for _ in range(n_rounds):
        trial = lo[:, None] + (hi - lo)[:, None] * v[None, :]
        q0, q1 = _shafts(sub, pose, trial)
        inside = solids.first_hit(q0, q1) <= 1.0
        first = np.where(inside.any(1), inside.argmax(1), n_refine)
        rows = np.arange(len(idx))
        hi = np.where(first < n_refine, trial[rows, np.minimum(first, n_refine - 1)], hi)
        lo = np.where(first > 0, trial[rows, np.maximum(first - 1, 0)], lo)
    q0, q1 = _shafts(sub, pose, hi)
    t = np.minimum(solids.first_hit(q0, q1), 1.0)
    angle[idx] = hi
    point[idx] = q0 + t[:, None] * (q1 - q0)
    return angle, point


def reach(array: WhiskerArray) -> float:
    """The farthest any whisker reaches from the head origin on the floor, metres."""
    return float(np.max(np.hypot(*array.base[:, :2].T) + array.floor_length))


class _SubArray:
    """The columns of a whisker array that :func:`_shafts` reads, for a subset of whiskers."""

    def __init__(self, array: WhiskerArray, idx):
        self.base = array.base[idx]
        self.rest_yaw = array.rest_yaw[idx]
        self.protraction = array.protraction[idx]
        self.floor_length = array.floor_length[idx]


def whisk(
    arena: Arena,
    array: WhiskerArray,
    pose,
    rng: np.random.Generator,
    noise: SensorNoise = SensorNoise(),
    n_samples: int = 41,
    n_refine: int = 15,
    n_rounds: int = 2,
) -> Whisk:
    """One whisk at ``pose`` (world, ``(3,)``) with sensor noise; see the module docstring."""
    pose = np.asarray(pose, float)
    w = array.n_whiskers
    angle_true, point_world = contact_angles(arena, array, pose, n_samples, n_refine, n_rounds)
    touched = np.isfinite(angle_true)
    # Draw every random number for every whisker, so the stream does not depend on contacts.
    angle_noise = rng.normal(0.0, np.radians(noise.angle_sigma_deg), w)
    miss_draw = rng.random(w)
    spur_draw = rng.random(w)
    spur_u = rng.uniform(-1.0, 1.0, w)
    defl_noise = rng.normal(0.0, 1.0, w)

    missed = touched & (miss_draw < noise.p_miss)
    spurious = ~touched & (spur_draw < noise.p_spurious)
    contact = (touched & ~missed) | spurious

    stop = np.where(touched, angle_true, array.sweep)  # where the whisker physically stopped
    measured = np.where(
        touched & ~missed, np.clip(angle_true + angle_noise, -array.sweep, array.sweep), stop
    )
    measured = np.where(spurious, spur_u * array.sweep, measured)
    frac = np.linspace(0.0, 1.0, N_TIPS)
    tip_angles = -array.sweep[:, None] + (measured + array.sweep)[:, None] * frac[None, :]
    sweep_tips = tip_positions(array, tip_angles)

    contact_est = np.where(contact[:, None], sweep_tips[:, -1], np.nan)
    true_head = geometry.ominus(np.column_stack([np.nan_to_num(point_world), np.zeros(w)]), pose)[
        :, :2
    ]
    contact_true = np.where((touched & ~missed)[:, None], true_head, np.nan)
    contact_true = np.where(spurious[:, None], contact_est, contact_true)

    r = np.hypot(*(true_head - array.base[:, :2]).T)
    ratio = np.clip(array.floor_length / np.maximum(r, 1e-9), 1.0, 5.0)
    ratio = np.where(spurious, 1.0, ratio)
    deflection = (
        np.radians(noise.overshoot_deg) * ratio * np.exp(noise.deflection_sigma * defl_noise)
    )
    deflection = np.where(contact, deflection, 0.0)
    return Whisk(contact, contact_est, contact_true, sweep_tips, deflection, missed, spurious)


# ---------------------------------------------------------------- the head's footprint
def footprint(array: WhiskerArray, margin: float = 0.005) -> np.ndarray:
    """The head's solid floor projection as circles ``(F, 3)``: ``x, y, r`` in the head frame.

    From ``array.meta["footprint_m"]`` if given, else one circle round the whisker bases'
    floor projections (``margin`` beyond the farthest).
    """
    given = array.meta.get("footprint_m")
    if given is not None:
        return np.asarray(given, float).reshape(-1, 3)
    base = array.base[:, :2]
    centre = base.mean(0)
    r = np.hypot(*(base - centre).T).max() + margin
    return np.array([[centre[0], centre[1], r]])


def pose_is_free(arena: Arena, circles: np.ndarray, poses, gap: float = 0.0) -> np.ndarray:
    """``(...)`` bool: at each pose ``(..., 3)`` every footprint circle is at least ``gap`` m
    clear of solid space."""
    poses = np.asarray(poses, float)
    centres = geometry.transform_points(poses[..., None, :], circles[:, :2])
    return (arena.clearance(centres) >= circles[:, 2] + gap).all(-1)


def interpolate_motion(pose, motion, step_m: float = 0.005, step_rad: float = 0.02) -> np.ndarray:
    """Poses ``(M, 3)`` along a head motion ``motion`` (``(3,)``, in the frame of ``pose``):
    translation and rotation together, linearly, at most ``step_m`` and ``step_rad`` apart.
    The first row is ``pose``, the last ``pose (+) motion``."""
    pose = np.asarray(pose, float)
    motion = np.asarray(motion, float)
    n = int(max(1, np.ceil(max(np.hypot(*motion[:2]) / step_m, abs(motion[2]) / step_rad))))
    f = np.linspace(0.0, 1.0, n + 1)[:, None]
    return geometry.compose(pose, f * motion)


def path_free_fraction(
    arena,
    circles: np.ndarray,
    pose,
    motion,
    gap: float = 0.002,
    step_m: float = 0.005,
    step_rad: float = 0.02,
    stop_gap: float = 0.0,
) -> float:
    """The largest fraction ``f`` in [0, 1] of a head motion such that the swept path from
    ``pose`` to ``pose (+) f motion`` keeps the footprint out of solid space (1 if the whole
    path is free, 0 if not even the first step is; ``arena`` may be an :class:`Arena` or its
    :meth:`Arena.near` subset).

    The path is sampled by :func:`interpolate_motion`; between two samples any footprint
    circle's centre moves at most ``delta = step + reach * step_rad`` (``reach`` its distance
    from the head origin), so demanding a clearance of ``r + delta / 2 + gap`` at both samples
    guarantees the continuous path between them is free (every point between two samples is
    within ``delta / 2`` of one of them). ``f`` is the last sample before the first violation
    at which, moreover, every circle is at least ``stop_gap`` clear (a place to stop short).
    """
    poses = interpolate_motion(pose, motion, step_m, step_rad)
    n = len(poses) - 1
    d = geometry.ominus(poses[1], poses[0])
    reach = np.hypot(circles[:, 0], circles[:, 1])
    delta = np.hypot(d[0], d[1]) + reach * abs(d[2])
    centres = geometry.transform_points(poses[:, None, :], circles[:, :2])
    margin = arena.clearance(centres) - circles[:, 2]
    ok = (margin >= delta / 2 + gap).all(-1)
    if ok.all():
        return 1.0
    first_bad = int(np.argmin(ok))
    stops = np.flatnonzero((margin[:first_bad] >= stop_gap).all(-1))
    return stops[-1] / n if len(stops) else 0.0


def escape_direction(arena, circles: np.ndarray, pose, eps: float = 1e-4) -> np.ndarray:
    """Unit vector (head frame) along which the footprint circle nearest to solid space gains
    clearance fastest (the clearance gradient at its centre)."""
    centres = geometry.transform_points(pose, circles[:, :2])
    worst = centres[np.argmin(arena.clearance(centres) - circles[:, 2])]
    probe = worst + np.array([[eps, 0.0], [-eps, 0.0], [0.0, eps], [0.0, -eps]])
    c = arena.clearance(probe)
    grad = np.array([c[0] - c[1], c[2] - c[3]])
    norm = np.hypot(*grad)
    if norm == 0:
        return np.array([-1.0, 0.0])
    ct, st = np.cos(pose[2]), np.sin(pose[2])
    gx, gy = grad / norm
    return np.array([ct * gx + st * gy, -st * gx + ct * gy])


def path_is_free(arena, circles: np.ndarray, pose, motion, **kwargs) -> bool:
    """Whether the whole swept path of a head motion is free (:func:`path_free_fraction`)."""
    return path_free_fraction(arena, circles, pose, motion, **kwargs) >= 1.0
