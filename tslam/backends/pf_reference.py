"""A plain, slow reference implementation of the ``pf`` back-end, built from the formulas.

Same settings, same order of steps and the same random draws as
:class:`tslam.backends.particle_filter.ParticleFilter` (docs/definitions.md section 5 and the
fast filter's module docstring give the maths), but nothing else is shared with the code it
checks: it imports only the :class:`~tslam.backends.particle_filter.Settings` (the names and
defaults of the parameters). Its model (:class:`ReferenceModel`: the grid, the quantised
log-odds, the likelihood tables, the blob, the localisation map, the shaft model's distance
map and table), its motion, its swept-arc grouping, its observations, its resampler and its
weight arithmetic are written here from the definitions, one particle at a time, with whole
dense maps copied in full on resampling. Given the same generator the two filters must give
the same weights, resampling indexes, poses and maps; a wrong model in the fast filter then
shows as a disagreement instead of being shared by both.
Usable as a back-end by its path: ``tslam.backends.pf_reference:ReferenceParticleFilter``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tslam.backends.base import GridMap, RunContext, Step
from tslam.backends.particle_filter import Settings
from tslam.errors import TslamError
from tslam.sensors.laser import LaserScan
from tslam.sensors.whisker import WhiskerSweep

#: Stored log-odds units per nat (a cell holds round(100 logit(p))).
UNITS = 100
#: The shaft model's tabulated swept-point term: nodes per free_sigma_m and reach in sigmas.
TABLE_NODES_PER_SIGMA = 1024
TABLE_REACH_SIGMAS = 8.5


# ---------------------------------------------------------------- the model, from the settings
def wrap(a):
    return (np.asarray(a, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def compose(a, d) -> np.ndarray:
    """``a (+) d`` for one pose ``a`` and one motion ``d``, both ``(3,)``."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array(
        [a[0] + c * d[0] - s * d[1], a[1] + s * d[0] + c * d[1], float(wrap(a[2] + d[2]))]
    )


def units_of(p) -> np.ndarray:
    """``round(UNITS logit(p))``, the stored value of a cell of probability ``p``."""
    p = np.asarray(p, dtype=float)
    return np.rint(UNITS * np.log(p / (1.0 - p))).astype(np.int64)


def probability_of(units) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.asarray(units, dtype=float) / UNITS))


@dataclass(frozen=True)
class ReferenceModel:
    """What the reference derives once from the settings and the run context."""

    origin: tuple[float, float]  # the map's lower-left corner, world m
    resolution: float
    n: int  # cells a side
    fill: int  # value off the map and of a fresh map, units
    l_min: int
    l_max: int
    log_p: np.ndarray  # log-likelihood of a contact by cell value (index value - l_min)
    log_1mp: np.ndarray  # of a swept free point, the free weight applied
    blob: list  # (dx, dy, units) the contact blob's increments
    free_delta: int  # units added per swept free point
    base: np.ndarray | None  # (n, n) the localisation map, units
    free_weight: float
    clearance: np.ndarray | None = None  # (m, m) shaft model's signed distance, m
    clearance_origin: tuple[float, float] = (0.0, 0.0)
    clearance_resolution: float = 1.0
    free_nodes: np.ndarray | None = None  # the shaft model's table of the swept term
    free_values: np.ndarray | None = None

    def inside(self, ix, iy):
        return (ix >= 0) & (ix < self.n) & (iy >= 0) & (iy < self.n)


def map_centre(s: Settings, context: RunContext) -> np.ndarray:
    if isinstance(s.map_centre, tuple | list):
        return np.asarray(s.map_centre, dtype=float)
    if s.map_centre == "initial-pose" or (s.map_centre == "auto" and context.arena is None):
        return np.asarray(context.initial_pose, dtype=float)[:2].copy()
    if context.arena is None:
        raise TslamError("map_centre='arena' needs a log that carries its arena")
    x0, x1, y0, y1 = context.arena.bounds
    return np.array([(x0 + x1) / 2.0, (y0 + y1) / 2.0])


def free_weight_of(s: Settings) -> float:
    """The free points' exponent: the setting, else 1 in localisation and 0 in SLAM."""
    if s.free_weight is not None:
        return s.free_weight
    return 1.0 if s.mode == "localisation" else 0.0


