"""Matching two 2-D point sets: correlative search, then ICP, then how well and how surely.

:func:`match` is :func:`~tslam.matching.correlative.correlative_search` then
:func:`~tslam.matching.icp.icp` from its best pose; its :class:`MatchResult` carries the pose,
the score, the overlap (fraction of source points within ``overlap_distance`` of the
reference), the ambiguity (second distinct peak's score over the best's: near 1 for a
featureless wall, where sliding along it changes nothing), and an information matrix from the
point-to-line Hessian, ``H = sum_i J_i^T J_i / point_sigma^2`` (rank-deficient along a
featureless direction), regularised by ``max_sigma``, with covariance
``inv(H) + diag(min_sigma^2)``; or, with ``InformationOptions(method="sampled")``, from the
scores over the whole window (:func:`~tslam.matching.correlative.sampled_information`).

Its settings come in three small frozen groups: :class:`~tslam.matching.correlative.SearchOptions`
(the window and the score), :class:`IcpOptions` and :class:`InformationOptions`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tslam import geometry
from tslam.errors import TslamError
from tslam.matching.correlative import (
    SearchOptions,
    correlative_search,
    grid_ambiguity,
    mean_score,
    sampled_information,
)
from tslam.matching.field import Reference, as_points
from tslam.matching.icp import icp, icp_open3d, nearest_pairs, pair_residuals

__all__ = [
    "IcpOptions",
    "InformationOptions",
    "MatchResult",
    "match",
    "match_information",
    "runner_up_is_shoulder",
]


@dataclass(frozen=True)
class IcpOptions:
    """The ICP of :func:`match`: ``method`` ``point-to-line``, ``point-to-point``,
    ``open3d-point-to-point``, ``open3d-point-to-plane`` or ``none`` (no ICP); correspondences
    within ``max_distance`` (m); at most ``iterations``."""

    method: str = "point-to-line"
    max_distance: float = 0.04
    iterations: int = 20


@dataclass(frozen=True)
class InformationOptions:
    """How :func:`match` states its uncertainty (module doc).

    ``method``: ``hessian`` (point-to-line rows of ``point_sigma`` m, scaled to
    ``independent_points`` rows where given) or ``sampled`` (the window's scores on a grid of
    ``sample_step`` search steps, ``independent_points`` in the likelihood). ``min_sigma`` is
    added to the covariance; ``max_sigma`` bounds it (m, m, rad).
    """

    method: str = "hessian"
    point_sigma: float = 0.02
    min_sigma: tuple = (0.005, 0.005, 0.005)
    max_sigma: tuple = (1.0, 1.0, 1.0)
    independent_points: float | None = None
    sample_step: int = 2


@dataclass(frozen=True)
class MatchResult:
    """The outcome of :func:`match` (see the module doc)."""

    pose: np.ndarray  # (3,) source frame in the reference frame
    score: float  # correlative score at the refined pose, in [-free_weight, 1]
    overlap: float  # fraction of source points within overlap_distance of the reference
    ambiguity: float  # second distinct peak / best peak (scores), 0 if none
    information: np.ndarray  # (3, 3)
    covariance: np.ndarray  # (3, 3)
    search_pose: np.ndarray  # (3,) the correlative search's best grid pose
    search_score: float
    second_pose: np.ndarray  # (3,)
    icp_rms: float
    icp_iterations: int
    n_points: int
    n_evaluated: int
    #: fraction of the source's contacts inside what the reference observed (1 without ``seen``)
    observed_fraction: float = 1.0

    @property
    def sigmas(self) -> np.ndarray:
        return np.sqrt(np.diag(self.covariance))


def _score_at(ref, pts, free, pose, free_weight, region):
    """``(score, scored contacts, observed_fraction)`` at ``pose``, as the search scores; with
    ``region="observed"`` the contacts' part is of those inside what the reference observed
    (the score is -inf if none is)."""
    moved = geometry.transform_points(pose, pts)
    inside = ref.observed(moved)
    vf = None
    if free is not None and len(free):
        vf = ref.likelihood(geometry.transform_points(pose, free))
    if region == "observed":
        if not inside.any():
            return -np.inf, moved[:0], 0.0
        moved = moved[inside]
    return float(mean_score(ref.likelihood(moved), vf, free_weight)), moved, float(inside.mean())


def _verify(ref, pts, free, pose, free_weight, overlap_distance, region):
    """``(score, overlap, observed_fraction)`` at ``pose`` (:func:`_score_at`); the overlap is
    of the scored contacts."""
    score, moved, fraction = _score_at(ref, pts, free, pose, free_weight, region)
    if not len(moved):
        return score, 0.0, fraction
    overlap = float(np.mean(ref.distance_to(moved) <= overlap_distance))
    return score, overlap, fraction


def runner_up_is_shoulder(
    ref: Reference, points, result: MatchResult, search: SearchOptions, free_points=None, steps=8
) -> bool:
    """Whether ``result``'s runner-up is the best peak's own shoulder, not a peak of its own:
    the score (as the search scores) never falls below the runner-up's on the straight path
    from the best grid pose to it, at ``steps`` poses between. A look-alike place is a second
    peak, with a valley between; a corridor's slide along itself is one broad peak."""
    if not np.all(np.isfinite(result.second_pose)):
        return False
    pts = as_points(points, "source")
    free = None if free_points is None else as_points(free_points, "free points")
    best, second = np.asarray(result.search_pose, float), np.asarray(result.second_pose, float)
    turn = geometry.wrap_angle(second[2] - best[2])

    def score(t: float) -> float:
        pose = best + t * np.array([second[0] - best[0], second[1] - best[1], turn])
        return _score_at(ref, pts, free, pose, search.free_weight, search.region)[0]

    floor = score(1.0)
    return all(score(t) >= floor for t in np.arange(1, steps + 1) / (steps + 1))


