"""The whisker-robot simulator: an arena, a whisker array and a behaviour to a whisker log.

Each whisk ``n`` (docs/definitions.md, sections 2-4):

1. the head is still at the true pose ``pose_gt[n]``; every whisker whisks once
   (:func:`tslam.robot.physics.whisk`: exact contacts, sensor noise);
2. the behaviour picks a head motion from what was sensed (:mod:`tslam.robot.behaviour`); it is
   bounded like a neck and a body and made safe along its whole swept path
   (:func:`tslam.robot.behaviour.feasible_motion`), giving ``pose_gt[n + 1]``;
3. after the run, the raw odometry of each increment is drawn from the paper's odometry model
   (section II-E, :func:`raw_odometry`), with systematic gains and Gaussian noise.

Time: whisk ``n`` ends at ``t[n] = sum of periods``, each period ``whisk_period_s`` (1.3 s:
2857 whisks in 62 minutes, as the paper's dataset) times ``1 + period_jitter * N(0, 1)``.

Randomness: one ``numpy.random.default_rng(seed)`` spawns independent streams for the sensor,
the behaviour, the odometry and the timing, so the same (arena, array, behaviour, settings,
seed, n_whisks) gives the same log, byte for byte (:func:`tslam.logs.whisker.save` is
deterministic), and changing one stream's consumer leaves the others alone.

The log's ``meta`` carries everything needed to read it alone: ``meta["arena"]`` (the arena's
file form, so a back-end can rasterise the true map: ``Arena.from_dict(meta["arena"])``),
``meta["simulator"]`` (the settings, seed, behaviour and its settings, the versions),
``meta["odometry_model"]`` (the generating gains, sigmas and relative sigmas),
``meta["sensor_events"]`` (``[whisk, whisker]`` pairs of missed and spurious contacts) and
``meta["motions"]`` (how often each fallback of the motion planner was used).
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from tslam import geometry, odometry
from tslam.errors import TslamError, UsageError
from tslam.logs import whisker as whisker_log
from tslam.robot import physics
from tslam.robot.arena import Arena, load_arena
from tslam.robot.array import WhiskerArray, load_array
from tslam.robot.behaviour import MotionLimits, feasible_motion, make_behaviour

log = logging.getLogger(__name__)

#: Generating odometry gains ``G`` (x forward, y left, theta), ``dPsi_GT = G dPsi_OD' + Gamma``.
#: The paper does not publish its fitted gains; these are plausible systematic errors of a few
#: per cent (an under-reading forward channel, an over-reading lateral one, a turning channel
#: that reads 8 % high).
ODOMETRY_GAIN = (1.05, 0.93, 0.92)
#: Generating noise, relative to the RMS true increment of each channel over the run: the
#: paper's 9 %, 7 %, 4 % on (u, v, phi), i.e. 7 % on x, 9 % on y, 4 % on theta here.
ODOMETRY_RELATIVE_SIGMA = (0.07, 0.09, 0.04)
#: The two odometry noise models: ``per-whisk`` (:func:`raw_odometry`, a fixed sigma per whisk
#: whatever the motion; the default, and the model of the three original arenas) and ``motion``
#: (:func:`motion_odometry`, noise that grows with the distance and the angle moved).
ODOMETRY_MODELS = ("per-whisk", "motion")
#: Shrewbot's calibration of the motion model, ``(alpha1, alpha2, alpha3, alpha4)`` of Thrun et
#: al.: rotation variance per squared rotation (rad^2/rad^2) and per squared translation
#: (rad^2/m^2), translation variance per squared translation (m^2/m^2) and per squared rotation
#: (m^2/rad^2). How it was found is in docs/simulator.md ("Calibrating the robot").
SHREWBOT_ALPHA = (0.0015, 0.15, 0.0, 1.5e-5)


@dataclass(frozen=True)
class SimulatorSettings:
    """Every setting of a simulation, with its default (see the module docstrings)."""

    whisk_period_s: float = 1.3
    period_jitter: float = 0.03
    sensor_noise: physics.SensorNoise = field(default_factory=physics.SensorNoise)
    motion_limits: MotionLimits = field(default_factory=MotionLimits)
    odometry_gain: tuple[float, float, float] = ODOMETRY_GAIN
    odometry_relative_sigma: tuple[float, float, float] = ODOMETRY_RELATIVE_SIGMA
    n_samples: int = 41
    n_refine: int = 15
    n_rounds: int = 2
    start: tuple[float, float, float] | None = None  # x, y (m), theta (rad); else the arena's
    behaviour_settings: dict = field(default_factory=dict)
    odometry_model: str | None = None  # "per-whisk" or "motion"; None: the arena's choice
    odometry_alpha: tuple[float, float, float, float] | None = None  # None: the arena's, else
    # SHREWBOT_ALPHA

    @classmethod
    def from_options(cls, **options) -> SimulatorSettings:
        """Settings from keyword options; nested settings may be given as dicts."""
        known = {f.name for f in fields(cls)}
        unknown = set(options) - known
        if unknown:
            raise UsageError(
                f"unknown simulator settings {sorted(unknown)} (known: {', '.join(sorted(known))})"
            )
        opts = dict(options)
        try:
            if isinstance(opts.get("sensor_noise"), dict):
                opts["sensor_noise"] = physics.SensorNoise(**opts["sensor_noise"])
            if isinstance(opts.get("motion_limits"), dict):
                opts["motion_limits"] = MotionLimits(**opts["motion_limits"])
        except TypeError as exc:
            raise UsageError(f"simulator settings: {exc}") from None
        model = opts.get("odometry_model")
        if model is not None and model not in ODOMETRY_MODELS:
            raise UsageError(f"odometry_model {model!r}: use one of {', '.join(ODOMETRY_MODELS)}")
        alpha = opts.get("odometry_alpha")
        if alpha is not None:
            opts["odometry_alpha"] = _alpha(alpha, "odometry_alpha")
        for key in ("odometry_gain", "odometry_relative_sigma", "start"):
            if opts.get(key) is not None:
                opts[key] = tuple(float(v) for v in opts[key])
        return cls(**opts)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["start"] = None if self.start is None else list(self.start)
        d["odometry_gain"] = list(self.odometry_gain)
        d["odometry_relative_sigma"] = list(self.odometry_relative_sigma)
        # Left out when unset, so that logs made before these settings existed keep their bytes.
        for key in ("odometry_model", "odometry_alpha"):
            if d[key] is None:
                del d[key]
            elif key == "odometry_alpha":
                d[key] = list(d[key])
        return d


def _alpha(value, where: str) -> tuple[float, float, float, float]:
    """Four finite coefficients >= 0, or a :class:`UsageError` naming ``where``."""
    try:
        alpha = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        alpha = ()
    if len(alpha) != 4 or not all(np.isfinite(a) and a >= 0 for a in alpha):
        raise UsageError(f"{where} must be four numbers >= 0 (alpha1..alpha4), got {value!r}")
    return alpha


def raw_odometry(dpsi_gt, gain, relative_sigma, rng: np.random.Generator) -> dict:
    """Raw odometry ``dPsi_OD'`` ``(N, 3)`` for true increments ``dpsi_gt`` ``(N, 3)``.

    The paper's model is a regression, ``dPsi_GT = G dPsi_OD' + Gamma`` with ``Gamma`` Gaussian
    and uncorrelated with ``dPsi_OD'``. With the truth given, that holds per channel ``c`` when
    ``od_c = ((1 - k_c^2) gt_c + k_c sqrt(1 - k_c^2) R_c eps) / g_c``, ``eps ~ N(0, 1)``,
    ``R_c`` the RMS of ``gt_c`` over the run and ``k_c`` the relative sigma: then the
    least-squares gain is ``g_c`` and the residual sigma ``k_c R_c`` in expectation, which is
    what :func:`tslam.odometry.fit_odometry_model` recovers. Row 0 stays zero.

    Returns ``{"odom_raw": (N, 3), "gain": (3,), "sigma": (3,), "relative_sigma": (3,)}``.
    """
    gt = np.asarray(dpsi_gt, float)
    g = np.asarray(gain, float)
    k = np.asarray(relative_sigma, float)
    if np.any(g <= 0) or np.any(k < 0) or np.any(k >= 1):
        raise TslamError(f"odometry gains must be > 0 and relative sigmas in [0, 1): {g}, {k}")
    eps = rng.normal(size=gt.shape)
    rms = np.sqrt(np.mean(gt[1:] ** 2, axis=0)) if len(gt) > 1 else np.zeros(3)
    od = ((1 - k**2) * gt + k * np.sqrt(1 - k**2) * rms * eps) / g
    od[0] = 0.0
    return {"odom_raw": od, "gain": g, "sigma": k * rms, "relative_sigma": k}


def motion_odometry(dpsi_gt, gain, alpha, rng: np.random.Generator) -> dict:
    """Raw odometry ``(N, 3)`` whose noise grows with the motion: the odometry motion model of
    Thrun, Burgard and Fox, *Probabilistic Robotics* (2005), section 5.4, its sampling form.

    Each true increment ``(dx, dy, dtheta)`` (head frame) is a first turn ``rot1 =
    atan2(dy, dx)``, a translation ``trans = hypot(dx, dy)`` and a second turn ``rot2 = dtheta -
    rot1`` (a motion backwards is a negative translation along the opposite bearing, so that a
    small step back is not a half turn; with no translation ``rot1 = 0``). Each part gets
    zero-mean Gaussian noise of variance ``alpha1 rot^2 + alpha2 trans^2`` (the turns) and
    ``alpha3 trans^2 + alpha4 (rot1^2 + rot2^2)`` (the translation); the noisy motion, divided by
    the gains ``gain`` (the systematic error, as in :func:`raw_odometry`), is the raw odometry,
    so ``gain * odom_raw`` is the corrected odometry. Row 0 stays zero.

    Returns ``{"odom_raw": (N, 3), "gain": (3,), "alpha": (4,), "sigma": (3,),
    "relative_sigma": (3,)}``; ``sigma`` is the realised standard deviation of the corrected
    odometry's error per channel and ``relative_sigma`` that over the channel's RMS increment.
    """
    gt = np.asarray(dpsi_gt, float)
    g = np.asarray(gain, float)
    a1, a2, a3, a4 = (float(a) for a in alpha)
    if np.any(g <= 0) or min(a1, a2, a3, a4) < 0:
        raise TslamError(f"odometry gains must be > 0 and alphas >= 0: {g}, {alpha}")
    trans = np.hypot(gt[:, 0], gt[:, 1])
    rot1 = np.where(trans > 1e-9, np.arctan2(gt[:, 1], gt[:, 0]), 0.0)
    backward = np.abs(rot1) > np.pi / 2
    rot1 = np.where(backward, geometry.wrap_angle(rot1 - np.pi), rot1)
    trans = np.where(backward, -trans, trans)
    rot2 = geometry.wrap_angle(gt[:, 2] - rot1)
    eps = rng.normal(size=gt.shape)
    rot1_n = rot1 + np.sqrt(a1 * rot1**2 + a2 * trans**2) * eps[:, 0]
    trans_n = trans + np.sqrt(a3 * trans**2 + a4 * (rot1**2 + rot2**2)) * eps[:, 1]
    rot2_n = rot2 + np.sqrt(a1 * rot2**2 + a2 * trans**2) * eps[:, 2]
    noisy = np.column_stack(
        [trans_n * np.cos(rot1_n), trans_n * np.sin(rot1_n), geometry.wrap_angle(rot1_n + rot2_n)]
    )
    noisy[0] = 0.0
    err = noisy[1:] - gt[1:]
    err[:, 2] = geometry.wrap_angle(err[:, 2])
    sigma = err.std(axis=0) if len(err) > 1 else np.zeros(3)
    rms = np.sqrt(np.mean(gt[1:] ** 2, axis=0)) if len(gt) > 1 else np.zeros(3)
    return {
        "odom_raw": noisy / g,
        "gain": g,
        "alpha": np.array([a1, a2, a3, a4]),
        "sigma": sigma,
        "relative_sigma": np.where(rms > 0, sigma / np.where(rms > 0, rms, 1.0), 0.0),
    }


def odometry_choice(arena: Arena, settings: SimulatorSettings) -> tuple[str, tuple | None]:
    """``(model, alpha)``: the settings' odometry model, else the arena's, else ``per-whisk``;
    for ``motion``, the settings' alphas, else the arena's, else :data:`SHREWBOT_ALPHA`."""
    world = arena.odometry or {}
    model = settings.odometry_model or world.get("model", "per-whisk")
    if model != "motion":
        return model, None
    alpha = settings.odometry_alpha or world.get("alpha") or SHREWBOT_ALPHA
    return model, tuple(float(a) for a in alpha)


def _start_pose(arena: Arena, circles, settings: SimulatorSettings, rng) -> np.ndarray:
    if settings.start is not None:
        pose = np.array(settings.start, float)
    elif arena.start is not None:
        pose = np.array(arena.start, float)
    else:
        x0, x1, y0, y1 = arena.bounds
        for _ in range(10000):
            pose = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(-np.pi, np.pi)])
            if physics.pose_is_free(arena, circles, pose, gap=0.05):
                return pose
        raise TslamError(f"arena {arena.name!r}: found no free start pose for the head")
    if not physics.pose_is_free(arena, circles, pose):
        raise TslamError(f"arena {arena.name!r}: the head does not fit at the start pose {pose}")
    return pose


def simulate(
    arena="shrewbot-arena",
    array="shrewbot",
    behaviour: str = "attention",
    n_whisks: int = 2857,
    seed: int = 0,
    progress: bool = False,
    **options,
) -> whisker_log.WhiskerLog:
    """Simulate ``n_whisks`` whisks; ``arena`` and ``array`` are names, paths or objects.

    ``progress`` shows a progress bar (tqdm, on stderr). ``options`` are :class:`SimulatorSettings` fields (``sensor_noise``, ``motion_limits``,
    ``behaviour_settings``, ...). Returns a :class:`tslam.logs.whisker.WhiskerLog` with ground
    truth; see the module docstring for what its ``meta`` holds.
    """
    from tslam import __version__

    if n_whisks < 1:
        raise UsageError(f"n_whisks must be at least 1, got {n_whisks}")
    arena = load_arena(arena)
    array = array if isinstance(array, WhiskerArray) else load_array(array)
    settings = SimulatorSettings.from_options(**options)
    root = np.random.default_rng(seed)
    rng_sensor, rng_behaviour, rng_odometry, rng_time, rng_start = root.spawn(5)
    agent = make_behaviour(behaviour, rng_behaviour, **settings.behaviour_settings)
    circles = physics.footprint(array)
    w = array.n_whiskers

    pose_gt = np.zeros((n_whisks, 3))
    contact = np.zeros((n_whisks, w), bool)
    contact_est = np.full((n_whisks, w, 2), np.nan)
    contact_true = np.full((n_whisks, w, 2), np.nan)
    sweep_tips = np.zeros((n_whisks, w, physics.N_TIPS, 2))
    deflection = np.zeros((n_whisks, w))
    missed, spurious = [], []
    motions = {"full": 0, "part": 0, "turn": 0, "back": 0, "stay": 0}

    pose = _start_pose(arena, circles, settings, rng_start)
    whisks = range(n_whisks)
    if progress:
        from tqdm import tqdm

        whisks = tqdm(whisks, desc=f"simulate {arena.name}", unit="whisk", leave=False)
    for n in whisks:
        pose_gt[n] = pose
        obs = physics.whisk(
            arena,
            array,
            pose,
            rng_sensor,
            settings.sensor_noise,
            settings.n_samples,
            settings.n_refine,
            settings.n_rounds,
        )
        contact[n] = obs.contact
        contact_est[n] = obs.contact_est
        contact_true[n] = obs.contact_true
        sweep_tips[n] = obs.sweep_tips
        deflection[n] = obs.deflection
        missed.extend([n, int(i)] for i in np.flatnonzero(obs.missed))
        spurious.extend([n, int(i)] for i in np.flatnonzero(obs.spurious))
        if n + 1 < n_whisks:
            desired = agent.choose(pose, obs)
            motion, which = feasible_motion(
                arena, circles, pose, desired, settings.motion_limits, rng_behaviour
            )
            motions[which] += 1
            pose = geometry.compose(pose, motion)

    periods = settings.whisk_period_s * np.clip(
        1.0 + settings.period_jitter * rng_time.normal(size=n_whisks), 0.5, 1.5
    )
    t = np.cumsum(periods)
    model, alpha = odometry_choice(arena, settings)
    dpsi_gt = odometry.increments(pose_gt)
    if model == "motion":
        odo = motion_odometry(dpsi_gt, settings.odometry_gain, alpha, rng_odometry)
    else:
        odo = raw_odometry(
            dpsi_gt, settings.odometry_gain, settings.odometry_relative_sigma, rng_odometry
        )
    odometry_meta = {
        "channels": ["x", "y", "theta"],
        "gain": odo["gain"].tolist(),
        "sigma": odo["sigma"].tolist(),
        "relative_sigma": odo["relative_sigma"].tolist(),
        "note": "generating values: dPsi_GT = G dPsi_OD' + Gamma (paper section II-E)",
    }
    if model == "motion":
        odometry_meta["model"] = "motion"
        odometry_meta["alpha"] = odo["alpha"].tolist()
        odometry_meta["note"] = (
            "generating values: Thrun et al.'s odometry motion model with alpha1..alpha4, then "
            "the gains G; sigma and relative_sigma are the realised errors of G dPsi_OD'"
        )
    meta = {
        "source": "simulated",
        "arena": arena.to_dict(),
        "simulator": {
            "tslam_version": __version__,
            "arena": arena.name,
            "array": array.name,
            "behaviour": behaviour,
            "behaviour_settings": agent.settings,
            "n_whisks": int(n_whisks),
            "seed": int(seed),
            "settings": settings.to_dict(),
        },
        "odometry_model": odometry_meta,
        "sensor_events": {"missed": missed, "spurious": spurious},
        "motions": motions,
    }
    log.info(
        "simulated %d whisks in %s with %s (%s), seed %d",
        n_whisks,
        arena.name,
        array.name,
        behaviour,
        seed,
    )
    return whisker_log.WhiskerLog(
        t=t,
        odom_raw=odo["odom_raw"],
        contact=contact,
        contact_est=contact_est,
        sweep_tips=sweep_tips,
        deflection=deflection,
        array=array,
        pose_gt=pose_gt,
        contact_true=contact_true,
        meta=meta,
    )


def simulate_to_file(
    arena="shrewbot-arena",
    array="shrewbot",
    behaviour: str = "attention",
    n_whisks: int = 2857,
    seed: int = 0,
    out="simulated.npz",
    plot=None,
    progress: bool = False,
    **options,
) -> Path:
    """:func:`simulate`, then write the log to ``out`` (and a picture to ``plot``, a PNG)."""
    run = simulate(arena, array, behaviour, n_whisks, seed, progress, **options)
    path = whisker_log.save(run, out)
    if plot is not None:
        from tslam.robot import plot as run_plot

        run_plot.save_run_figure(run, plot)
    return path