def square_grid(centre, extent: float, resolution: float) -> tuple[tuple[float, float], int]:
    n = int(round(extent / resolution))
    if n < 1:
        raise TslamError(f"map extent {extent} m is less than one cell of {resolution} m")
    half = n * resolution / 2.0
    return (float(centre[0] - half), float(centre[1] - half)), n


def signed_distance(arena, origin, resolution: float, n: int) -> np.ndarray:
    """The true geometry's signed distance at every cell centre, row by row ``(n, n)``."""
    xs = origin[0] + (np.arange(n) + 0.5) * resolution
    ys = origin[1] + (np.arange(n) + 0.5) * resolution
    out = np.empty((n, n))
    for iy in range(n):
        out[iy] = arena.clearance(np.stack([xs, np.full(n, ys[iy])], -1))
    return out


def build_reference_model(context: RunContext, s: Settings) -> ReferenceModel:
    if s.mode == "localisation" and context.arena is None:
        raise TslamError("mode=localisation needs the true map: a log that carries its arena")
    centre = map_centre(s, context)
    origin, n = square_grid(centre, s.extent_m, s.resolution_m)
    l_min, l_max = (int(v) for v in units_of([s.p_min, s.p_max]))
    base = None
    extra = {}
    if s.mode == "localisation":
        # the feathered truth: p_solid in solid, p_free_space in free space, a linear ramp
        # across each surface over +-feather_m, optionally back to free deeper than solid_depth
        c = signed_distance(context.arena, origin, s.resolution_m, n)
        ramp = np.clip(0.5 - c / (2.0 * s.feather_m), 0.0, 1.0)
        if s.solid_depth_m is not None:
            depth_ramp = np.clip(0.5 + (c + s.solid_depth_m) / (2.0 * s.feather_m), 0.0, 1.0)
            ramp = np.minimum(ramp, depth_ramp)
        p = s.p_free_space + (s.p_solid - s.p_free_space) * ramp
        base = np.clip(units_of(p), l_min, l_max).astype(np.int16)
        fill = int(np.clip(units_of(s.p_free_space), l_min, l_max))
        if s.localisation_model == "clearance":
            if context.array is None:
                raise TslamError("localisation_model=clearance needs a whisker array")
            c_origin, m = square_grid(centre, s.extent_m, s.clearance_resolution_m)
            extra = {
                "clearance": signed_distance(context.arena, c_origin, s.clearance_resolution_m, m),
                "clearance_origin": c_origin,
                "clearance_resolution": s.clearance_resolution_m,
            }
            if s.tabulate_free_term and s.free_floor > 0:
                from scipy.special import ndtr

                step = s.free_sigma_m / TABLE_NODES_PER_SIGMA
                half = int(TABLE_REACH_SIGMAS * TABLE_NODES_PER_SIGMA)
                nodes = step * np.arange(-half, half + 1)
                values = np.log(s.free_floor + (1.0 - s.free_floor) * ndtr(nodes / s.free_sigma_m))
                extra |= {"free_nodes": nodes, "free_values": values}
    else:
        fill = int(units_of(s.p_prior))
    # per cell value l: a contact scores log max(p, floor), a swept point log max(1 - p, floor)
    p = probability_of(np.arange(l_min, l_max + 1))
    floor = max(s.likelihood_floor, 1e-300)
    log_p = np.log(np.maximum(p, floor))
    log_1mp = np.log(np.maximum(1.0 - p, floor))
    if s.free_reward == "penalty-only":  # never better than an unexplored cell
        log_1mp = np.minimum(log_1mp, math.log1p(-s.p_prior))
    weight = free_weight_of(s)
    if weight != 1.0:
        log_1mp = weight * log_1mp
    # the blob: n_blob Gaussians of sd r_blob, blob_strength nats at the centre each, over
    # the cells whose centres are within blob_cutoff r_blob of the contact cell's
    peak = s.n_blob * s.blob_strength * UNITS
    reach = s.blob_cutoff * s.r_blob
    k = int(math.floor(reach / s.resolution_m + 1e-9))
    blob = []
    for dy in range(-k, k + 1):
        for dx in range(-k, k + 1):
            d2 = (dx * dx + dy * dy) * s.resolution_m**2
            value = int(np.rint(peak * math.exp(-d2 / (2.0 * s.r_blob**2))))
            if d2 <= reach**2 * (1 + 1e-9) and value != 0:
                blob.append((dx, dy, value))
    return ReferenceModel(
        origin=origin, resolution=s.resolution_m, n=n, fill=fill, l_min=l_min, l_max=l_max,
        log_p=log_p, log_1mp=log_1mp, blob=blob,
        free_delta=-int(round(s.free_strength * UNITS)), base=base, free_weight=weight, **extra,
    )  # fmt: skip