def match(
    ref: Reference,
    points,
    initial=(0.0, 0.0, 0.0),
    *,
    free_points=None,
    search: SearchOptions | None = None,
    icp_options: IcpOptions | None = None,
    information: InformationOptions | None = None,
    overlap_distance: float = 0.02,
    min_search_score: float | None = None,
) -> MatchResult:
    """Correlative search around ``initial``, then ICP from its best pose, then the match's
    information (module doc). ``free_points``: where the source's sensor swept free space.

    ``min_search_score``: if the search's best score is below it, the match stops there (no
    ICP, no information: ``information`` zero, ``covariance`` infinite, ``ambiguity`` NaN,
    ``score`` and ``overlap`` at the search's pose) - early rejection of a hopeless pair.
    ``search.region="observed"`` (a reference built with ``observed``): search, information,
    score and overlap count only the contacts inside what the reference observed, at least
    ``search.min_observed`` of them (see :func:`correlative_search`)."""
    search = search or SearchOptions()
    icp_options = icp_options or IcpOptions()
    information = information or InformationOptions()
    search_xy, search_theta, theta_step = search.search_xy, search.search_theta, search.theta_step
    free_weight, distinct_xy, distinct_theta = (
        search.free_weight, search.distinct_xy, search.distinct_theta
    )  # fmt: skip
    region, min_observed = search.region, search.min_observed
    icp_method, icp_max_distance = icp_options.method, icp_options.max_distance
    icp_iterations = icp_options.iterations
    covariance, point_sigma = information.method, information.point_sigma
    min_sigma, max_sigma = information.min_sigma, information.max_sigma
    independent_points, sample_step = information.independent_points, information.sample_step
    pts = as_points(points, "source")
    found = correlative_search(
        ref,
        pts,
        initial,
        options=search,
        free_points=free_points,
        runner_up=covariance != "sampled",
    )
    pose, rms, iters = found.pose, float("nan"), 0
    if min_search_score is not None and found.score < min_search_score:
        pose = np.asarray(found.pose, dtype=float).copy()
        free = None if free_points is None else as_points(free_points, "free points")
        score, overlap, fraction = _verify(
            ref, pts, free, pose, free_weight, overlap_distance, region
        )
        return MatchResult(
            pose=pose,
            score=score,
            overlap=overlap,
            ambiguity=float("nan"),
            information=np.zeros((3, 3)),
            covariance=np.diag(np.full(3, np.inf)),
            search_pose=found.pose,
            search_score=found.score,
            second_pose=np.full(3, np.nan),
            icp_rms=float("nan"),
            icp_iterations=0,
            n_points=len(pts),
            n_evaluated=found.n_evaluated,
            observed_fraction=fraction,
        )
    if icp_method.startswith("open3d-"):
        refined = icp_open3d(
            ref, pts, found.pose, icp_method.removeprefix("open3d-"), icp_max_distance,
            icp_iterations,
        )  # fmt: skip
    elif icp_method != "none":
        refined = icp(ref, pts, found.pose, icp_method, icp_max_distance, icp_iterations)
    if icp_method != "none":
        # ICP must not leave the search's basin: keep the grid pose if it wanders off.
        moved = np.hypot(*(refined.pose[:2] - found.pose[:2]))
        turned = abs(geometry.wrap_angle(refined.pose[2] - found.pose[2]))
        if moved <= 2 * ref.resolution + ref.sigma and turned <= 2 * distinct_theta:
            pose, rms, iters = refined.pose, refined.rms, refined.iterations
    pose = np.asarray(pose, dtype=float).copy()
    pose[2] = geometry.wrap_angle(pose[2])
    free = None if free_points is None else as_points(free_points, "free points")
    score, overlap, fraction = _verify(ref, pts, free, pose, free_weight, overlap_distance, region)
    second_pose = found.second_pose
    if covariance == "sampled":
        theta_res = theta_step or ref.resolution / max(np.max(np.linalg.norm(pts, axis=1)), 1e-3)
        info, cov, grid_poses, grid_scores = sampled_information(
            ref, pts, initial, pose, search_xy, search_theta, theta_res * sample_step,
            ref.resolution * sample_step, independent_points or len(pts), min_sigma, max_sigma,
            region, min_observed,
        )  # fmt: skip
        ambiguity, second_pose = grid_ambiguity(
            grid_poses, grid_scores, distinct_xy, distinct_theta
        )
    elif covariance == "hessian":
        best = max(found.score, 1e-12)
        ambiguity = (
            float(max(found.second_score, 0.0) / best) if np.isfinite(found.second_score) else 0.0
        )
        info, cov = match_information(
            ref, pts, pose, icp_max_distance, point_sigma, min_sigma, max_sigma, independent_points
        )
    else:
        raise TslamError(f"unknown covariance {covariance!r}: use hessian or sampled")
    return MatchResult(
        pose=pose,
        score=score,
        overlap=overlap,
        ambiguity=ambiguity,
        information=info,
        covariance=cov,
        search_pose=found.pose,
        search_score=found.score,
        second_pose=second_pose,
        icp_rms=rms,
        icp_iterations=iters,
        n_points=len(pts),
        n_evaluated=found.n_evaluated,
        observed_fraction=fraction,
    )


def match_information(
    ref, pts, pose, max_distance, point_sigma, min_sigma, max_sigma, independent_points=None
):
    """``(information, covariance)`` of a match at ``pose`` (module doc).

    Only point-to-line rows count (points at a reference point without a normal constrain no
    direction reliably); with none, point-to-point rows. Points of a submap are not
    independent (one surface, one odometry error), so the Hessian is scaled to
    ``independent_points`` rows where given.
    """
    q, nrm, ok, p_ok = nearest_pairs(ref, pts, pose, max_distance)
    h = np.zeros((3, 3))
    if ok.sum():
        has = np.any(nrm != 0, axis=1)
        if has.sum() >= 3:
            p_ok, q, nrm = p_ok[has], q[has], nrm[has]
        _, jac = pair_residuals(pose, p_ok, q, nrm)
        h = jac.T @ jac / point_sigma**2
        if independent_points is not None and len(jac) > independent_points:
            h *= independent_points / len(jac)
    h = h + np.diag(1.0 / np.asarray(max_sigma, dtype=float) ** 2)
    cov = np.linalg.inv(h) + np.diag(np.asarray(min_sigma, dtype=float) ** 2)
    cov = 0.5 * (cov + cov.T)
    return np.linalg.inv(cov), cov
