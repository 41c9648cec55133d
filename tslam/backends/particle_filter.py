"""The paper's grid particle filter (tSLAM, Pearson et al. 2013 section II-F), back-end ``pf``.

``N_P`` particles, each a pose and its own contact-probability map (:mod:`tslam.grid`). Once per
whisk (per :class:`~tslam.backends.base.Step`), in this order:

1. **Motion.** Each particle moves by the input odometry plus its own noise:
   ``pose_i = pose_i (+) (odometry + motion_noise_scale * odometry_sigma * z_i)``,
   ``z = rng.standard_normal((N, 3))``, channels x forward, y left, theta (the paper's
   ``dPsi_IN`` with noise statistic ``lambda sigma``). The first step has no motion: every
   particle starts at ``context.initial_pose`` (the paper's ``Psi_1^PF = Psi_1^GT``). With
   ``proposal_samples = K > 1`` (shaft model only) each particle draws K such motions and
   keeps one in proportion to its likelihood (:func:`sampled_proposal`; its weight then grows
   by the candidates' mean likelihood instead of step 2's).
2. **Weight.** The likelihood of the whisk's observations in the particle's map *before* this
   whisk is fused (the standard order): each estimated contact contributes
   ``max(p, likelihood_floor)`` of its cell, each swept free tip point ``max(1 - p, floor)``
   raised to ``free_weight``; ``log w_i += likelihood_gain * sum of logs``, then the weights
   are normalised. The paper does not say which observations score a particle. By default
   (``free_weight=None``) the free points score in localisation (against the true map) and not
   in SLAM, where only the contacts do (the free points are still fused into the maps): scored
   against a particle's own map, free tips that pass near its blobs pull the estimate away
   from surfaces every whisk, and full SLAM was then worse than its input on every log tried
   (docs/particle_filter.md).
3. **Output.** The pose of the particle with the highest normalised weight (the paper's
   highest-posterior particle), ties to the lowest index. After the last whisk,
   :meth:`ParticleFilter.smoothed` gives a second estimate: the final highest-posterior
   particle's own path, back through its ancestors (the path that built the map it outputs).
4. **Resample** (``resample="every-step"``, the paper's choice, or ``"neff"``: only when the
   effective sample size falls below ``neff_threshold * N``) with low-variance resampling
   (:func:`tslam.resampling.low_variance_resample`, one ``rng.random()`` per resampling).
   Weights are then reset to equal. Copying a particle copies its map's tile table only.
   With ``regularise_bandwidth = h > 0`` the resampled cloud is then jittered by a kernel
   that keeps its mean and covariance (Liu and West's shrinkage): see step 6.
5. **Fuse** this whisk into each map (modes ``slam`` and ``mapping``): every free tip point
   lowers its cell by ``free_strength`` nats of log-odds (clamped at ``p_min``); then every
   contact adds ``n_blob`` Gaussian blobs at its cell: increments
   ``n_blob * blob_strength * exp(-d^2 / (2 r_blob^2))`` nats for cells whose centres are within
   ``blob_cutoff * r_blob`` of the contact cell's centre (clamped at ``p_max``). ``r_blob`` is
   the blob's standard deviation. Because log-odds add, fusing ``n_blob`` identical blobs is
   a blob ``n_blob`` times as strong; ``n_blob`` is kept as the paper's parameter (its
   reference [16], which defines the blob, was not available to check another reading, such
   as blobs spread along the shaft). Fusing after resampling is the same maths as before it
   (copies of a particle share its pose until the next motion) and lets copies share the
   update.
6. **Regularise** (``regularise_bandwidth = h > 0``, only after a resampling; off by
   default, the paper has none): every particle moves to
   ``mean + a (x_i - mean) + h S z_i``, ``a = sqrt(1 - h^2)``, ``z = rng.standard_normal((N,
   3))``, where ``mean`` and ``S S = Sigma`` are the weighted mean (circular in heading) and
   weighted covariance (heading wrapped) of the cloud *before* the resampling, ``S`` the
   symmetric square root (:func:`regularise`). The jitter spreads the copies of one parent
   apart; the shrinkage towards the mean cancels what the jitter adds, so the cloud's mean
   and covariance are, in expectation, those of the weighted cloud it was resampled from
   (a regularised particle filter without its overdispersion). It comes after the fuse, so a
   particle's map is built at the pose that was weighed, and the jitter acts like extra
   motion before the next whisk.

Maps start at ``p_prior`` everywhere. They are ``extent_m`` square (default 4 m: 320 cells of
12.5 mm), centred on the arena's centre when the log carries its arena, else on the initial pose
(``map_centre="auto"``; or ``"arena"``, ``"initial-pose"``, ``[x, y]``). Points outside the map
read as the background value and are not fused.

Modes: ``slam`` (all the above); ``localisation`` (one fixed map, no fusing: the true arena
rasterised and feathered, :func:`tslam.grid.feathered_map`, ``p_surface`` on surfaces falling
linearly to ``p_background`` at ``feather_m`` = 50 mm either side); ``mapping`` (the paper's
``lambda = 0``: no motion noise; the ``N_P`` particles would then all be the same particle, so
one is run, which draws no random numbers and gives the same map and poses).

Storage: maps are :class:`tslam.grid.SharedGrids` (copy-on-write tiles of ``tile_cells``
cells); the hot loops are numba kernels. :mod:`tslam.backends.pf_reference` computes the same
maths plainly with whole per-particle maps, and the tests check the two agree.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Literal

import numba
import numpy as np
import pydantic

from tslam import geometry, grid, resampling
from tslam.backends.base import GridMap, RunContext, Step
from tslam.errors import TslamError
from tslam.sensors import whisker
from tslam.sensors.laser import LaserScan

log = logging.getLogger(__name__)


class Settings(pydantic.BaseModel):
    """Settings of the ``pf`` back-end; the paper's names where it has them."""

    model_config = pydantic.ConfigDict(extra="forbid")

    mode: Literal["slam", "localisation", "mapping"] = pydantic.Field(
        "slam",
        description="slam: a map per particle; localisation: one fixed true map; mapping: the "
        "paper's lambda = 0, one particle on the true path",
    )
    n_particles: int = pydantic.Field(100, ge=1, description="N_P")
    p_prior: float = pydantic.Field(0.1, gt=0, lt=1, description="initial cell probability")
    r_blob: float = pydantic.Field(0.025, gt=0, description="blob standard deviation, m")
    n_blob: int = pydantic.Field(4, ge=0, description="blobs fused per contact")
    blob_strength: float = pydantic.Field(
        0.6, ge=0, description="log-odds added at a blob's centre, nats per blob"
    )
    blob_cutoff: float = pydantic.Field(2.0, ge=0, description="blob reach, in r_blob")
    blob_side: Literal["both", "beyond", "ahead"] = pydantic.Field(
        "both", description="whole blob, or only the half beyond the contact (contact_directions)"
    )
    free_strength: float = pydantic.Field(
        0.4, ge=0, description="log-odds removed per swept free tip point, nats"
    )
    p_min: float = pydantic.Field(0.01, gt=0, lt=1, description="lower bound of a cell")
    p_max: float = pydantic.Field(0.99, gt=0, lt=1, description="upper bound of a cell")
    likelihood_floor: float = pydantic.Field(
        0.0, ge=0, lt=1, description="least per-point likelihood"
    )
    fuse_order: Literal["free-first", "contacts-first"] = pydantic.Field(
        "free-first",
        description="order of a whisk's map updates (the second wins in a shared cell)",
    )
    output: Literal["best", "mean"] = pydantic.Field(
        "best",
        description="output the highest-posterior particle's pose (the paper) or the "
        "weighted mean pose",
    )
    contact_point: Literal["tip", "deflection"] = pydantic.Field(
        "tip", description="a contact at the whisker tip (the paper), or where its bending says"
    )
    overshoot_deg: float = pydantic.Field(
        3.0, gt=0, description="base rotation after contact (contact_point=deflection), degrees"
    )
    free_weight: float | None = pydantic.Field(
        None,
        ge=0,
        description="exponent of the free points' likelihood (0: only contacts score a "
        "particle); None: 1 in localisation, 0 in slam (measured: docs/particle_filter.md)",
    )
    free_reward: Literal["full", "penalty-only"] = pydantic.Field(
        "full", description="free points: log(1 - p), or capped at log(1 - p_prior)"
    )
    p_miss: float = pydantic.Field(
        0.0, ge=0, lt=1, description="probability a whisker misses a contact (robust sweep term)"
    )
    likelihood_gain: float = pydantic.Field(
        1.0,
        gt=0,
        le=1,
        description="exponent of a whisk's whole likelihood (tempering; 1: the paper's filter)",
    )
    resample: Literal["every-step", "neff"] = pydantic.Field(
        "every-step",
        description="resample after every whisk (the paper), or when N_eff < neff_threshold * N",
    )
    smoothed_output: bool = pydantic.Field(
        True,
        description="also give the final highest-posterior particle's whole path (its ancestry; "
        "poses_smoothed.tum); keeps every step's particle poses, float32",
    )
    neff_threshold: float = pydantic.Field(
        0.5, gt=0, le=1, description="resample when N_eff < this * N (resample='neff')"
    )
    motion_noise_scale: float = pydantic.Field(1.0, ge=0, description="times odometry_sigma")
    proposal: Literal["odometry", "scan-match"] = pydantic.Field(
        "odometry",
        description="motion from the step's odometry, or from its scan-matched increment "
        "(tslam.matching.scan_odometry, laser logs)",
    )
    regularise_bandwidth: float = pydantic.Field(
        0.0,
        ge=0,
        lt=1,
        description="h of the moment-keeping kernel jitter after each resampling (step 6 of "
        "the module docstring; Liu and West's shrinkage); 0: off (the paper)",
    )
    proposal_samples: int = pydantic.Field(
        1,
        ge=1,
        le=64,
        description="clearance model: K motion samples per particle, one kept in proportion "
        "to its tempered likelihood, the weight times their mean (1: the plain motion update)",
    )
    extent_m: float = pydantic.Field(4.0, gt=0, description="map side, m")
    resolution_m: float = pydantic.Field(0.0125, gt=0, description="cell side, m")
    map_centre: Literal["auto", "arena", "initial-pose"] | tuple[float, float] = pydantic.Field(
        "auto",
        description="the maps' centre: the arena's when the log carries it, else the initial "
        "pose (auto); or [x, y], m",
    )
    tile_cells: int = pydantic.Field(
        64,
        ge=1,
        le=1024,
        description="shared tile side, cells (64: 0.8 m; benchmarks/bench_pf.py measures 8-64)",
    )
    feather_m: float = pydantic.Field(0.05, gt=0, description="localisation map feathering, m")
    p_solid: float = pydantic.Field(0.9, gt=0, lt=1, description="localisation map, in solid")
    solid_depth_m: float | None = pydantic.Field(
        None, gt=0, description="localisation map: solid deeper than this reads as free (None: off)"
    )
    p_free_space: float = pydantic.Field(
        0.1, gt=0, lt=1, description="localisation map, in free space"
    )
    localisation_model: Literal["feathered", "clearance"] = pydantic.Field(
        "feathered",
        description="localisation: score against the feathered map at the tips (the paper), "
        "or against the true geometry's signed distance along the whiskers' shafts",
    )
    clearance_resolution_m: float = pydantic.Field(
        0.005, gt=0, description="localisation_model=clearance: cell of the distance map, m"
    )
    tabulate_free_term: bool = pydantic.Field(
        True,
        description="clearance model: read the swept-point term from a table (free_term_table; "
        "the formula to 1e-6 nats, 2x faster), or compute an erfc and a log per point",
    )
    shaft_fractions: tuple[float, ...] = pydantic.Field(
        (0.4, 0.7, 1.0), description="clearance model: points along each shaft (1 = the tip)"
    )
    contact_sigma_m: float = pydantic.Field(
        0.015, gt=0, description="clearance model: the touching shaft's nearest approach, m"
    )
    contact_floor: float = pydantic.Field(
        0.05, ge=0, lt=1, description="clearance model: least likelihood of a contact"
    )
    free_sigma_m: float = pydantic.Field(
        0.02, gt=0, description="clearance model: a swept shaft point's distance noise, m"
    )
    free_floor: float = pydantic.Field(
        0.1, ge=0, lt=1, description="clearance model: least likelihood of a swept point"
    )
    pressed_deg: float = pydantic.Field(
        3.0,
        ge=0,
        description="clearance model: a touching whisker whose sweep spans less than this "
        "(degrees, first to last sweep tip seen from its base) was pressed against a surface "
        "from the start: none of its samples is swept free and its contact only says the "
        "shaft is at or inside the surface (0: off)",
    )

    @pydantic.model_validator(mode="after")
    def _bounds(self):
        if not self.p_min < self.p_prior < self.p_max:
            raise ValueError("need p_min < p_prior < p_max")
        if self.localisation_model != "feathered" and self.mode != "localisation":
            raise ValueError("localisation_model applies to mode=localisation only")
        if not self.shaft_fractions or not all(0 < f <= 1 for f in self.shaft_fractions):
            raise ValueError("shaft_fractions: one or more numbers in (0, 1]")
        if self.proposal_samples > 1 and self.localisation_model != "clearance":
            raise ValueError("proposal_samples > 1 needs localisation_model=clearance")
        return self