# ---------------------------------------------------------------- a whisk's observations
def observations(step: Step) -> tuple[np.ndarray, np.ndarray]:
    contacts = np.asarray(step.contacts, dtype=float).reshape(-1, 2)
    free = np.asarray(step.free, dtype=float).reshape(-1, 2)
    if not (np.all(np.isfinite(contacts)) and np.all(np.isfinite(free))):
        raise TslamError(f"step {step.index}: contacts and free points must be finite")
    return contacts, free


def sweep_of(step: Step) -> WhiskerSweep | None:
    """The step's whisker sweep (whisker logs), else None."""
    return step.observation if isinstance(step.observation, WhiskerSweep) else None


def points_per_arc(step: Step) -> int:
    """A whisker's swept arc is its sweep's samples (whisker logs); else each point alone."""
    sweep = sweep_of(step)
    return 1 if sweep is None else int(np.shape(sweep.tips)[-2])


def contacts_from_deflection(step: Step, context: RunContext, contacts, overshoot: float):
    """``contact_point=deflection``: each contact at ``r = l overshoot / deflection`` from its
    whisker's base along the base-to-tip line (at most the tip)."""
    sweep = sweep_of(step)
    if step.deflection is None or sweep is None or context.array is None or not len(contacts):
        return contacts
    which = np.flatnonzero(np.asarray(sweep.contact, dtype=bool))
    deflection = np.asarray(step.deflection, dtype=float).reshape(-1)
    if len(which) != len(contacts) or len(deflection) != len(contacts):
        return contacts
    out = contacts.copy()
    for k, w in enumerate(which):
        base = np.asarray(context.array.base[w][:2], dtype=float)
        length = float(context.array.floor_length[w])
        d = contacts[k] - base
        norm = math.hypot(d[0], d[1])
        r = length * overshoot / max(deflection[k], 1e-12) if deflection[k] > 0 else length
        r = min(r, norm)
        out[k] = base + d * (r / max(norm, 1e-12) if norm > 0 else 1.0)
    return out


def blob_directions(step: Step, context: RunContext, n_contacts: int, side: str) -> np.ndarray:
    """The one-sided blob's direction per contact (head frame, unit or zero): from the
    whisker's base (``beyond``; the laser's position, else the head's origin, for other logs)
    or from the tip's last free sweep sample (``ahead``) to the contact."""
    contacts = np.asarray(step.contacts, dtype=float).reshape(-1, 2)
    origin = np.zeros((n_contacts, 2))
    sweep = sweep_of(step)
    hit = None if sweep is None else sweep.contact
    tips = None if sweep is None else sweep.tips
    if side == "ahead" and hit is not None and tips is not None:
        touching = np.asarray(tips, dtype=float)[np.asarray(hit, dtype=bool)]
        if len(touching) == n_contacts and touching.shape[1] >= 2:
            origin = touching[:, -2]
    elif hit is not None and context.array is not None:
        bases = np.asarray(context.array.base, dtype=float)[np.asarray(hit, dtype=bool), :2]
        if len(bases) == n_contacts:
            origin = bases
    elif isinstance(step.observation, LaserScan):
        origin = np.tile(np.asarray(step.observation.mount, dtype=float)[:2], (n_contacts, 1))
    out = np.zeros((n_contacts, 2))
    for k in range(n_contacts):
        d = contacts[k] - origin[k]
        norm = math.hypot(d[0], d[1])
        if norm > 0:
            out[k] = d / norm
    return out


# ---------------------------------------------------------------- maps and likelihoods
def world_cells(model: ReferenceModel, pose, cos_t: float, sin_t: float, points: np.ndarray):
    """Cell indexes ``(ix, iy)`` of head-frame ``points`` ``(P, 2)`` seen from ``pose``."""
    wx = pose[0] + cos_t * points[:, 0] - sin_t * points[:, 1]
    wy = pose[1] + sin_t * points[:, 0] + cos_t * points[:, 1]
    ix = np.floor((wx - model.origin[0]) / model.resolution).astype(np.int64)
    iy = np.floor((wy - model.origin[1]) / model.resolution).astype(np.int64)
    return ix, iy


