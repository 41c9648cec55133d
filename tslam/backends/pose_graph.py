"""The pose-graph back-end ``graph`` (docs/definitions.md, section 6): keyframes, tactile submaps, loop closures.

One ``Pose2`` variable per step (whisk or scan), key = step index; an odometry factor
(``BetweenFactorPose2``) between consecutive steps with the step's ``odometry_sigma`` (the
odometry model at the run's noise level, floored at ``min_odometry_sigma``).

Per step (:meth:`PoseGraph.step`): 1. motion (the odometry factor; the online pose moves by the
odometry); 2. the step's observations are kept (head frame); 3. every ``keyframe_interval``
steps a keyframe: its **submap** is the contacts (and free points) of the last
``submap_steps`` steps placed by odometry in the keyframe's frame; iSAM2 takes the buffered
variables and factors; then **loop closures**:

- candidates: earlier keyframes at least ``loop_min_gap`` steps back whose estimated position
  is near, gated by the Mahalanobis distance ``dp^T (S + near_m^2 I)^-1 dp <= candidate_chi2``,
  ``S`` the sum of the two keyframes' marginal position covariances from iSAM2 (in the world
  frame); the ``max_candidates`` nearest (by that distance) are matched;
- matching (:func:`tslam.matching.match`): the current submap against the candidate's
  reference, the contacts of steps ``j - reference_steps .. j + reference_steps`` placed by
  the current estimate in ``j``'s frame; correlative search around the estimated relative
  pose, ``search_sigmas`` marginal sigmas wide (clipped to ``search_xy_min/max_m``,
  ``search_theta_min/max``), then ICP;
- verification: ``score >= min_score``, ``overlap >= min_overlap``,
  ``ambiguity <= max_ambiguity``, and the innovation (match against estimate) within
  ``innovation_chi2`` of its covariance; covariances of the relative pose are of ``(x, y)`` in
  ``j``'s frame and are rotated into ``k``'s (the frame of gtsam's Between residual) before the
  test and the factor (``to_k_frame``); ``loop_information="observed"`` keeps only the
  directions the match observes better than the estimate (``min_information_gain``); a match
  whose search score is below ``min_score - early_reject_margin`` stops after the search;
- robustness: with ``consistency="pairwise"`` a verified loop waits (``consistency_window``
  keyframes at most) for another verified loop it agrees with: the cycle
  ``z_a (+) x_k_a^-1 x_k_b (+) z_b^-1 (+) x_j_b^-1 x_j_a`` must be the identity within
  ``consistency_chi2``; both are then added. Loop factors carry a robust kernel
  (``robust_kernel`` on the whitened residual, ``robust_param``) online.

Outputs: :meth:`step` returns the online estimate (iSAM2 at the last keyframe, then odometry);
:meth:`smoothed` re-optimises the whole graph in batch after the last step (``smoother``:
``"gnc"`` graduated non-convexity with the odometry as known inliers, or ``"lm"``), with the
loops added online (``smoother_loops="added"``) or every verified loop (``"verified"``, GNC
then decides). :meth:`map` counts contacts (hits) and free points per cell at the smoothed
poses: ``p = (hits + p_prior * prior_count) / (hits + free + prior_count)``. After the batch,
``prune_chi2`` (loop residuals) and ``odometry_check_chi2`` (each loop's span against dead
reckoning, in the odometry's covariance) drop loops and re-optimise (``prune_rounds``).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pydantic

from tslam import geometry
from tslam import matching as sm
from tslam.backends import touch_map
from tslam.backends.base import GridMap, RunContext, Step
from tslam.backends.graph_optimizer import IncrementalOptimizer, PoseGraphOptimizer
from tslam.errors import TslamError
from tslam.odometry import propagate_covariance

log = logging.getLogger(__name__)

_CHI2_3_99 = 11.345


class Settings(pydantic.BaseModel):
    """Settings of the ``graph`` back-end (lengths m, angles rad, counts in steps)."""

    model_config = pydantic.ConfigDict(extra="forbid")

    keyframe_interval: int = pydantic.Field(5, ge=1, description="steps between keyframes")
    submap_steps: int = pydantic.Field(6, ge=1, description="steps in a keyframe's submap")
    reference_steps: int = pydantic.Field(
        6, ge=0, description="steps either side of a keyframe in its reference"
    )
    submap_voxel_m: float = pydantic.Field(0.005, ge=0, description="contact downsampling")
    submap_range_m: float | None = pydantic.Field(
        None, gt=0, description="drop submap points farther from the keyframe (None: keep)"
    )
    free_voxel_m: float = pydantic.Field(0.02, ge=0, description="free-point downsampling")
    match_region: Literal["all", "observed"] = pydantic.Field(
        "all",
        description="score a match over all source contacts, or only over those inside what "
        "the reference observed (within observed_radius_m of its contacts and free points; "
        "tslam.matching.correlative_search)",
    )
    observed_radius_m: float = pydantic.Field(
        0.04, gt=0, description="reach of a reference point's observation (match_region)"
    )
    min_observed_fraction: float = pydantic.Field(
        0.5, gt=0, le=1, description="match_region=observed: least fraction of contacts inside"
    )
    min_submap_points: int = pydantic.Field(20, ge=3, description="fewer: not matched")
    min_odometry_sigma: tuple[float, float, float] = pydantic.Field(
        (1e-4, 1e-4, 1e-4), description="floor of the odometry factors' sigmas (m, m, rad)"
    )
    front_end: Literal["submaps", "map"] = pydantic.Field(
        "map",
        description="loop closures between keyframe submaps (candidates, matching, "
        "verification below), or of each keyframe against the map of every older contact "
        "with degeneracy-aware information (tslam.backends.touch_map, map_matching)",
    )
    map_matching: touch_map.MapSettings = pydantic.Field(
        default_factory=touch_map.MapSettings, description="front_end=map: its settings"
    )
    odometry_source: Literal["odometry", "scan-match"] = pydantic.Field(
        "odometry",
        description="odometry factors from the step's odometry, or from its scan-matched "
        "increment (tslam.matching.scan_odometry, laser logs)",
    )
    # matching
    field_resolution_m: float = pydantic.Field(
        0.01, gt=0, description="cell of the matcher's likelihood field"
    )
    field_sigma_m: float = pydantic.Field(0.02, gt=0, description="likelihood field width")
    free_weight: float = pydantic.Field(0.5, ge=0, description="free points crossing contacts")
    search_levels: int = pydantic.Field(3, ge=0, description="branch-and-bound levels")
    distinct_xy_m: float = pydantic.Field(0.08, gt=0, description="runner-up peak distance")
    distinct_theta: float = pydantic.Field(0.15, gt=0, description="runner-up peak angle")
    icp_method: Literal[
        "point-to-line", "point-to-point", "open3d-point-to-point", "open3d-point-to-plane", "none"
    ] = pydantic.Field("point-to-line", description="refinement after the correlative search")
    icp_max_distance_m: float = pydantic.Field(0.04, gt=0, description="ICP correspondence gate")
    overlap_distance_m: float = pydantic.Field(
        0.02, gt=0, description="a source point this close to the reference overlaps it"
    )
    point_sigma_m: float = pydantic.Field(0.02, gt=0, description="per point, information")
    independent_points: float = pydantic.Field(
        10.0, gt=0, description="a submap's points count as this many, information"
    )
    match_covariance: Literal["sampled", "hessian"] = pydantic.Field(
        "sampled",
        description="a match's covariance: sampled from the search's scores, or the ICP Hessian",
    )
    match_min_sigma: tuple[float, float, float] = pydantic.Field(
        (0.01, 0.01, 0.03), description="floor of a match's sigmas (m, m, rad)"
    )
    match_max_sigma: tuple[float, float, float] = pydantic.Field(
        (1.0, 1.0, 1.0),
        description="ceiling of a match's sigmas (m, m, rad): a featureless direction's",
    )
    # candidates
    loop_min_gap: int = pydantic.Field(12, ge=1, description="steps between loop ends")
    far_gap: int = pydantic.Field(200, ge=1, description="loops this long are 'far'")
    near_m: float = pydantic.Field(0.15, ge=0, description="submaps this close overlap")
    candidate_chi2: float = pydantic.Field(9.21, gt=0, description="2-dof position gate")
    overlap_reach_m: float | None = pydantic.Field(
        None,
        gt=0,
        description="keyframes farther apart (estimated) than this plus the largest search "
        "window cannot be brought to overlap: not candidates (None: no such gate)",
    )
    max_candidates: int = pydantic.Field(3, ge=0, description="matches per keyframe")
    relative_covariance: Literal["marginals", "joint"] = pydantic.Field(
        "marginals",
        description="the relative pose's covariance for the window and the innovation gate: "
        "the smaller of the two marginals' sum (their correlation ignored) and the odometry's, "
        "or exact from iSAM2's joint marginal of the two poses",
    )
    search_sigmas: float = pydantic.Field(
        3.0, gt=0, description="search window, in sigmas of the relative pose's covariance"
    )
    search_xy_min_m: float = pydantic.Field(0.05, gt=0, description="smallest search half-width")
    search_xy_max_m: float = pydantic.Field(
        0.2,
        gt=0,
        description="largest search half-width: bounds the work; at it the window is 'clipped'",
    )
    search_theta_min: float = pydantic.Field(0.1, gt=0, description="smallest search half-angle")
    search_theta_max: float = pydantic.Field(
        0.6, gt=0, description="largest search half-angle: bounds the work"
    )
    # verification and robustness
    min_score: float = pydantic.Field(
        0.5, description="least match score (mean likelihood field under the source)"
    )
    early_reject_margin: float | None = pydantic.Field(
        0.1,
        ge=0,
        description="stop a match (no ICP, no information) whose search score is below "
        "min_score minus this; None: never",
    )
    min_overlap: float = pydantic.Field(
        0.6, ge=0, le=1, description="least fraction of source points near the reference"
    )
    max_ambiguity: float = pydantic.Field(
        0.85, ge=0, description="largest ratio of the distinct runner-up's score to the best's"
    )
    ridge_chi2: float = pydantic.Field(
        _CHI2_3_99, gt=0, description="runner-up within this of the match covariance: a ridge"
    )
    innovation_chi2: float = pydantic.Field(16.27, gt=0, description="3-dof, 0.999")
    consistency: Literal["pairwise", "none"] = pydantic.Field(
        "pairwise",
        description="a verified loop waits for another it agrees with (pairwise), or is added",
    )
    consistency_window: int = pydantic.Field(20, ge=1, description="keyframes a loop waits")
    ambiguous_loops: Literal["refuse", "group"] = pydantic.Field(
        "refuse",
        description="a match whose distinct runner-up nearly ties it: refused, or (group) held "
        "until a loop of another keyframe agrees with its best peak and no other pairing of "
        "the two matches' peaks agrees",
    )
    runner_up_shoulders: Literal["alternative", "same-peak"] = pydantic.Field(
        "alternative",
        description="ambiguous_loops=group: a held match's runner-up joined to its best by "
        "scores no lower than its own (the best peak's shoulder, as a corridor's slide) is "
        "another hypothesis to rule out (alternative) or none (same-peak: another loop "
        "agreeing with the best suffices)",
    )
    consistency_chi2: float = pydantic.Field(
        _CHI2_3_99, gt=0, description="pairwise cycle gate (3 dof)"
    )
    robust_kernel: Literal["cauchy", "huber", "dcs", "geman-mcclure", "tukey", "none"] = (
        pydantic.Field("cauchy", description="loop factors' kernel on the whitened residual")
    )
    robust_param: float = pydantic.Field(
        1.0, gt=0, description="the kernel's scale (whitened units)"
    )
    isam_relinearize_threshold: float = pydantic.Field(
        0.01, gt=0, description="iSAM2 relinearises a variable that moved this much"
    )
    isam_factorization: Literal["cholesky", "qr"] = pydantic.Field(
        "cholesky",
        description="iSAM2's factorisation; cholesky goes on by qr where it meets an "
        "indeterminate system (a long unclosed chain)",
    )
    isam_extra_iterations: int = pydantic.Field(1, ge=0, description="after a loop")
    loop_information: Literal["full", "observed"] = pydantic.Field(
        "full",
        description="observed: a loop constrains only the directions in which the match is "
        "min_information_gain times tighter (in variance) than the estimate's relative pose",
    )
    min_information_gain: float = pydantic.Field(
        4.0, gt=0, description="variance ratio estimate/match for a direction to count"
    )
    prune_chi2: float | None = pydantic.Field(
        None, gt=0, description="after smoothing, drop loops whose residual exceeds this"
    )
    odometry_check_chi2: float | None = pydantic.Field(
        None,
        gt=0,
        description="after smoothing, drop loops whose span's smoothed relative pose leaves "
        "the odometry's by more than this (3-dof chi2 with the odometry covariance)",
    )
    prune_rounds: int = pydantic.Field(3, ge=0, description="re-optimisations after pruning")
    smoother: Literal["gnc", "lm", "robust-lm"] = pydantic.Field(
        "robust-lm", description="the batch smoothing after the last step"
    )
    smoother_loops: Literal["added", "verified"] = pydantic.Field(
        "added",
        description="the loops the batch smoother takes: those added online, or every verified one",
    )
    record_smoother_inputs: bool = pydantic.Field(
        False,
        description="put the batch smoother's inputs and every loop's information in the "
        "diagnostics, so that it can be solved again from a run's folder with other loops "
        "(SmootherInputs, loops_from_diagnostics; about 0.7 MB per 3000 steps)",
    )
    # map
    map_extent_m: float | None = pydantic.Field(4.0, gt=0, description="None: fit the points")
    map_resolution_m: float = pydantic.Field(0.0125, gt=0, description="the output map's cell")
    p_prior: float = pydantic.Field(
        0.1, gt=0, lt=1, description="contact probability of an unobserved cell"
    )
    prior_count: float = pydantic.Field(1.0, gt=0, description="pseudo-observations per cell")

    def search_options(self, search_xy: float, search_theta: float, region=None):
        """The correlative search of a window with these settings (``region``: this
        back-end's ``match_region`` unless given)."""
        return sm.SearchOptions(
            search_xy=search_xy,
            search_theta=search_theta,
            free_weight=self.free_weight,
            levels=self.search_levels,
            distinct_xy=self.distinct_xy_m,
            distinct_theta=self.distinct_theta,
            region=self.match_region if region is None else region,
            min_observed=self.min_observed_fraction,
        )

    def early_reject_score(self, min_score: float) -> float | None:
        """The search score below which a match stops early (``early_reject_margin``)."""
        return None if self.early_reject_margin is None else min_score - self.early_reject_margin


@dataclass
class Keyframe:
    step: int
    contacts: np.ndarray  # (K, 2) submap contacts, keyframe frame
    free: np.ndarray  # (M, 2) submap free points, keyframe frame
    covariance: np.ndarray  # (3, 3) marginal at creation (body frame)


@dataclass
class Loop:
    j: int  # older step (reference)
    k: int  # newer step (source)
    z: np.ndarray  # (3,) pose of k in j's frame
    information: np.ndarray  # (3, 3)
    score: float
    overlap: float
    ambiguity: float
    status: str = "pending"  # pending | ambiguous (held, see _admit) | added | rejected
    reason: str = ""
    keyframe: int = 0  # keyframe count when found
    factor: int = -1
    smoother_weight: float | None = None  # GNC's final weight in the batch, where used
    guess: np.ndarray | None = None  # (3,) the estimate of z when matched
    sigmas: np.ndarray | None = None  # (3,) the match's marginal sigmas
    alternative: np.ndarray | None = None  # (3,) the runner-up peak's z, where it nearly ties


@dataclass(frozen=True)
class SmootherInputs:
    """What the batch smoother solves besides the loops: ``initial`` (N, 3), iSAM2's estimate of
    every step after the last one, where the solve starts; ``prior`` (3,), the first pose's
    prior; ``odometry`` (N, 3), step ``i``'s increment (row 0 unused); ``sigmas`` (N - 1, 3), the
    odometry factors' sigmas (floored)."""

    initial: np.ndarray
    prior: np.ndarray
    odometry: np.ndarray
    sigmas: np.ndarray

    def to_dict(self) -> dict:
        return {name: np.asarray(getattr(self, name)).tolist() for name in _SMOOTHER_ARRAYS}

    @classmethod
    def from_dict(cls, data: dict) -> SmootherInputs:
        arrays = {name: np.asarray(data[name], dtype=float) for name in _SMOOTHER_ARRAYS}
        return cls(**{**arrays, "sigmas": arrays["sigmas"].reshape(-1, 3)})


_SMOOTHER_ARRAYS = ("initial", "prior", "odometry", "sigmas")


def batch_smooth(
    s: Settings, inputs: SmootherInputs, loops
) -> tuple[object, np.ndarray, np.ndarray]:
    """One batch solve from ``inputs.initial`` over the odometry and ``loops`` with the
    ``smoother`` of ``s`` and its kernel: ``(result, poses (N, 3), the loops' final weights)``."""
    robust = None
    if s.smoother == "robust-lm" and s.robust_kernel != "none":
        robust = s.robust_kernel
    batch = PoseGraphOptimizer()
    for i in range(len(inputs.initial)):
        batch.add_variable(i, inputs.initial[i])
    batch.add_prior(0, inputs.prior)
    for i in range(1, len(inputs.initial)):
        batch.add_factor(
            i - 1, i, inputs.odometry[i], sigmas=inputs.sigmas[i - 1], known_inlier=True
        )
    index = [add_loop_factor(batch, lp, robust, s.robust_param) for lp in loops]
    result = batch.optimize("gnc" if s.smoother == "gnc" and loops else "lm")
    weights = result.weights[index] if index else np.zeros(0)
    return result, batch.estimates()[1], weights


def add_loop_factor(opt, loop: Loop, robust, robust_param) -> int:
    """``loop`` as a between factor of ``opt`` (online or batch), with its kernel."""
    return opt.add_factor(
        loop.j, loop.k, loop.z, information=loop.information, robust=robust,
        robust_param=robust_param,
    )  # fmt: skip


def loops_from_diagnostics(diagnostics: dict, status: str = "added") -> list[Loop]:
    """The loops of a run's diagnostics with ``status`` as :class:`Loop` s (their ``z`` and
    ``information``; only a run made with ``record_smoother_inputs`` has the latter)."""
    out = []
    for lp in diagnostics["loops"]:
        if lp["status"] != status:
            continue
        if "information" not in lp:
            raise TslamError(
                "the run's loops carry no information (run with record_smoother_inputs)"
            )
        out.append(
            Loop(lp["j"], lp["k"], np.asarray(lp["z"], float),
                 np.asarray(lp["information"], float), lp["score"], lp["overlap"],
                 np.inf if lp["ambiguity"] is None else lp["ambiguity"], status=lp["status"],
                 reason=lp["reason"])
        )  # fmt: skip
    return out


@dataclass
class _Timers:
    match_s: float = 0.0
    isam_s: float = 0.0
    n_matches: int = 0
    n_candidates: int = 0


class PoseGraph:
    """The ``graph`` back-end (module doc)."""

    Settings = Settings
    deterministic = True  # no random numbers: a sweep runs one realisation

    def __init__(self, context: RunContext, rng: np.random.Generator, **settings):
        self.s = Settings(**settings)
        self.context = context
        self.opt = IncrementalOptimizer(
            relinearize_threshold=self.s.isam_relinearize_threshold,
            factorization=self.s.isam_factorization,
        )
        self._scan_odometry = None
        if self.s.odometry_source == "scan-match":
            from tslam.matching import scan_odometry

            self._scan_odometry = scan_odometry.for_context(context)
        self._dr: list[np.ndarray] = []  # dead reckoning of the input, (3,) per step
        self._odometry: list[np.ndarray] = []
        self._sigmas: list[np.ndarray] = []
        # Prefix sums over the odometry factors for _odometry_covariance (entry n: factors
        # 0 .. n - 1): translation variance, heading variance s^2, s^2 P and s^2 P P^T with P
        # the dead-reckoned position the factor's heading noise swings the path from.
        self._pre_xy: list[float] = [0.0]
        self._pre_t: list[float] = [0.0]
        self._pre_p: list[np.ndarray] = [np.zeros(2)]
        self._pre_pp: list[np.ndarray] = [np.zeros((2, 2))]
        self._sigma_mean: tuple[int, np.ndarray] = (-1, np.zeros(3))
        self._contacts: list[np.ndarray] = []
        self._free: list[np.ndarray] = []
        self._online = np.asarray(context.initial_pose, dtype=float).copy()
        self._online_cov = np.zeros((3, 3))  # world frame (covariance())
        self._keyframes: list[Keyframe] = []
        self._kf_steps: list[int] = []
        self._kf_points: list[int] = []
        self._kf_cov_world: list[np.ndarray] = []  # (2, 2) position marginal at creation
        self._loops: list[Loop] = []
        self._estimate_keys = np.zeros(0, dtype=np.int64)
        self._estimate = np.zeros((0, 3))
        self._smoothed: np.ndarray | None = None
        self._final_estimate: np.ndarray | None = None  # where every batch solve starts
        self._smoother_info: dict = {}
        self._timers = _Timers()
        self._map_front_end = None
        if self.s.front_end == "map":
            self._map_front_end = touch_map.MapFrontEnd(self, self.s.map_matching)

    # ------------------------------------------------------------------ per step
    def step(self, step: Step) -> np.ndarray:
        if self._scan_odometry is not None:
            step = self._scan_odometry.refine(step)
        n = len(self._dr)
        odometry = self.motion(step)
        self._observe(step)
        if n == 0:
            self.opt.add_variable(0, self._online)
            self.opt.add_prior(0, self._online)
        else:
            sigma = np.maximum(np.asarray(step.odometry_sigma, float), self.s.min_odometry_sigma)
            self._online_cov = propagate_covariance(self._online, odometry, self._online_cov, sigma)
            self._online = geometry.compose(self._online, odometry)
            self.opt.add_variable(n, self._online)
            self.opt.add_factor(n - 1, n, odometry, sigmas=sigma)
            self._sigmas.append(sigma)
            v, pos = sigma[2] ** 2, self._dr[n][:2]
            self._pre_xy.append(self._pre_xy[-1] + (sigma[0] ** 2 + sigma[1] ** 2) / 2)
            self._pre_t.append(self._pre_t[-1] + v)
            self._pre_p.append(self._pre_p[-1] + v * pos)
            self._pre_pp.append(self._pre_pp[-1] + v * np.outer(pos, pos))
        if n % self.s.keyframe_interval == 0:
            self._keyframe(n)
        return self._online.copy()

    def motion(self, step: Step) -> np.ndarray:
        """The odometry increment this step adds to the graph (a hook for scan odometry)."""
        odometry = np.asarray(step.odometry, dtype=float)
        previous = self._dr[-1] if self._dr else np.asarray(self.context.initial_pose, float)
        self._dr.append(previous if not self._dr else geometry.compose(previous, odometry))
        self._odometry.append(odometry)
        return odometry

    def _observe(self, step: Step) -> None:
        self._contacts.append(np.asarray(step.contacts, dtype=float).reshape(-1, 2))
        self._free.append(np.asarray(step.free, dtype=float).reshape(-1, 2))

    # ------------------------------------------------------------------ keyframes
    def _keyframe(self, n: int) -> None:
        t0 = time.perf_counter()
        self.opt.update()
        self._online = self.opt.estimate(n)
        cov = self.opt.marginal_covariance(n)
        self._online_cov = _to_world(self._online, cov)
        self._timers.isam_s += time.perf_counter() - t0
        contacts, free = self._submap(n, n - self.s.submap_steps + 1, n + 1, use_estimate=False)
        kf = Keyframe(n, contacts, free, cov)
        self._keyframes.append(kf)
        self._kf_steps.append(n)
        self._kf_points.append(len(contacts))
        self._kf_cov_world.append(_world_position_covariance(self._online, cov))
        if self._map_front_end is not None:
            return self._map_front_end.keyframe(kf)
        if len(contacts) < self.s.min_submap_points or self.s.max_candidates == 0:
            return
        added = False
        for j in self._candidates(kf):
            loop = self._match(j, kf)
            if loop is not None:
                self._loops.append(loop)
                added |= self._admit(loop)
        self._expire()
        if added:
            t0 = time.perf_counter()
            self.opt.update(extra_iterations=self.s.isam_extra_iterations)
            self._online = self.opt.estimate(n)
            self._timers.isam_s += time.perf_counter() - t0

    def _submap(self, centre: int, start: int, stop: int, use_estimate: bool):
        """Contacts and free points of steps ``[start, stop)`` in the frame of ``centre``,
        placed by odometry or by the current estimate; downsampled."""
        start, stop = max(start, 0), min(stop, len(self._dr))
        steps = np.arange(start, stop)
        if use_estimate:
            poses = self._estimates(steps)
            origin = self._estimates(np.array([centre]))[0]
        else:
            poses = np.array([self._dr[i] for i in steps])
            origin = self._dr[centre]
        rel = geometry.ominus(poses, origin)
        contacts = [
            geometry.transform_points(r, self._contacts[i])
            for r, i in zip(rel, steps, strict=False)
        ]
        free = [
            geometry.transform_points(r, self._free[i]) for r, i in zip(rel, steps, strict=False)
        ]
        c, f = np.concatenate(contacts), np.concatenate(free)
        if self.s.submap_range_m is not None:
            c = c[np.hypot(c[:, 0], c[:, 1]) <= self.s.submap_range_m]
            f = f[np.hypot(f[:, 0], f[:, 1]) <= self.s.submap_range_m]
        c = sm.voxel_downsample(c, self.s.submap_voxel_m)
        f = sm.voxel_downsample(f, self.s.free_voxel_m)
        return c, f

    def _estimates(self, keys) -> np.ndarray:
        return self.opt.estimates(np.asarray(keys, dtype=np.int64))

    def _candidates(self, kf: Keyframe) -> list[int]:
        """Earlier keyframes near this one (module doc): the nearest recent ones (less than
        ``far_gap`` steps back) and far ones in turn, ``max_candidates`` at most."""
        s = self.s
        n_old = int(np.searchsorted(self._kf_steps, kf.step - s.loop_min_gap, side="right"))
        if n_old == 0:
            return []
        steps = np.asarray(self._kf_steps[:n_old])
        ok = np.asarray(self._kf_points[:n_old]) >= s.min_submap_points
        steps = steps[ok]
        if len(steps) == 0:
            return []
        poses = self._estimates(np.append(steps, kf.step))
        here, poses = poses[-1], poses[:-1]
        dp = poses[:, :2] - here[:2]
        # gate on the sum of the marginals (world frame), a bound on the relative covariance
        cov_old = np.asarray(self._kf_cov_world)[:n_old][ok]
        cov = cov_old + _world_position_covariance(here, kf.covariance) + s.near_m**2 * np.eye(2)
        d2 = np.einsum("na,na->n", dp, np.linalg.solve(cov, dp[..., None])[..., 0])
        if s.overlap_reach_m is not None:
            # where no search can bring the two together, the gate's probability is moot
            far = np.hypot(dp[:, 0], dp[:, 1]) > s.overlap_reach_m + s.search_xy_max_m
            d2[far] = np.inf
        keep = np.flatnonzero(d2 <= s.candidate_chi2)
        # then on the tighter odometry covariance of recent ones
        tight = []
        for i in keep:
            if kf.step - steps[i] < s.far_gap:
                c = self._relative_covariance(int(steps[i]), kf.step, poses[i], here)[:2, :2]
                r = geometry.rotation_matrix(poses[i, 2])
                c = r @ c @ r.T + s.near_m**2 * np.eye(2)
                d2[i] = dp[i] @ np.linalg.solve(c, dp[i])
            if d2[i] <= s.candidate_chi2:
                tight.append(i)
        keep = np.array(tight, dtype=int)
        keep = keep[np.argsort(d2[keep], kind="stable")]
        recent = [i for i in keep if kf.step - steps[i] < s.far_gap]
        far = [i for i in keep if kf.step - steps[i] >= s.far_gap]
        chosen = []
        while (recent or far) and len(chosen) < s.max_candidates:
            for group in (far, recent):
                if group and len(chosen) < s.max_candidates:
                    chosen.append(group.pop(0))
        self._timers.n_candidates += len(chosen)
        return [int(steps[i]) for i in chosen]

    def _relative_covariance(self, j: int, k: int, xj, xk) -> np.ndarray:
        """Covariance of ``xk (-) xj`` in j's frame: the smaller (by trace) of the sum of the
        two marginals (iSAM2, cross-correlation ignored) and the odometry's between them; or
        (``relative_covariance="joint"``) iSAM2's own, from the two poses' joint marginal."""
        if self.s.relative_covariance == "joint":
            # gtsam's is in k's frame; x, y back into j's (the inverse of to_k_frame's turn)
            turn = geometry.ominus(xk, xj)[2]
            return to_k_frame(self.opt.relative_covariance(j, k), -turn)
        by_marginals = _relative_covariance(
            xj, xk, self._keyframe_at(j).covariance, self._keyframe_at(k).covariance
        )
        by_odometry = self._odometry_covariance(j, k)
        return by_odometry if np.trace(by_odometry) < np.trace(by_marginals) else by_marginals

    def _odometry_covariance(self, j: int, k: int) -> np.ndarray:
        """First-order covariance of dead reckoning from j to k in j's frame: the per-step
        sigmas summed, plus each step's heading noise ``s_i`` swinging the rest of the path,
        ``sum_i s_i^2 perp(l_i) perp(l_i)^T`` with ``l_i = P_k - P_i`` (the lever from the step
        to k). O(1) from prefix sums: ``sum s^2 l l^T = S0 Pk Pk^T - Pk S1^T - S1 Pk^T + S2``."""
        s0 = self._pre_t[k] - self._pre_t[j]
        s1 = self._pre_p[k] - self._pre_p[j]
        s2 = self._pre_pp[k] - self._pre_pp[j]
        pk = self._dr[k][:2]
        levers = s0 * np.outer(pk, pk) - np.outer(pk, s1) - np.outer(s1, pk) + s2  # world
        to_j = _PERP @ geometry.rotation_matrix(self._dr[j][2]).T  # world -> j's frame, turned
        out = np.zeros((3, 3))
        out[:2, :2] = np.eye(2) * (self._pre_xy[k] - self._pre_xy[j]) + to_j @ levers @ to_j.T
        out[2, 2] = s0
        out[:2, 2] = out[2, :2] = to_j @ (s0 * pk - s1)
        return out

    def _match(self, j: int, kf: Keyframe) -> Loop | None:
        s = self.s
        t0 = time.perf_counter()
        ref_pts, ref_free = self._submap(j, j - s.reference_steps, j + s.reference_steps + 1, True)
        if len(ref_pts) < s.min_submap_points:
            return None
        # The window is the relative pose's own uncertainty, search_sigmas wide; the min and
        # max only bound the work (a window at a max is "clipped": the truth may lie outside).
        xj, xk = self._estimates(np.array([j, kf.step]))
        guess = geometry.ominus(xk, xj)
        cov = self._relative_covariance(j, kf.step, xj, xk)
        sxy = float(np.sqrt(np.max(np.linalg.eigvalsh(cov[:2, :2]))))
        search_xy = float(np.clip(s.search_sigmas * sxy, s.search_xy_min_m, s.search_xy_max_m))
        clipped = bool(
            s.search_sigmas * sxy > s.search_xy_max_m
            or s.search_sigmas * np.sqrt(cov[2, 2]) > s.search_theta_max
        )
        search_th = float(
            np.clip(s.search_sigmas * np.sqrt(cov[2, 2]), s.search_theta_min, s.search_theta_max)
        )
        observed = ref_free if s.match_region == "observed" else None
        ref = sm.Reference.build(
            ref_pts, s.field_resolution_m, s.field_sigma_m, margin=s.search_xy_max_m,
            observed=observed, observed_radius=s.observed_radius_m,
        )  # fmt: skip
        search = s.search_options(search_xy, search_th)
        r = sm.match(
            ref,
            kf.contacts,
            guess,
            free_points=kf.free,
            search=search,
            icp_options=sm.IcpOptions(method=s.icp_method, max_distance=s.icp_max_distance_m),
            information=sm.InformationOptions(
                method=s.match_covariance,
                point_sigma=s.point_sigma_m,
                min_sigma=s.match_min_sigma,
                max_sigma=s.match_max_sigma,
                independent_points=s.independent_points,
            ),
            overlap_distance=s.overlap_distance_m,
            min_search_score=s.early_reject_score(s.min_score),
        )
        self._timers.match_s += time.perf_counter() - t0
        self._timers.n_matches += 1
        if not np.all(np.isfinite(r.covariance)):  # stopped early: the score is too low
            loop = Loop(j, kf.step, r.pose, r.information, r.score, r.overlap, r.ambiguity)
            loop.keyframe, loop.guess = len(self._keyframes), guess
            loop.status, loop.reason = "rejected", "score"
            return loop
        # The match's and the estimate's covariances are of (x, y) in j's frame; gtsam's
        # Between residual (and _pose_error) is in the measured pose's (k's) frame.
        match_cov = to_k_frame(r.covariance, r.pose[2])
        information = np.linalg.inv(match_cov)
        information = 0.5 * (information + information.T)
        loop = Loop(j, kf.step, r.pose, information, r.score, r.overlap, r.ambiguity)
        loop.keyframe = len(self._keyframes)
        loop.guess, loop.sigmas = guess, r.sigmas
        innovation = _pose_error(guess, r.pose)
        prior_k = to_k_frame(cov, guess[2])
        chi2 = innovation @ np.linalg.solve(prior_k + match_cov, innovation)
        observed = 3
        if s.loop_information == "observed":
            loop.information, observed = _observed_information(
                information, prior_k, s.min_information_gain
            )
        if r.score < s.min_score:
            loop.status, loop.reason = "rejected", "score"
        elif observed == 0:
            loop.status, loop.reason = "rejected", "uninformative"
        elif r.overlap < s.min_overlap:
            loop.status, loop.reason = "rejected", "overlap"
        elif r.ambiguity > s.max_ambiguity and (clipped or not _on_ridge(r, s.ridge_chi2)):
            # A ridge is only trusted where the window holds the truth: else where on the
            # ridge it lies is unknown (a circular wall matches itself at any turn).
            loop.status, loop.reason = "rejected", "ambiguity"
            if (
                s.ambiguous_loops == "group"
                and np.all(np.isfinite(r.second_pose))
                and chi2 <= s.innovation_chi2
            ):
                loop.status, loop.alternative = "ambiguous", np.asarray(r.second_pose, float)
                if s.runner_up_shoulders == "same-peak" and sm.runner_up_is_shoulder(
                    ref, kf.contacts, r, search, kf.free
                ):
                    loop.alternative = None  # one broad peak: its best alone must agree
        elif chi2 > s.innovation_chi2:
            loop.status, loop.reason = "rejected", "innovation"
        return loop

    def _keyframe_at(self, step: int) -> Keyframe:
        return self._keyframes[step // self.s.keyframe_interval]

    # ------------------------------------------------------------------ robustness
    def _admit(self, loop: Loop) -> bool:
        """Add a verified loop now (no consistency check) or once another agrees with it; an
        ambiguous one only once another keyframe's loop agrees with its best peak alone."""
        if loop.status not in ("pending", "ambiguous"):
            return False
        if self.s.consistency == "none" and loop.status == "pending":
            self._add(loop)
            return True
        partners = [
            other
            for other in self._loops
            if other is not loop
            and other.status in ("pending", "ambiguous", "added")
            and loop.keyframe - other.keyframe <= self.s.consistency_window
            and self._agree(loop, other)
        ]
        if not partners:
            return False
        self._add(loop)
        for other in partners:
            if other.status in ("pending", "ambiguous"):
                self._add(other)
        return True

    def _agree(self, a: Loop, b: Loop) -> bool:
        """``a`` and ``b`` pass the cycle test; where either is ambiguous, they come from two
        source submaps and theirs is the only pairing of the two matches' peaks that passes
        (look-alike places agree one period off as well, and are then refused)."""
        if not self._consistent(a, b):
            return False
        if a.alternative is None and b.alternative is None:
            return True
        if a.k == b.k:
            return False
        peaks_a = [a.z] if a.alternative is None else [a.z, a.alternative]
        peaks_b = [b.z] if b.alternative is None else [b.z, b.alternative]
        return not any(
            self._consistent(a, b, za, zb)
            for ia, za in enumerate(peaks_a)
            for ib, zb in enumerate(peaks_b)
            if ia or ib
        )

    def _consistent(self, a: Loop, b: Loop, za=None, zb=None) -> bool:
        """Pairwise cycle test (module doc): identity within ``consistency_chi2``; ``za``,
        ``zb`` replace the loops' measurements (another peak of the same match)."""
        za = a.z if za is None else za
        zb = b.z if zb is None else zb
        xa_j, xa_k, xb_j, xb_k = self._estimates(np.array([a.j, a.k, b.j, b.k]))
        kk = geometry.ominus(xb_k, xa_k)
        jj = geometry.ominus(xa_j, xb_j)
        cycle = geometry.compose(
            geometry.compose(geometry.compose(za, kk), geometry.inverse(zb)), jj
        )
        sig = self._mean_sigma()
        steps = abs(a.k - b.k) + abs(a.j - b.j)
        # the loops' covariances back in their j frames (the cycle's), from their k frames
        cov_a = to_k_frame(np.linalg.inv(a.information), -a.z[2])
        cov_b = to_k_frame(np.linalg.inv(b.information), -b.z[2])
        cov = cov_a + cov_b + np.diag(steps * sig**2)
        e = _pose_error(np.zeros(3), cycle)
        return bool(e @ np.linalg.solve(cov, e) <= self.s.consistency_chi2)

    def _mean_sigma(self) -> np.ndarray:
        """The odometry factors' mean sigmas so far (recomputed only when steps were added)."""
        if self._sigma_mean[0] != len(self._sigmas):
            mean = np.mean(self._sigmas, axis=0) if self._sigmas else np.full(3, 1e-2)
            self._sigma_mean = (len(self._sigmas), mean)
        return self._sigma_mean[1]

    def _add(self, loop: Loop) -> None:
        robust = None if self.s.robust_kernel == "none" else self.s.robust_kernel
        loop.factor = self._add_loop_factor(self.opt, loop, robust)
        if loop.status == "ambiguous":
            loop.reason = "agreed"  # an ambiguous match another keyframe's loop singled out
        loop.status = "added"

    def _add_loop_factor(self, opt, loop: Loop, robust) -> int:
        """``loop`` as a between factor of ``opt`` (online or batch), with its kernel."""
        return add_loop_factor(opt, loop, robust, self.s.robust_param)

    def _expire(self) -> None:
        now = len(self._keyframes)
        for loop in self._loops:
            if now - loop.keyframe <= self.s.consistency_window:
                continue
            if loop.status == "pending":
                loop.status, loop.reason = "rejected", "inconsistent"
            elif loop.status == "ambiguous":
                loop.status, loop.reason = "rejected", "ambiguity"

    # ------------------------------------------------------------------ outputs
    def covariance(self) -> np.ndarray:
        """The online pose's covariance (world frame): iSAM2's marginal at the last keyframe
        (read before that keyframe's loops were added, so an upper bound where loops were),
        carried to this step by the odometry factors' sigmas to first order."""
        return self._online_cov.copy()

    def smoothed(self) -> np.ndarray:
        """Batch re-optimisation of the whole graph after the last step, ``(N, 3)``."""
        if self._smoothed is not None:
            return self._smoothed
        t0 = time.perf_counter()
        initial = self._smoothing_start()
        want = ("added",) if self.s.smoother_loops == "added" else ("added", "pending")
        used = [
            lp
            for lp in self._loops
            if lp.status in want
            or (self.s.smoother_loops == "verified" and lp.reason == "inconsistent")
        ]
        result, poses, weights = self._solve(initial, used)
        pruned = 0
        checks = self.s.prune_chi2 is not None or self.s.odometry_check_chi2 is not None
        for _ in range(self.s.prune_rounds if checks else 0):
            bad = []
            for lp in used:
                if self.s.prune_chi2 is not None and _loop_chi2(lp, poses) > self.s.prune_chi2:
                    lp.reason = "pruned"
                    bad.append(lp)
                elif (
                    self.s.odometry_check_chi2 is not None
                    and self._odometry_chi2(lp.j, lp.k, poses) > self.s.odometry_check_chi2
                ):
                    lp.reason = "odometry"
                    bad.append(lp)
            if not bad:
                break
            for lp in bad:
                lp.status = "rejected"
            pruned += len(bad)
            used = [lp for lp in used if lp.status != "rejected"]
            result, poses, weights = self._solve(initial, used)
        for lp, w in zip(used, weights, strict=True):
            lp.smoother_weight = float(w)
        self._smoother_info = {
            "method": result.method,
            "iterations": result.iterations,
            "loops_used": len(used),
            "loops_outliers": int(np.sum(weights < 0.5)),
            "loops_pruned": pruned,
            "time_s": time.perf_counter() - t0,
        }
        self._smoothed = poses
        return poses

    def loops(self) -> list[Loop]:
        """Every matched pair so far (added, rejected or pending), in the order found."""
        return list(self._loops)

    def smooth_with(self, loops) -> np.ndarray:
        """The batch smoother (this back-end's ``smoother`` and kernel) over the odometry chain
        and ``loops`` instead of the ones the back-end added, ``(N, 3)``: any :class:`Loop` s,
        e.g. the added ones with another ``z`` or ``information``. For ablations (what would
        truer loops give? ``benchmarks/sweeps/graph_loop_oracle.yaml``, which solves it again
        from a run's folder: :func:`batch_smooth`); no pruning, and the back-end's own state
        and outputs are left as they were. It starts from where :meth:`smoothed`
        does, so the added loops give its output exactly (with either front-end)."""
        return self._solve(self._smoothing_start(), list(loops))[1]

    def _smoothing_start(self) -> np.ndarray:
        """iSAM2's estimate of every step after the last one, ``(N, 3)``: the batch solves'
        start. Read once per step count: an iSAM2 update with nothing new may still
        relinearise and move it, and the smoother's flat directions (the map front-end's blind
        ones) then stop it a little elsewhere (1e-7 m)."""
        n = len(self._dr)
        if self._final_estimate is None or len(self._final_estimate) != n:
            self.opt.update()
            self._final_estimate = self._estimates(np.arange(n))
        return self._final_estimate

    def _solve(self, initial, loops):
        """One batch solve from ``initial`` over the odometry and ``loops`` with the
        ``smoother`` and its kernel: ``(result, poses (N, 3), the loops' final weights)``."""
        return batch_smooth(self.s, self._smoother_inputs(initial), loops)

    def _smoother_inputs(self, initial) -> SmootherInputs:
        return SmootherInputs(
            initial=np.asarray(initial, float),
            prior=np.asarray(self.context.initial_pose, float),
            odometry=np.asarray(self._odometry, float).reshape(-1, 3),
            sigmas=np.asarray(self._sigmas, float).reshape(-1, 3),
        )

    def smoother_inputs(self) -> SmootherInputs:
        """What :meth:`smoothed` and :meth:`smooth_with` solve from besides the loops."""
        return self._smoother_inputs(self._smoothing_start())

    def _odometry_chi2(self, j: int, k: int, poses) -> float:
        """How far the smoothed ``k (-) j`` left dead reckoning's, in the odometry's own
        covariance between the two steps (3 dof)."""
        e = _pose_error(
            geometry.ominus(self._dr[k], self._dr[j]), geometry.ominus(poses[k], poses[j])
        )
        cov = to_k_frame(
            self._odometry_covariance(j, k), geometry.ominus(self._dr[k], self._dr[j])[2]
        )
        return float(e @ np.linalg.solve(cov, e))

    def poses(self) -> np.ndarray:
        """The smoothed poses if computed, else iSAM2's current estimate of every step."""
        if self._smoothed is not None:
            return self._smoothed
        self.opt.update()
        return self._estimates(np.arange(len(self._dr)))

    def map(self) -> GridMap:
        """Contact probability from hit and free counts at the (smoothed) poses."""
        poses = self.poses()
        hits = [
            geometry.transform_points(p, c) for p, c in zip(poses, self._contacts, strict=False)
        ]
        free = [geometry.transform_points(p, f) for p, f in zip(poses, self._free, strict=False)]
        hits = np.concatenate(hits) if hits else np.zeros((0, 2))
        free = np.concatenate(free) if free else np.zeros((0, 2))
        return count_map(
            hits,
            free,
            self._map_origin_and_size(hits),
            self.s.map_resolution_m,
            self.s.p_prior,
            self.s.prior_count,
        )

    def _map_origin_and_size(self, hits):
        s = self.s
        if s.map_extent_m is not None:
            if self.context.arena is not None:
                x0, x1, y0, y1 = self.context.arena.bounds
                centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
            else:
                centre = np.asarray(self.context.initial_pose, float)[:2]
            n = int(round(s.map_extent_m / s.map_resolution_m))
            return centre - n * s.map_resolution_m / 2, (n, n)
        if len(hits) == 0:
            hits = np.zeros((1, 2))
        lo, hi = hits.min(0) - 0.5, hits.max(0) + 0.5
        nx, ny = np.ceil((hi - lo) / s.map_resolution_m).astype(int)
        return lo, (int(ny), int(nx))

    def diagnostics(self) -> dict:
        loops = [
            {
                "j": lp.j,
                "k": lp.k,
                "status": lp.status,
                "reason": lp.reason,
                "score": lp.score,
                "overlap": lp.overlap,
                "ambiguity": lp.ambiguity if np.isfinite(lp.ambiguity) else None,
                "z": np.asarray(lp.z).tolist(),
                "smoother_weight": lp.smoother_weight,
                "guess": None if lp.guess is None else np.asarray(lp.guess).tolist(),
                "sigmas": None if lp.sigmas is None else np.asarray(lp.sigmas).tolist(),
                "alternative": None
                if lp.alternative is None
                else np.asarray(lp.alternative).tolist(),
            }
            for lp in self._loops
        ]
        if self.s.record_smoother_inputs:
            for entry, lp in zip(loops, self._loops, strict=True):
                entry["information"] = np.asarray(lp.information).tolist()
        status = [lp.status for lp in self._loops]
        reasons = [lp.reason for lp in self._loops if lp.status == "rejected"]
        t = self._timers
        extra = {}
        if self.s.record_smoother_inputs:
            extra["smoother_inputs"] = self.smoother_inputs().to_dict()
        return {
            "n_steps": len(self._dr),
            "n_keyframes": len(self._keyframes),
            "n_candidates": t.n_candidates,
            "n_matches": t.n_matches,
            "loops_added": status.count("added"),
            "loops_rejected": status.count("rejected"),
            "loops_pending": status.count("pending"),
            "loops_ambiguous": status.count("ambiguous"),
            "rejected_by": {r: reasons.count(r) for r in sorted(set(reasons))},
            "match_time_s": t.match_s,
            "isam_time_s": t.isam_s,
            "smoother": self._smoother_info,
            "loops": loops,
            **extra,
        }


def count_map(hits, free, origin_and_shape, resolution, p_prior, prior_count) -> GridMap:
    """``p = (hits + p_prior c) / (hits + free + c)`` per cell (``c`` = ``prior_count``)."""
    origin, (ny, nx) = origin_and_shape
    origin = np.asarray(origin, dtype=float)

    def counts(points):
        ij = np.floor((np.asarray(points).reshape(-1, 2) - origin) / resolution).astype(int)
        ok = (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
        flat = ij[ok, 1] * nx + ij[ok, 0]
        return np.bincount(flat, minlength=nx * ny).reshape(ny, nx).astype(float)

    h, f = counts(hits), counts(free)
    prob = (h + p_prior * prior_count) / (h + f + prior_count)
    return GridMap(prob, origin, float(resolution))


def _on_ridge(r, chi2: float) -> bool:
    """The runner-up peak lies within the match's own uncertainty (a featureless direction,
    which the covariance already leaves free), so it is no distinct alternative."""
    if not np.all(np.isfinite(r.second_pose)):
        return True
    d = r.second_pose - r.search_pose
    d[2] = geometry.wrap_angle(d[2])
    return bool(d @ np.linalg.solve(r.covariance, d) <= chi2)


def _loop_chi2(loop: Loop, poses) -> float:
    """Whitened squared residual of a loop factor at ``poses`` (first order)."""
    e = _pose_error(loop.z, geometry.ominus(poses[loop.k], poses[loop.j]))
    return float(e @ loop.information @ e)


def _pose_error(a, b) -> np.ndarray:
    """``b (-) a`` as a vector with a wrapped angle."""
    return geometry.ominus(np.asarray(b, float), np.asarray(a, float))


def _observed_information(information, prior, gain: float, floor: float = 1e-3):
    """The loop's information kept only along the directions it observes: in the frame
    whitened by the estimate's relative covariance ``prior``, eigen-directions of the match
    information with a variance ratio ``>= gain``; the others get ``floor`` (a tiny fraction
    of the prior's information, so the factor stays proper). Returns (information, count)."""
    lc = np.linalg.cholesky(prior)
    m = lc.T @ information @ lc
    vals, vecs = np.linalg.eigh(0.5 * (m + m.T))
    keep = vals >= gain
    vals = np.where(keep, vals, floor)
    li = np.linalg.inv(lc)
    out = li.T @ (vecs * vals) @ vecs.T @ li
    return 0.5 * (out + out.T), int(keep.sum())


def to_k_frame(cov, theta) -> np.ndarray:
    """A covariance of ``(x, y, theta)`` of a relative pose in j's frame rotated into the
    pose's own frame (gtsam's ``Pose2`` tangent at the measurement: ``dt_k = R^T dt_j``)."""
    t = np.eye(3)
    t[:2, :2] = geometry.rotation_matrix(theta).T
    out = t @ np.asarray(cov, float) @ t.T
    return 0.5 * (out + out.T)


def _to_world(pose, cov_body) -> np.ndarray:
    """gtsam's ``Pose2`` marginal (right perturbation, the pose's own frame) in world axes:
    the inverse of :func:`to_k_frame`'s turn."""
    return to_k_frame(cov_body, -pose[2])


def _world_position_covariance(pose, cov_body) -> np.ndarray:
    r = geometry.rotation_matrix(pose[2])
    return r @ cov_body[:2, :2] @ r.T


#: ``perp(l) = (-l_y, l_x) = _PERP @ l``
_PERP = np.array([[0.0, -1.0], [1.0, 0.0]])


def _relative_covariance(xj, xk, cov_j, cov_k) -> np.ndarray:
    """A conservative covariance of ``xk (-) xj`` in j's frame: the two marginals summed
    (cross-correlation ignored), positions rotated into j's frame."""
    rj = geometry.rotation_matrix(xj[2])
    rk = geometry.rotation_matrix(xk[2])
    out = np.zeros((3, 3))
    world = rj @ cov_j[:2, :2] @ rj.T + rk @ cov_k[:2, :2] @ rk.T
    out[:2, :2] = rj.T @ world @ rj
    out[2, 2] = cov_j[2, 2] + cov_k[2, 2]
    # the heading uncertainty of j swings k's position about j
    d = geometry.ominus(xk, xj)[:2]
    lever = np.array([-d[1], d[0]])
    out[:2, :2] += cov_j[2, 2] * np.outer(lever, lever)
    return out