@dataclass(frozen=True)
class Model:
    """The filter's fixed quantities, derived once from the settings and the run context."""

    spec: grid.GridSpec
    fill: int  # background value, log-odds units
    l_min: int
    l_max: int
    log_p: np.ndarray  # (l_max - l_min + 1,) log-likelihood of a contact by cell value
    log_1mp: np.ndarray  # same, of a free tip point
    kernel: tuple[np.ndarray, np.ndarray, np.ndarray]  # blob (dy, dx, value units)
    free_delta: int  # log-odds units added per free point (<= 0)
    blob_reach_m: float
    base: np.ndarray | None  # (ny, nx) localisation map, units, or None
    score_free: bool = True  # False when the free points' weight is 0
    clearance: np.ndarray | None = None  # (ny, nx) signed distance, m (clearance model)
    clearance_spec: grid.GridSpec | None = None
    free_weight: float = 1.0
    # the swept-point term tabulated (free_term_table); empty where it is computed exactly
    free_table: np.ndarray = field(default_factory=lambda: np.zeros(0))
    free_table_start: float = 0.0
    free_table_step: float = 1.0


def map_centre(setting, context: RunContext) -> np.ndarray:
    """The map's centre (world metres) for the ``map_centre`` setting (see the module doc)."""
    if isinstance(setting, tuple | list):
        return np.asarray(setting, dtype=float)
    if setting == "initial-pose" or (setting == "auto" and context.arena is None):
        return np.asarray(context.initial_pose, dtype=float)[:2].copy()
    if context.arena is None:
        raise TslamError("map_centre='arena' needs a log that carries its arena")
    x0, x1, y0, y1 = context.arena.bounds
    return np.array([(x0 + x1) / 2.0, (y0 + y1) / 2.0])