def cell_values(model: ReferenceModel, dense, ix, iy) -> np.ndarray:
    """Values of cells ``(ix, iy)`` of a dense map, the background value outside it."""
    inside = model.inside(ix, iy)
    values = np.full(len(ix), model.fill, dtype=np.int64)
    values[inside] = dense[iy[inside], ix[inside]]
    return values


def log_likelihood(
    model: ReferenceModel, dense, pose, cos_t, sin_t, contacts, free, group=1, p_miss=0.0
) -> float:
    """Step 2 for one particle: the sum of per-point log-likelihoods in its map, each swept arc
    of ``group`` free points as the mixture ``log(p_miss + (1 - p_miss) exp(sum))``."""
    total = 0.0
    if len(contacts):
        v = cell_values(model, dense, *world_cells(model, pose, cos_t, sin_t, contacts))
        total += float(np.sum(model.log_p[v - model.l_min]))
    if len(free):
        v = cell_values(model, dense, *world_cells(model, pose, cos_t, sin_t, free))
        per_point = model.log_1mp[v - model.l_min]
        if p_miss > 0:
            if len(free) % group:
                raise TslamError(f"{len(free)} free points in arcs of {group}")
            arcs = per_point.reshape(-1, group).sum(axis=1)
            per_point = np.log(p_miss + (1.0 - p_miss) * np.exp(arcs))
        total += float(np.sum(per_point))
    return total


def log_or_minus_inf(x: float) -> float:
    return float(np.log(x)) if x > 0 else -np.inf


def clearance_log_likelihood(model: ReferenceModel, s: Settings, pose, step: Step, array) -> float:
    """Step 2 for one particle under ``localisation_model=clearance``, point by point: every
    shaft point of every sweep sample, placed by ``pose``, its signed distance interpolated
    bilinearly between the four nearest cell centres; a swept point scores
    ``log((1 - free_floor) Phi(d / free_sigma) + free_floor)`` (times the free weight; with
    ``tabulate_free_term`` and a floor, read from this module's own table of that formula by
    linear interpolation, as the fast filter reads its table), a touching
    whisker's contact ``log(contact_floor + exp(-m^2 / 2 contact_sigma^2))`` with ``m`` the
    least distance along its shaft at contact; a pressed whisker (its sweep turned by less than
    ``pressed_deg``) scores no swept points and ``m`` clipped at 0 from below."""
    from scipy.special import log_ndtr

    values, res = model.clearance, model.clearance_resolution
    ox, oy = model.clearance_origin
    m_cells = values.shape[0]
    tips = np.asarray(sweep_of(step).tips, dtype=float)
    hit = np.asarray(sweep_of(step).contact, dtype=bool)
    c, sn = np.cos(pose[2]), np.sin(pose[2])

    def distance(hx: float, hy: float) -> float:
        wx = pose[0] + c * hx - sn * hy
        wy = pose[1] + sn * hx + c * hy
        fx = (wx - ox) / res - 0.5
        fy = (wy - oy) / res - 0.5
        ix = min(max(int(np.floor(fx)), 0), m_cells - 2)
        iy = min(max(int(np.floor(fy)), 0), m_cells - 2)
        ax, ay = min(max(fx - ix, 0.0), 1.0), min(max(fy - iy, 0.0), 1.0)
        return float(
            (1 - ax) * (1 - ay) * values[iy, ix]
            + ax * (1 - ay) * values[iy, ix + 1]
            + (1 - ax) * ay * values[iy + 1, ix]
            + ax * ay * values[iy + 1, ix + 1]
        )

    free_total, contact_total = 0.0, 0.0
    for w in range(tips.shape[0]):
        bx, by = float(array.base[w, 0]), float(array.base[w, 1])
        # pressed: touching, and the sweep turned the shaft by less than pressed_deg
        turn = np.arctan2(tips[w, -1, 1] - by, tips[w, -1, 0] - bx) - np.arctan2(
            tips[w, 0, 1] - by, tips[w, 0, 0] - bx
        )
        pressed = bool(hit[w]) and abs(np.angle(np.exp(1j * turn))) < np.radians(s.pressed_deg)
        for a in range(tips.shape[1]):
            ds = [
                distance(bx + f * (tips[w, a, 0] - bx), by + f * (tips[w, a, 1] - by))
                for f in s.shaft_fractions
            ]
            if pressed and a < tips.shape[1] - 1:
                continue  # not swept free: the shaft was at the surface all along
            if hit[w] and a == tips.shape[1] - 1:
                m = max(min(ds), 0.0) if pressed else min(ds)
                contact_total += float(
                    np.logaddexp(
                        log_or_minus_inf(s.contact_floor), -0.5 * (m / s.contact_sigma_m) ** 2
                    )
                )
            else:
                for d in ds:
                    if model.free_values is not None:
                        free_total += float(np.interp(d, model.free_nodes, model.free_values))
                        continue
                    log_p_free = float(log_ndtr(d / s.free_sigma_m))
                    free_total += float(
                        np.logaddexp(
                            np.log1p(-s.free_floor) + log_p_free, log_or_minus_inf(s.free_floor)
                        )
                    )
    return model.free_weight * free_total + contact_total


