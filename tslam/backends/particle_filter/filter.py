"""The ``pf`` back-end's class (:class:`ParticleFilter`): its state between steps and the order
of a step's updates; the maths is in :mod:`tslam.backends.particle_filter` (the package's
docstring) and its modules."""

from __future__ import annotations

import logging

import numpy as np

from tslam import geometry, grid, resampling
from tslam.backends.base import GridMap, RunContext, Step
from tslam.backends.particle_filter.clearance import clearance_log_likelihood
from tslam.backends.particle_filter.maths import (
    first_copy,
    groups_of,
    motion,
    normalised_log_weights,
    regularise,
    sampled_proposal,
    spread_about,
    weighted_mean_pose,
)
from tslam.backends.particle_filter.model import Model, build_model
from tslam.backends.particle_filter.observations import (
    contact_directions,
    contacts_from_deflection,
    free_group_size,
    observations,
    shaft_points,
    whisker_sweep,
)
from tslam.backends.particle_filter.settings import Settings, effective_free_weight

log = logging.getLogger(__name__)


class ParticleFilter:
    """The ``pf`` back-end: :mod:`tslam.backends.particle_filter` gives the maths, :class:`Settings`
    the settings."""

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
        """One whisk: motion -> weight -> output -> resample -> fuse (the package docstring)."""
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
        if s.grow_map:
            xy = self.poses[:, :2]
            self.grids.grow_to_cover(xy.min(0) - reach, xy.max(0) + reach)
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
        spec = self.grids.spec
        prob = grid.probability_from_units(self.grids.dense(self.best))
        return GridMap(prob, np.array(spec.origin), spec.resolution)

    def diagnostics(self) -> dict:
        g, spec = self.grids, self.grids.spec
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
