"""A plain, slow reference implementation of the ``pf`` back-end's maths.

Same settings, same order of steps and the same random draws as
:class:`tslam.backends.particle_filter.ParticleFilter` (read its module docstring for the
maths), but each particle owns a whole dense map, copied in full when it is resampled, and
every update is ordinary numpy over one particle at a time. It exists to be checked against:
given the same generator it must produce the same weights, resampling indexes, poses and maps.
Usable as a back-end by its path: ``tslam.backends.pf_reference:ReferenceParticleFilter``.
"""

from __future__ import annotations

import math

import numpy as np

from tslam import geometry, grid, resampling
from tslam.backends.base import GridMap, RunContext, Step
from tslam.backends.particle_filter import (
    Model,
    Settings,
    build_model,
    contact_directions,
    contacts_from_deflection,
    first_copy,
    free_group_size,
    motion,
    normalised_log_weights,
    observations,
    weighted_mean_pose,
)


def world_cells(model: Model, pose: np.ndarray, cos_t: float, sin_t: float, points: np.ndarray):
    """Cell indexes ``(ix, iy)`` of head-frame ``points`` ``(P, 2)`` seen from ``pose``."""
    wx = pose[0] + cos_t * points[:, 0] - sin_t * points[:, 1]
    wy = pose[1] + sin_t * points[:, 0] + cos_t * points[:, 1]
    spec = model.spec
    ix = np.floor((wx - spec.origin[0]) / spec.resolution).astype(np.int64)
    iy = np.floor((wy - spec.origin[1]) / spec.resolution).astype(np.int64)
    return ix, iy