def fuse(
    model: ReferenceModel, dense, pose, cos_t, sin_t, contacts, free, directions=None,
    free_last=False,
) -> None:  # fmt: skip
    """Step 5 for one particle, in place: free points then contact blobs (or the reverse).

    Within each phase the increments have one sign and are clamped on that side only, so the
    clamped sum equals the fast filter's point-by-point clamping.
    """
    acc = dense.astype(np.int64)

    def free_phase(acc):
        if len(free):
            ix, iy = world_cells(model, pose, cos_t, sin_t, free)
            for x, y in zip(ix, iy, strict=True):
                if model.inside(x, y):
                    acc[y, x] += model.free_delta
            acc = np.maximum(acc, model.l_min)
        return acc

    if not free_last:
        acc = free_phase(acc)
    if len(contacts):
        cx, cy = world_cells(model, pose, cos_t, sin_t, contacts)
        for k in range(len(contacts)):
            if directions is not None:  # one-sided: only offsets at or beyond the contact
                ux = cos_t * directions[k, 0] - sin_t * directions[k, 1]
                uy = sin_t * directions[k, 0] + cos_t * directions[k, 1]
            for dx, dy, value in model.blob:
                if directions is not None and dx * ux + dy * uy < 0.0:
                    continue
                x, y = cx[k] + dx, cy[k] + dy
                if model.inside(x, y):
                    acc[y, x] += value
        acc = np.minimum(acc, model.l_max)
    if free_last:
        acc = free_phase(acc)
    dense[...] = acc


# ---------------------------------------------------------------- weights and resampling
def normalised_log_weights(log_w: np.ndarray) -> np.ndarray:
    """``log w - log sum exp(log w)``."""
    top = float(np.max(log_w))
    return log_w - (top + math.log(sum(math.exp(v - top) for v in log_w)))


