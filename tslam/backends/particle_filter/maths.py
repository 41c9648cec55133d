"""The filter's maths as pure functions over particle arrays ``(N, 3)``: the motion update and
the sampled proposal, weights, the cloud's mean and spread, regularisation, and the
bookkeeping of a resampling."""

from __future__ import annotations

import math

import numpy as np

from tslam import geometry
from tslam.backends.base import Step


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