def cell_values(model: Model, dense: np.ndarray, ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
    """Values of cells ``(ix, iy)`` of a dense map, the background value outside it."""
    inside = model.spec.inside(ix, iy)
    values = np.full(len(ix), model.fill, dtype=np.int64)
    values[inside] = dense[iy[inside], ix[inside]]
    return values


def log_likelihood(
    model: Model, dense, pose, cos_t, sin_t, contacts, free, group=1, p_miss=0.0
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
            arcs = per_point.reshape(-1, group).sum(axis=1)
            per_point = np.log(p_miss + (1.0 - p_miss) * np.exp(arcs))
        total += float(np.sum(per_point))
    return total


def log_or_minus_inf(x: float) -> float:
    return float(np.log(x)) if x > 0 else -np.inf


def clearance_log_likelihood(model: Model, s: Settings, pose, step: Step, array) -> float:
    """Step 2 for one particle under ``localisation_model=clearance``, point by point: every
    shaft point of every sweep sample, placed by ``pose``, its signed distance interpolated
    bilinearly between the four nearest cell centres; a swept point scores
    ``log((1 - free_floor) Phi(d / free_sigma) + free_floor)`` (times the free weight; read from
    the model's table by linear interpolation when ``free_floor > 0``, as the fast filter does:
    the table itself is tested against this formula), a touching
    whisker's contact ``log(contact_floor + exp(-m^2 / 2 contact_sigma^2))`` with ``m`` the
    least distance along its shaft at contact; a pressed whisker (its sweep turned by less than
    ``pressed_deg``) scores no swept points and ``m`` clipped at 0 from below."""
    from scipy.special import log_ndtr

    spec, values = model.clearance_spec, model.clearance
    tips = np.asarray(step.extras["sweep_tips"], dtype=float)
    hit = np.asarray(step.extras["contact"], dtype=bool)
    c, sn = np.cos(pose[2]), np.sin(pose[2])

    def distance(hx: float, hy: float) -> float:
        wx = pose[0] + c * hx - sn * hy
        wy = pose[1] + sn * hx + c * hy
        fx = (wx - spec.origin[0]) / spec.resolution - 0.5
        fy = (wy - spec.origin[1]) / spec.resolution - 0.5
        ix = min(max(int(np.floor(fx)), 0), spec.nx - 2)
        iy = min(max(int(np.floor(fy)), 0), spec.ny - 2)
        ax, ay = min(max(fx - ix, 0.0), 1.0), min(max(fy - iy, 0.0), 1.0)
        return float(
            (1 - ax) * (1 - ay) * values[iy, ix]
            + ax * (1 - ay) * values[iy, ix + 1]
            + (1 - ax) * ay * values[iy + 1, ix]
            + ax * ay * values[iy + 1, ix + 1]
        )

    nodes = model.free_table_start + model.free_table_step * np.arange(len(model.free_table))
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
                    if len(model.free_table):  # the same table, read by numpy's interpolation
                        free_total += float(np.interp(d, nodes, model.free_table))
                        continue
                    log_p_free = float(log_ndtr(d / s.free_sigma_m))
                    free_total += float(
                        np.logaddexp(
                            np.log1p(-s.free_floor) + log_p_free, log_or_minus_inf(s.free_floor)
                        )
                    )
    return model.free_weight * free_total + contact_total


def fuse(
    model: Model, dense, pose, cos_t, sin_t, contacts, free, directions=None, free_last=False
) -> None:
    """Step 5 for one particle, in place: free points then contact blobs (or the reverse).

    Within each phase the increments have one sign and are clamped on that side only, so the
    clamped sum equals the fast filter's point-by-point clamping.
    """
    spec = model.spec
    acc = dense.astype(np.int64)

    def free_phase(acc):
        if len(free):
            ix, iy = world_cells(model, pose, cos_t, sin_t, free)
            ok = spec.inside(ix, iy)
            np.add.at(acc, (iy[ok], ix[ok]), model.free_delta)
            acc = np.maximum(acc, model.l_min)
        return acc

    if not free_last:
        acc = free_phase(acc)
    if len(contacts):
        cx, cy = world_cells(model, pose, cos_t, sin_t, contacts)
        dy, dx, value = model.kernel
        ix = (cx[:, None] + dx[None, :]).ravel()
        iy = (cy[:, None] + dy[None, :]).ravel()
        inc = np.broadcast_to(value, (len(cx), len(value))).ravel()
        ok = spec.inside(ix, iy)
        if directions is not None:
            ux = cos_t * directions[:, 0] - sin_t * directions[:, 1]
            uy = sin_t * directions[:, 0] + cos_t * directions[:, 1]
            ok &= ((dx[None, :] * ux[:, None] + dy[None, :] * uy[:, None]) >= 0.0).ravel()
        np.add.at(acc, (iy[ok], ix[ok]), inc[ok])
        acc = np.minimum(acc, model.l_max)
    if free_last:
        acc = free_phase(acc)
    dense[...] = acc


def second_moment(poses: np.ndarray, w: np.ndarray, about: np.ndarray) -> np.ndarray:
    """``sum_i w_i d_i d_i^T`` ``(3, 3)`` one particle at a time, ``d_i = poses[i] - about`` with
    the heading wrapped (the fast filter's ``spread_about``)."""
    cov = np.zeros((3, 3))
    for i in range(len(poses)):
        d = poses[i] - about
        d[2] = geometry.wrap_angle(d[2])
        cov += w[i] * np.outer(d, d)
    return cov


class ReferenceParticleFilter:
    """The reference filter: whole maps per particle. Same interface as ``ParticleFilter``."""

    Settings = Settings

    def __init__(self, context: RunContext, rng: np.random.Generator, **settings):
        self.settings = Settings(**settings)
        self.rng = rng
        self.context = context
        self.model = build_model(context, self.settings)
        m = self.model
        self.n = 1 if self.settings.mode == "mapping" else self.settings.n_particles
        self.poses = np.tile(np.asarray(context.initial_pose, dtype=float), (self.n, 1))
        self.log_w = np.full(self.n, -np.log(self.n))
        if m.base is not None:
            one = m.base.astype(np.int16)
        else:
            one = np.full((m.spec.ny, m.spec.nx), m.fill, dtype=np.int16)
        self.maps = np.repeat(one[None], self.n, axis=0)
        self.paths = np.zeros((self.n, 0, 3))  # every particle's whole path, copied whole
        self.best = 0
        self._started = False
        self.last_weights: np.ndarray | None = None  # for tests: the normalised weights
        self.last_indexes: np.ndarray | None = None  # for tests: the resampling indexes
        self._spread: tuple | None = None  # (weighed poses, weights, output) for covariance()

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
            self.poses = motion(self.poses, step, self.rng, s.motion_noise_scale)
        elif self._started:
            self.poses = geometry.compose(self.poses, np.asarray(step.odometry, dtype=float))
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
                            free_group_size(step),
                            s.p_miss,
                        )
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
            neff = resampling.effective_sample_size(w)
            if s.resample == "every-step" or neff < s.neff_threshold * self.n:
                idx = resampling.low_variance_resample(w, self.rng)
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
                directions = contact_directions(step, self.context, len(contacts), s.blob_side)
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
            d[2] = geometry.wrap_angle(d[2])
            x = mean + a * d + h * (root @ z[i])
            x[2] = geometry.wrap_angle(x[2])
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
            cand = [geometry.compose(self.poses[i], odometry + sigma * z[i, j]) for j in range(k)]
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
        spec = self.model.spec
        prob = grid.probability_from_units(self.maps[self.best])
        return GridMap(prob, np.array(spec.origin), spec.resolution)

    def diagnostics(self) -> dict:
        return {"mode": self.settings.mode, "n_particles_run": self.n}