def weighted_mean_pose(poses: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``sum w_i (x_i, y_i)`` and the circular mean heading."""
    x = sum(w[i] * poses[i, 0] for i in range(len(w)))
    y = sum(w[i] * poses[i, 1] for i in range(len(w)))
    sin_sum = sum(w[i] * math.sin(poses[i, 2]) for i in range(len(w)))
    cos_sum = sum(w[i] * math.cos(poses[i, 2]) for i in range(len(w)))
    return np.array([x, y, math.atan2(sin_sum, cos_sum)])


def low_variance_resample(w: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Probabilistic Robotics, table 4.4: one ``u = rng.random()``, pointers ``(u + m) / N``,
    each taking the first particle whose cumulative weight exceeds it."""
    n = len(w)
    w = w / np.sum(w)
    u = rng.random()
    out = np.empty(n, dtype=np.int64)
    i, cumulative = 0, w[0]
    for m in range(n):
        pointer = (u + m) / n
        while pointer >= cumulative and i < n - 1:
            i += 1
            cumulative += w[i]
        out[m] = i
    return out


def first_copy(indexes: np.ndarray, w: np.ndarray, best: int) -> int:
    """The new index of old particle ``best``; if it left no copy, the best surviving one."""
    for new, old in enumerate(indexes):
        if old == best:
            return new
    return int(np.argmax(w[indexes]))


def second_moment(poses: np.ndarray, w: np.ndarray, about: np.ndarray) -> np.ndarray:
    """``sum_i w_i d_i d_i^T`` ``(3, 3)`` one particle at a time, ``d_i = poses[i] - about`` with
    the heading wrapped."""
    cov = np.zeros((3, 3))
    for i in range(len(poses)):
        d = poses[i] - about
        d[2] = wrap(d[2])
        cov += w[i] * np.outer(d, d)
    return cov


class ReferenceParticleFilter:
    """The reference filter: whole maps per particle. Same interface as ``ParticleFilter``."""

    Settings = Settings

    def __init__(self, context: RunContext, rng: np.random.Generator, **settings):
        self.settings = Settings(**settings)
        self.rng = rng
        self.context = context
        self.model = build_reference_model(context, self.settings)
        m = self.model
        self.n = 1 if self.settings.mode == "mapping" else self.settings.n_particles
        self.poses = np.tile(np.asarray(context.initial_pose, dtype=float), (self.n, 1))
        self.log_w = np.full(self.n, -np.log(self.n))
        if m.base is not None:
            one = m.base.astype(np.int16)
        else:
            one = np.full((m.n, m.n), m.fill, dtype=np.int16)
        self.maps = np.repeat(one[None], self.n, axis=0)
        self.paths = np.zeros((self.n, 0, 3))  # every particle's whole path, copied whole
        self.best = 0
        self._started = False
        self.last_weights: np.ndarray | None = None  # for tests: the normalised weights
        self.last_indexes: np.ndarray | None = None  # for tests: the resampling indexes
        self._spread: tuple | None = None  # (weighed poses, weights, output) for covariance()

    def _motion(self, step: Step) -> None:
        """Step 1: ``pose_i (+) (odometry + motion_noise_scale * sigma * z_i)``, one
        ``rng.standard_normal((N, 3))`` draw."""
        z = self.rng.standard_normal((self.n, 3))
        sigma = self.settings.motion_noise_scale * np.asarray(step.odometry_sigma, dtype=float)
        odometry = np.asarray(step.odometry, dtype=float)
        self.poses = np.array(
            [compose(self.poses[i], odometry + sigma * z[i]) for i in range(self.n)]
        )

    def step(self, step: Step) -> np.ndarray:
        s, m = self.settings, self.model
        contacts, free = observations(step)
        if s.contact_point == "deflection":
            contacts = contacts_from_deflection(
                step, self.context, contacts, np.radians(s.overshoot_deg)
            )
        gain = None  # proposal_samples > 1: each particle's log-weight increment
        if self._started and s.mode != "mapping" and s.proposal_samples > 1:
            gain = self._sampled_proposal(step)
        elif self._started and s.mode != "mapping":
            self._motion(step)
        elif self._started:
            odometry = np.asarray(step.odometry, dtype=float)
            self.poses = np.array([compose(p, odometry) for p in self.poses])
        self._started = True
        cos_t, sin_t = np.cos(self.poses[:, 2]), np.sin(self.poses[:, 2])
        self.paths = np.concatenate([self.paths, self.poses[:, None, :]], axis=1)

        self.last_indexes = None
        if self.n > 1:
            if gain is not None:  # proposal_samples > 1: weighed while moving
                loglik = None
            elif m.clearance is not None:
                loglik = np.array(
                    [
                        clearance_log_likelihood(m, s, self.poses[i], step, self.context.array)
                        for i in range(self.n)
                    ]
                )
            else:
                group = points_per_arc(step)
                loglik = np.array(
                    [
                        log_likelihood(
                            m,
                            self.maps[i],
                            self.poses[i],
                            cos_t[i],
                            sin_t[i],
                            contacts,
                            free,
                            group,
                            s.p_miss,
                        )  # fmt: skip
                        for i in range(self.n)
                    ]
                )
            if loglik is not None:
                gain = s.likelihood_gain * loglik
            log_w = normalised_log_weights(self.log_w + gain)
            w = np.exp(log_w)
            self.last_weights = w
            self.best = int(np.argmax(w))
            mean_pose = weighted_mean_pose(self.poses, w)
            weighed = self.poses
            neff = 1.0 / float(np.sum(w * w))
            if s.resample == "every-step" or neff < s.neff_threshold * self.n:
                idx = low_variance_resample(w, self.rng)
                self.last_indexes = idx
                self.poses = self.poses[idx]
                cos_t, sin_t = cos_t[idx], sin_t[idx]
                self.maps = self.maps[idx]
                self.paths = self.paths[idx]
                self.best = first_copy(idx, w, self.best)
                log_w = np.full(self.n, -np.log(self.n))
            self.log_w = log_w
        pose = self.poses[self.best].copy()
        if s.output == "mean" and self.n > 1:
            pose = mean_pose
        self._spread = (weighed, w, pose) if self.n > 1 else None

        if s.mode != "localisation":
            directions = None
            if s.blob_side != "both" and len(contacts):
                directions = blob_directions(step, self.context, len(contacts), s.blob_side)
            for i in range(self.n):
                fuse(
                    m, self.maps[i], self.poses[i], cos_t[i], sin_t[i], contacts, free,
                    directions, s.fuse_order == "contacts-first",
                )  # fmt: skip
        if self.last_indexes is not None and s.regularise_bandwidth > 0:
            self._regularise(weighed, w)
        return pose

    def covariance(self) -> np.ndarray:
        """The output's uncertainty after the last step, one particle at a time: the sum of
        ``w_i d_i d_i^T`` over the cloud as weighed (before resampling), ``d_i`` its pose minus
        the output pose with the heading wrapped; zero for one particle."""
        if self._spread is None:
            return np.zeros((3, 3))
        return second_moment(*self._spread)

    def _regularise(self, weighed: np.ndarray, w: np.ndarray) -> None:
        """Step 6, one particle at a time: shrink towards the weighed cloud's mean by
        ``a = sqrt(1 - h^2)`` and add ``h`` times its covariance's symmetric root times ``z``."""
        h = self.settings.regularise_bandwidth
        mean = weighted_mean_pose(weighed, w)
        val, vec = np.linalg.eigh(second_moment(weighed, w, mean))
        root = vec @ np.diag(np.sqrt(np.clip(val, 0.0, None))) @ vec.T
        z = self.rng.standard_normal((self.n, 3))
        a = math.sqrt(1.0 - h * h)
        for i in range(self.n):
            d = self.poses[i] - mean
            d[2] = wrap(d[2])
            x = mean + a * d + h * (root @ z[i])
            x[2] = wrap(x[2])
            self.poses[i] = x

    def _sampled_proposal(self, step: Step) -> np.ndarray:
        """``proposal_samples = K``, one particle and one candidate at a time: K motions per
        particle (the same draws as the fast filter), one kept by the inverse CDF of their
        likelihoods at ``u``; returns the log of each particle's mean tempered likelihood."""
        s, m, k = self.settings, self.model, self.settings.proposal_samples
        z = self.rng.standard_normal((self.n, k, 3))
        u = self.rng.random(self.n)
        sigma = s.motion_noise_scale * np.asarray(step.odometry_sigma, dtype=float)
        odometry = np.asarray(step.odometry, dtype=float)
        gain = np.empty(self.n)
        for i in range(self.n):
            cand = [compose(self.poses[i], odometry + sigma * z[i, j]) for j in range(k)]
            ll = [
                s.likelihood_gain * clearance_log_likelihood(m, s, c, step, self.context.array)
                for c in cand
            ]
            top = max(ll) if math.isfinite(max(ll)) else 0.0
            lik = [math.exp(x - top) for x in ll]
            total = sum(lik)
            chosen, running = k - 1, 0.0
            for j in range(k):
                running += lik[j]
                if running / (total if total > 0 else 1.0) >= u[i]:
                    chosen = j
                    break
            self.poses[i] = cand[chosen]
            gain[i] = (math.log(total / k) if total > 0 else -math.inf) + top
        return gain

    def smoothed(self) -> np.ndarray | None:
        """The final highest-posterior particle's path, kept whole per particle."""
        if not self.settings.smoothed_output or self.paths.shape[1] == 0:
            return None
        return self.paths[self.best].copy()

    def map(self) -> GridMap:
        m = self.model
        prob = probability_of(self.maps[self.best])
        return GridMap(prob, np.array(m.origin), m.resolution)

    def diagnostics(self) -> dict:
        return {"mode": self.settings.mode, "n_particles_run": self.n}