def effective_free_weight(s: Settings) -> float:
    """``free_weight``, its default resolved: the free points score a particle against the
    given map in localisation (1) but not against its own map in SLAM (0)."""
    if s.free_weight is not None:
        return s.free_weight
    return 1.0 if s.mode == "localisation" else 0.0


#: Cells of :func:`free_term_table` per ``free_sigma_m``, and its reach in ``free_sigma_m``.
FREE_TABLE_CELLS_PER_SIGMA = 1024
FREE_TABLE_REACH_SIGMAS = 8.5


def free_term_table(free_sigma: float, free_floor: float) -> tuple[np.ndarray, float, float]:
    """The clearance model's swept-point term ``g(d) = log(free_floor + (1 - free_floor)
    Phi(d / free_sigma))`` tabulated for the kernels: ``(values, start, step)`` with
    ``values[j] = g(start + j step)`` over ``d`` in +-``FREE_TABLE_REACH_SIGMAS`` sigmas,
    ``FREE_TABLE_CELLS_PER_SIGMA`` cells per sigma. Between nodes the filter interpolates
    linearly (:func:`free_term`; error under 1e-6 nats for floors of 0.001 and more, 8e-8
    at 0.1: a test), beyond them it takes the end values (there ``Phi`` is 1, or under
    1e-17: the end value is ``log(free_floor)`` to 1e-14 relative at a floor of 0.001). It
    replaces an ``erfc`` and a ``log`` per shaft point, three quarters of the model's time. ``free_floor = 0`` has no
    lower limit: an empty table, and the exact ``log Phi`` is used."""
    if free_floor <= 0:
        return np.zeros(0), 0.0, 1.0
    from scipy.special import ndtr

    step = free_sigma / FREE_TABLE_CELLS_PER_SIGMA
    n = 2 * int(FREE_TABLE_REACH_SIGMAS * FREE_TABLE_CELLS_PER_SIGMA) + 1
    start = -(n // 2) * step
    d = start + step * np.arange(n)
    return np.log(free_floor + (1.0 - free_floor) * ndtr(d / free_sigma)), float(start), step


@numba.njit(cache=True, inline="always")
def free_term(d: float, table: np.ndarray, start: float, step: float) -> float:
    """:func:`free_term_table`'s ``g(d)``: linear between its nodes, its end values beyond."""
    u = (d - start) / step
    last = table.shape[0] - 1
    if u <= 0.0:
        return table[0]
    if u >= last:
        return table[last]
    j = int(u)
    return table[j] + (u - j) * (table[j + 1] - table[j])


def build_model(context: RunContext, s: Settings) -> Model:
    """The :class:`Model` of a run (shared by the fast filter and the reference)."""
    table = {}
    if s.mode == "localisation" and context.arena is None:
        raise TslamError(
            "mode=localisation needs the true map: a log that carries its arena (simulated logs do)"
        )
    centre = map_centre(s.map_centre, context)
    spec = grid.GridSpec.centred(centre, s.extent_m, s.resolution_m, s.tile_cells)
    l_min, l_max = (int(v) for v in grid.units_from_probability([s.p_min, s.p_max]))
    base = None
    clearance_map = clearance_spec = None
    if s.mode == "localisation" and s.localisation_model == "clearance":
        if context.array is None:
            raise TslamError("localisation_model=clearance needs a whisker array (whisker logs)")
        clearance_spec = grid.GridSpec.centred(centre, s.extent_m, s.clearance_resolution_m)
        clearance_map = grid.rasterise_clearance(context.arena, clearance_spec)
        if s.tabulate_free_term:
            values, start, step = free_term_table(s.free_sigma_m, s.free_floor)
            table = {"free_table": values, "free_table_start": start, "free_table_step": step}
    if s.mode == "localisation":
        clearance = grid.rasterise_clearance(context.arena, spec)
        p = grid.feathered_map(clearance, s.feather_m, s.p_solid, s.p_free_space, s.solid_depth_m)
        base = np.clip(grid.units_from_probability(p), l_min, l_max).astype(np.int16)
        fill = int(np.clip(grid.units_from_probability(s.p_free_space), l_min, l_max))
    else:
        fill = int(grid.units_from_probability(s.p_prior))
    log_p, log_1mp = grid.log_likelihood_tables(l_min, l_max, s.likelihood_floor)
    if s.free_reward == "penalty-only":
        # a free point gains nothing from known-free cells over unexplored ones (see the doc)
        log_1mp = np.minimum(log_1mp, np.log1p(-s.p_prior))
    free_weight = effective_free_weight(s)
    if free_weight != 1.0:
        log_1mp = free_weight * log_1mp
    kernel = grid.blob_kernel(
        s.r_blob, s.resolution_m, s.blob_cutoff, s.n_blob * s.blob_strength * grid.UNITS_PER_NAT
    )
    return Model(
        spec=spec,
        fill=fill,
        l_min=l_min,
        l_max=l_max,
        log_p=log_p,
        log_1mp=log_1mp,
        kernel=kernel,
        free_delta=-int(round(s.free_strength * grid.UNITS_PER_NAT)),
        blob_reach_m=s.blob_cutoff * s.r_blob + s.resolution_m,
        base=base,
        score_free=free_weight > 0,
        clearance=clearance_map,
        clearance_spec=clearance_spec,
        free_weight=free_weight,
        **table,
    )


def shaft_points(
    step: Step, fractions, pressed_deg: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The clearance model's points of the step's :class:`~tslam.sensors.whisker.WhiskerSweep`
    (:func:`tslam.sensors.whisker.shaft_points`: shaft points ``(W, S, F, 2)``, swept ``(W, S)``,
    pressed ``(W,)``); a step without a sweep is an error."""
    sweep = whisker_sweep(step)
    if sweep is None:
        raise TslamError(
            f"step {step.index}: localisation_model=clearance needs the whiskers' sweeps "
            "(a WhiskerSweep observation: whisker logs)"
        )
    return whisker.shaft_points(sweep, fractions, pressed_deg)


_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


@numba.njit(cache=True, inline="always")
def _log_ndtr(x: float) -> float:
    """``log Phi(x)`` to double precision: ``erfc`` in the middle, ``log1p`` of the small upper
    tail, and the asymptotic series ``-x^2/2 - log(-x sqrt(2 pi)) + log(1 - 1/x^2 + 3/x^4 ...)``
    below -20 (where ``erfc`` underflows; the series' next term is under 1e-10 there)."""
    if x > 0.0:
        return math.log1p(-0.5 * math.erfc(x / math.sqrt(2.0)))
    if x > -20.0:
        return math.log(0.5 * math.erfc(-x / math.sqrt(2.0)))
    r = 1.0 / (x * x)
    series = 1.0 - r * (1.0 - 3.0 * r * (1.0 - 5.0 * r * (1.0 - 7.0 * r * (1.0 - 9.0 * r))))
    return -0.5 * x * x - math.log(-x) - _LOG_SQRT_2PI + math.log(series)


@numba.njit(cache=True, inline="always")
def _logaddexp(a: float, b: float) -> float:
    if a == -np.inf:
        return b
    if b == -np.inf:
        return a
    top = max(a, b)
    return top + math.log1p(math.exp(-abs(a - b)))


@numba.njit(cache=True)
def _clearance_kernel(
    poses, pts, swept, hit, pressed, values, ox, oy, res, free_sigma, free_floor, table,
    table_start, table_step, contact_sigma, log_contact_floor, free_weight,
):  # fmt: skip
    """:func:`clearance_log_likelihood` for every particle: ``(N,)``."""
    n, nw, ns, nf = poses.shape[0], pts.shape[0], pts.shape[1], pts.shape[2]
    ny, nx = values.shape
    out = np.empty(n)
    for i in range(n):
        c, sn = math.cos(poses[i, 2]), math.sin(poses[i, 2])
        free_sum, contact_sum = 0.0, 0.0
        for w in range(nw):
            for a in range(ns):
                nearest = np.inf
                contact = hit[w] and a == ns - 1
                for f in range(nf):
                    hx, hy = pts[w, a, f, 0], pts[w, a, f, 1]
                    fx = (poses[i, 0] + c * hx - sn * hy - ox) / res - 0.5
                    fy = (poses[i, 1] + sn * hx + c * hy - oy) / res - 0.5
                    ix = min(max(int(math.floor(fx)), 0), nx - 2)
                    iy = min(max(int(math.floor(fy)), 0), ny - 2)
                    ax = min(max(fx - ix, 0.0), 1.0)
                    ay = min(max(fy - iy, 0.0), 1.0)
                    d = (
                        values[iy, ix] * (1 - ax) * (1 - ay)
                        + values[iy, ix + 1] * ax * (1 - ay)
                        + values[iy + 1, ix] * (1 - ax) * ay
                        + values[iy + 1, ix + 1] * ax * ay
                    )
                    if swept[w, a] and table.shape[0] > 0:  # free_floor > 0: tabulated
                        free_sum += free_term(d, table, table_start, table_step)
                    elif swept[w, a] and free_floor > 0.0:  # one erfc and one log
                        phi = 0.5 * math.erfc(-d / (free_sigma * math.sqrt(2.0)))
                        free_sum += math.log(free_floor + (1.0 - free_floor) * phi)
                    elif swept[w, a]:
                        free_sum += _log_ndtr(d / free_sigma)
                    if contact:  # the touching shaft's nearest approach
                        nearest = min(nearest, d)
                if contact:  # a pressed shaft may be in the surface: only a gap counts
                    z = (max(nearest, 0.0) if pressed[w] else nearest) / contact_sigma
                    contact_sum += _logaddexp(log_contact_floor, -0.5 * z * z)
        out[i] = free_weight * free_sum + contact_sum
    return out


def clearance_log_likelihood(
    s: Settings,
    m: Model,
    poses: np.ndarray,
    pts: np.ndarray,
    swept: np.ndarray,
    hit: np.ndarray,
    pressed: np.ndarray,
) -> np.ndarray:
    """The clearance model's log-likelihood ``(N,)`` of shaft points ``pts`` ``(W, S, F, 2)``
    (:func:`shaft_points`) seen from ``poses``: each point read in the true geometry's signed
    distance (bilinear between the four nearest cell centres, clamped at the edges); a swept
    point is free with probability ``Phi(d / free_sigma)`` floored by ``free_floor``, its log
    read from :func:`free_term_table` (``tabulate_free_term=False``, or a floor of 0: computed
    exactly), summed and
    times the free weight; each touching whisker's nearest approach along its shaft at contact,
    ``min_F d``, scores ``log(contact_floor + exp(-min^2 / 2 contact_sigma^2))``, where for a
    ``pressed`` whisker ``min`` is ``max(min_F d, 0)`` (in the surface is as good as on it)."""

    def log0(x: float) -> float:
        return math.log(x) if x > 0 else -math.inf

    spec = m.clearance_spec
    return _clearance_kernel(
        np.ascontiguousarray(poses, dtype=float), np.ascontiguousarray(pts, dtype=float),
        np.ascontiguousarray(swept), np.ascontiguousarray(hit), np.ascontiguousarray(pressed),
        m.clearance,
        spec.origin[0], spec.origin[1], spec.resolution, s.free_sigma_m, s.free_floor,
        m.free_table, m.free_table_start, m.free_table_step, s.contact_sigma_m,
        log0(s.contact_floor), m.free_weight,
    )  # fmt: skip


def observations(step: Step) -> tuple[np.ndarray, np.ndarray]:
    """The step's contacts ``(K, 2)`` and free points ``(M, 2)``, head frame, checked."""
    contacts = np.asarray(step.contacts, dtype=float).reshape(-1, 2)
    free = np.asarray(step.free, dtype=float).reshape(-1, 2)
    if not (np.all(np.isfinite(contacts)) and np.all(np.isfinite(free))):
        raise TslamError(f"step {step.index}: contacts and free points must be finite")
    return contacts, free


def whisker_sweep(step: Step) -> whisker.WhiskerSweep | None:
    """The step's whisker sweep, or None for another sensor's step."""
    obs = step.observation
    return obs if isinstance(obs, whisker.WhiskerSweep) else None


def contacts_from_deflection(step: Step, contacts: np.ndarray, overshoot_rad: float) -> np.ndarray:
    """Contacts moved from the whisker tip to the radial distance their bending implies
    (:func:`tslam.sensors.whisker.contacts_from_deflection`). Needs ``step.deflection`` and the
    step's whisker sweep; otherwise the contacts are returned unchanged."""
    sweep = whisker_sweep(step)
    if step.deflection is None or sweep is None or not len(contacts):
        return contacts
    return whisker.contacts_from_deflection(sweep, contacts, step.deflection, overshoot_rad)


def free_group_size(step: Step) -> int:
    """Free points per swept arc: ``S`` of a whisker sweep's tips ``(W, S, 2)``, else 1 (each
    free point on its own)."""
    sweep = whisker_sweep(step)
    if sweep is None:
        return 1
    return int(np.shape(sweep.tips)[-2])


def contact_directions(step: Step, n_contacts: int, side: str = "beyond") -> np.ndarray:
    """Unit vectors ``(K, 2)``, head frame, pointing from each contact's free side into the
    surface, for the one-sided blob.

    ``side="beyond"``: from the sensor's origin to the contact (the touching whisker's base for
    a whisker sweep, the laser's mount for a laser scan, else the head's origin).
    ``side="ahead"``: the direction the tip was moving when it stopped, from the last free
    sample of its sweep to the contact (:func:`tslam.sensors.whisker.contact_origins`); the
    cells behind were swept free. Falls back to ``"beyond"`` where a step has no sweep. A zero
    vector keeps the whole blob."""
    contacts = np.asarray(step.contacts, dtype=float).reshape(-1, 2)
    origin = np.zeros((n_contacts, 2))
    sweep = whisker_sweep(step)
    if sweep is not None:
        origin = whisker.contact_origins(sweep, n_contacts, side)
    elif isinstance(step.observation, LaserScan):
        origin = np.broadcast_to(np.asarray(step.observation.mount, float)[:2], (n_contacts, 2))
    d = contacts - origin
    norm = np.hypot(d[:, 0], d[:, 1])
    out = np.zeros_like(d)
    ok = norm > 0
    out[ok] = d[ok] / norm[ok, None]
    return out


def motion(poses: np.ndarray, step: Step, rng: np.random.Generator, scale: float) -> np.ndarray:
    """Step 1: ``poses (N, 3) (+) (odometry + scale * sigma * z)``, one ``standard_normal`` call."""
    z = rng.standard_normal((len(poses), 3))
    return geometry.compose(poses, noisy_increments(step, z, scale))


def noisy_increments(step: Step, z: np.ndarray, scale: float) -> np.ndarray:
    """``odometry + scale * odometry_sigma * z`` for standard normal draws ``z (..., 3)``."""
    sigma = scale * np.asarray(step.odometry_sigma, dtype=float)
    return np.asarray(step.odometry, dtype=float) + sigma * z


def sampled_proposal(
    poses: np.ndarray, step: Step, rng: np.random.Generator, scale: float, k: int, score
) -> tuple[np.ndarray, np.ndarray]:
    """Step 1 with ``proposal_samples = k > 1`` (the optimal proposal approximated by
    sampling): every particle draws ``k`` motions, ``z = rng.standard_normal((N, k, 3))``, as
    :func:`motion` does; ``score`` gives the tempered log-likelihood of each of the ``N k``
    candidates; one candidate per particle is kept with probability proportional to its
    likelihood (inverse CDF at ``u = rng.random(N)``: the first ``j`` whose cumulative share
    reaches ``u``), and the particle's log-weight grows by the log of the *mean* likelihood of
    its ``k`` candidates. Returns ``(poses (N, 3), log-weight increments (N,))``."""
    n = len(poses)
    z = rng.standard_normal((n, k, 3))
    u = rng.random(n)
    inc = noisy_increments(step, z, scale).reshape(n * k, 3)
    cand = geometry.compose(np.repeat(poses, k, axis=0), inc)
    ll = np.asarray(score(cand), dtype=float).reshape(n, k)
    top = np.max(ll, axis=1, keepdims=True)
    top = np.where(np.isfinite(top), top, 0.0)
    p = np.exp(ll - top)
    total = np.sum(p, axis=1)
    share = np.cumsum(p, axis=1) / np.where(total > 0, total, 1.0)[:, None]
    j = np.minimum(np.sum(share < u[:, None], axis=1), k - 1)
    with np.errstate(divide="ignore"):
        gain = np.log(total / k) + top[:, 0]
    return cand.reshape(n, k, 3)[np.arange(n), j], gain


def weighted_mean_pose(poses: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``sum w_i (x_i, y_i)`` and ``atan2(sum w_i sin theta_i, sum w_i cos theta_i)``."""
    xy = w @ poses[:, :2]
    theta = np.arctan2(w @ np.sin(poses[:, 2]), w @ np.cos(poses[:, 2]))
    return np.array([xy[0], xy[1], theta])


def spread_about(poses: np.ndarray, w: np.ndarray | None, pose: np.ndarray) -> np.ndarray:
    """``sum w_i d_i d_i^T`` ``(3, 3)``, ``d_i`` particle ``i`` minus ``pose`` (heading
    wrapped); equal weights when ``w`` is None."""
    w = np.full(len(poses), 1.0 / len(poses)) if w is None else w
    d = deviations(poses, pose)
    return (w[:, None] * d).T @ d


def deviations(poses: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """``poses (N, 3) - pose`` with the heading differences wrapped."""
    d = poses - pose
    d[:, 2] = geometry.wrap_angle(d[:, 2])
    return d


def regularise(
    poses: np.ndarray, before: np.ndarray, w: np.ndarray, h: float, rng: np.random.Generator
) -> np.ndarray:
    """Step 6: ``mean + a (poses - mean) + h S z`` ``(N, 3)`` for resampled ``poses``, where
    ``mean`` and ``Sigma = S S`` are the weighted mean pose and covariance of ``before`` under
    weights ``w`` (``S`` the symmetric square root, zero along directions without spread),
    ``a = sqrt(1 - h^2)``, ``z = rng.standard_normal((N, 3))``; headings wrapped."""
    mean = weighted_mean_pose(before, w)
    val, vec = np.linalg.eigh(spread_about(before, w, mean))
    root = (vec * np.sqrt(np.maximum(val, 0.0))) @ vec.T
    z = rng.standard_normal((len(poses), 3))
    out = mean + math.sqrt(1.0 - h * h) * deviations(poses, mean) + h * z @ root
    out[:, 2] = geometry.wrap_angle(out[:, 2])
    return out


def normalised_log_weights(log_w: np.ndarray) -> np.ndarray:
    """``log w - log sum exp(log w)``."""
    top = np.max(log_w)
    return log_w - (top + np.log(np.sum(np.exp(log_w - top))))


def groups_of(indexes: np.ndarray) -> np.ndarray:
    """Start positions of the runs of equal values in sorted ``indexes``."""
    return np.flatnonzero(np.r_[True, indexes[1:] != indexes[:-1]]).astype(np.int64)


def first_copy(indexes: np.ndarray, w: np.ndarray, best: int) -> int:
    """The new index of old particle ``best`` after resampling with sorted ``indexes``; if it
    did not survive (only possible for ties at weight ``1 / N``), the best surviving copy."""
    pos = int(np.searchsorted(indexes, best))
    if pos < len(indexes) and indexes[pos] == best:
        return pos
    return int(np.argmax(w[indexes]))


class ParticleFilter:
    """The ``pf`` back-end. See the module docstring for the maths and :class:`Settings`."""

    Settings = Settings

    def __init__(self, context: RunContext, rng: np.random.Generator, **settings):
        self.settings = Settings(**settings)
        self.rng = rng
        self.context = context
        self.model = build_model(context, self.settings)
        s, m = self.settings, self.model
        self.n = 1 if s.mode == "mapping" else s.n_particles
        if s.mode == "mapping" and context.noise_level != 0:
            log.warning(
                "mode=mapping is the paper's lambda = 0, but the noise level is %g: the map is "
                "built along the input odometry as given",
                context.noise_level,
            )
        self.poses = np.tile(np.asarray(context.initial_pose, dtype=float), (self.n, 1))
        self.log_w = np.full(self.n, -np.log(self.n))
        self.grids = grid.SharedGrids(m.spec, self.n, m.fill, m.l_min, m.l_max, m.base)
        self._scan_odometry = None
        # proposal_samples > 1: the step's log-weight increments, set while moving
        self._proposal_gain: np.ndarray | None = None
        if s.proposal == "scan-match":
            from tslam.matching import scan_odometry

            self._scan_odometry = scan_odometry.for_context(context)
        self.best = 0
        self._spread_of = (self.poses, None, self.poses[0].copy())
        self.last_weights: np.ndarray | None = None  # normalised weights of the last step
        self.last_indexes: np.ndarray | None = None  # resampling indexes of the last step
        self._set_poses(self.poses)
        self._started = False
        self._n_steps = 0
        self._n_resamples = 0
        self._neff: list[float] = []
        self._parents: list[int] = []
        self._peak_storage = self.grids.storage_bytes()
        # Ancestry for smoothed(): each step's particle poses before resampling, and the
        # resampling indexes (None: no resampling that step).
        self._history: list[tuple[np.ndarray, np.ndarray | None]] = []

    def step(self, step: Step) -> np.ndarray:
        """One whisk: motion -> weight -> output -> resample -> fuse (module docstring)."""
        if self._scan_odometry is not None:
            step = self._scan_odometry.refine(step)
        contacts, free = observations(step)
        if self.settings.contact_point == "deflection":
            contacts = contacts_from_deflection(
                step, contacts, np.radians(self.settings.overshoot_deg)
            )
        self._move(step)
        w = self._weigh(step, contacts, free)
        pose = self._output(w)
        # covariance() reads these; resampling and motion rebind self.poses, never write it
        weighed = self.poses
        self._spread_of = (weighed, w, pose)
        before = self.poses.astype(np.float32) if self.settings.smoothed_output else None
        groups = self._resample(w)
        if before is not None:
            idx = self.last_indexes
            self._history.append((before, None if idx is None else idx.astype(np.int32)))
        self._fuse(step, contacts, free, groups)
        if self.last_indexes is not None and self.settings.regularise_bandwidth > 0:
            self._set_poses(
                regularise(self.poses, weighed, w, self.settings.regularise_bandwidth, self.rng)
            )
        self._n_steps += 1
        return pose

    def _move(self, step: Step) -> None:
        """1. Motion (none at the first step: every particle starts at the initial pose)."""
        s = self.settings
        self._proposal_gain = None
        if self._started and s.mode != "mapping" and s.proposal_samples > 1:
            self.poses, self._proposal_gain = sampled_proposal(
                self.poses, step, self.rng, s.motion_noise_scale, s.proposal_samples,
                lambda cand: s.likelihood_gain * self._clearance_log_likelihood(step, cand),
            )  # fmt: skip
        elif self._started and s.mode != "mapping":
            self.poses = motion(self.poses, step, self.rng, s.motion_noise_scale)
        elif self._started:
            self.poses = geometry.compose(self.poses, np.asarray(step.odometry, dtype=float))
        self._started = True
        self._set_poses(self.poses)

    def _set_poses(self, poses: np.ndarray) -> None:
        """The particles' poses and the cosines and sines of their headings (the kernels')."""
        self.poses = poses
        self._trig = (np.cos(poses[:, 2]), np.sin(poses[:, 2]))

    def _weigh(self, step: Step, contacts: np.ndarray, free: np.ndarray) -> np.ndarray | None:
        """2-3. Weights ``(N,)`` from the observations' likelihood; picks the output particle."""
        s, m = self.settings, self.model
        if self.n == 1:
            return None
        if not m.score_free:  # every free point would add log(1) = 0
            free = free[:0]
        if self._proposal_gain is not None:  # proposal_samples > 1: weighed while moving
            gain = self._proposal_gain
        elif m.clearance is not None:
            gain = s.likelihood_gain * self._clearance_log_likelihood(step, self.poses)
        else:
            loglik = self.grids.log_likelihood(
                self.poses, contacts, free, m.log_p, m.log_1mp, self._trig, free_group_size(step),
                s.p_miss,
            )  # fmt: skip
            gain = s.likelihood_gain * loglik
        self.log_w = normalised_log_weights(self.log_w + gain)
        w = np.exp(self.log_w)
        self.best = int(np.argmax(w))
        self.last_weights = w
        self._neff.append(float(1.0 / np.sum(w * w)))
        return w

    def _clearance_log_likelihood(self, step: Step, poses: np.ndarray | None = None) -> np.ndarray:
        """``localisation_model=clearance``: :func:`clearance_log_likelihood` at ``poses``
        (default: the particles')."""
        s = self.settings
        poses = self.poses if poses is None else poses
        pts, swept, pressed = shaft_points(step, s.shaft_fractions, s.pressed_deg)
        hit = np.asarray(whisker_sweep(step).contact, dtype=bool)
        return clearance_log_likelihood(s, self.model, poses, pts, swept, hit, pressed)

    def _output(self, w: np.ndarray | None) -> np.ndarray:
        """3. The output pose: the highest-posterior particle, or the weighted mean (circular
        mean heading)."""
        if self.settings.output == "best" or self.n == 1:
            return self.poses[self.best].copy()
        w = np.full(self.n, 1.0 / self.n) if w is None else w
        return weighted_mean_pose(self.poses, w)

    def _resample(self, w: np.ndarray | None) -> np.ndarray:
        """4. Low-variance resampling (every step, or on low N_eff); returns the start of each
        run of copies of one parent (the groups the fuse step shares)."""
        s = self.settings
        self.last_indexes = None
        if w is None or not (
            s.resample == "every-step" or self._neff[-1] < s.neff_threshold * self.n
        ):
            return np.arange(self.n, dtype=np.int64)
        idx = resampling.low_variance_resample(w, self.rng)
        self.last_indexes = idx
        self.poses = self.poses[idx]
        self._trig = (self._trig[0][idx], self._trig[1][idx])
        self.grids.resample(idx)
        self.best = first_copy(idx, w, self.best)
        self.log_w = np.full(self.n, -np.log(self.n))
        self._n_resamples += 1
        return groups_of(idx)

    def _fuse(self, step: Step, contacts: np.ndarray, free: np.ndarray, groups) -> None:
        """5. Fuse the observations into every map (not in localisation mode)."""
        s, m = self.settings, self.model
        if s.mode == "localisation" or not (len(contacts) or len(free)):
            return
        directions = None
        if s.blob_side != "both" and len(contacts):
            directions = contact_directions(step, len(contacts), s.blob_side)
        reach = _reach(contacts, free, m)
        self.grids.fuse(
            self.poses, groups, contacts, free, m.free_delta, m.kernel, reach, self._trig,
            directions, s.fuse_order == "contacts-first",
        )  # fmt: skip
        self._parents.append(len(groups))
        self._peak_storage = max(self._peak_storage, self.grids.storage_bytes())

    def covariance(self) -> np.ndarray:
        """The online output's uncertainty after the last step ``(3, 3)``: the weighted
        second moment of the cloud about the output pose (x, y, heading wrapped), i.e. the
        filter's own mean squared error of its output (zero for one particle)."""
        return spread_about(*self._spread_of)

    def smoothed(self) -> np.ndarray | None:
        """The path ``(N, 3)`` of the highest-posterior particle after the last step: its pose
        at every step, following its ancestry back through the resamplings (the path along
        which its map, :meth:`map`, was built; GMapping's output). None if
        ``smoothed_output`` is off. Poses are kept as float32 (sub-micrometre here)."""
        if not self.settings.smoothed_output or not self._history:
            return None
        out = np.empty((len(self._history), 3))
        k = self.best  # index after the last step's resampling
        for n in range(len(self._history) - 1, -1, -1):
            poses, idx = self._history[n]
            if idx is not None:
                k = int(idx[k])  # the parent, an index before this step's resampling
            out[n] = poses[k]
        return out

    def map(self) -> GridMap:
        """The map of the highest-posterior particle after the last step."""
        spec = self.model.spec
        prob = grid.probability_from_units(self.grids.dense(self.best))
        return GridMap(prob, np.array(spec.origin), spec.resolution)

    def diagnostics(self) -> dict:
        g, spec = self.grids, self.model.spec
        neff = np.asarray(self._neff) if self._neff else np.array([float(self.n)])
        parents = np.asarray(self._parents) if self._parents else np.array([self.n])
        return {
            "mode": self.settings.mode,
            "free_weight": effective_free_weight(self.settings),  # the default resolved
            "n_particles_run": self.n,
            "n_steps": self._n_steps,
            "n_resamples": self._n_resamples,
            "neff_median": float(np.median(neff)),
            "neff_min": float(np.min(neff)),
            "neff_p05": float(np.percentile(neff, 5)),
            "fused_parents_median": float(np.median(parents)),
            "map_cells": [spec.ny, spec.nx],
            "tile_cells": spec.tile,
            "map_storage_bytes": g.storage_bytes(),
            "map_storage_bytes_peak": self._peak_storage,
            "map_pool_bytes": g.capacity * g.tile_bytes,
            "map_live_tiles_peak": g.peak_live_tiles,
            "map_unshared_bytes": self.n * spec.nx * spec.ny * 2,
        }


def _reach(contacts: np.ndarray, free: np.ndarray, m: Model) -> float:
    """The farthest (m) an updated cell can be from the pose this step."""
    r = 0.0
    if len(free):
        r = float(np.max(np.hypot(free[:, 0], free[:, 1])))
    if len(contacts):
        r = max(r, float(np.max(np.hypot(contacts[:, 0], contacts[:, 1]))) + m.blob_reach_m)
    return r
