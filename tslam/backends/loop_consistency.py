"""Which loop closures of a 2-D pose graph are consistent: a pairwise check, then one at the optimum.

:func:`consistent_loop_closures` is the outlier check that ``tslam graph --robust gnc`` runs
before GNC (:func:`tslam.graph_file.optimize_g2o_file`, docs/pose_graph_optimizer.md). It
builds its graphs with gtsam directly, through the helpers of
:mod:`tslam.backends.graph_optimizer`.
"""

from __future__ import annotations

import numpy as np

from tslam import geometry
from tslam.backends.graph_optimizer import (
    GAUGE_SIGMA,
    between_errors,
    between_residuals,
    lm_params,
    load_gtsam,
    noise_model,
    values_to_array,
)
from tslam.errors import TslamError

__all__ = ["consistent_loop_closures"]


def _innovation_d2(marginals, poses, i, j, z, information) -> float:
    """Squared Mahalanobis norm of edge ``(i, j)``'s residual ``e = Logmap(z^-1 (x_i^-1 x_j))``
    under ``inv(information) + J C J^T``: ``C`` the 6 x 6 joint marginal of ``x_i, x_j`` (gtsam's
    right-perturbation tangent spaces) and ``J = [-Ad(h^-1), I]`` with ``h = x_i^-1 x_j``, the
    first-order derivative of ``h`` (that of the Logmap, near the identity, taken as I)."""
    gtsam = load_gtsam()
    keys = gtsam.KeyVector()
    keys.append(int(i))
    keys.append(int(j))
    joint = np.asarray(marginals.jointMarginalCovariance(keys).fullMatrix())
    h = geometry.ominus(poses[j], poses[i])
    jac = np.hstack([-np.asarray(geometry.to_gtsam(geometry.inverse(h)).AdjointMap()), np.eye(3)])
    total = np.linalg.inv(information) + jac @ joint @ jac.T
    residual = between_residuals(poses[i], poses[j], z)[0]
    return float(residual @ np.linalg.solve(total, residual))


def consistent_loop_closures(
    keys,
    edges,
    measurements,
    information,
    first_pose=(0.0, 0.0, 0.0),
    window: int = 10,
    probability: float = 0.99,
    max_rounds: int = 5,
    min_support: int = 2,
    variance_factor: bool = True,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Which loop closures are consistent: a pairwise check, then a check at the optimum.

    The odometry is the edges ``(k, k+1)`` between consecutive ``keys`` (it must reach every
    key); every other edge is a loop closure. Returns ``(accepted (E,) bool, poses (N, 3),
    info)``: odometry always accepted; ``poses`` the optimum (order of ``keys``) of the odometry
    and the accepted closures; ``info`` counts per stage.

    1. Pairwise consistency (in the spirit of Olson's single-cluster graph partitioning and
       Mangelson et al.'s PCM, ICRA 2018): two closures ``a = (i, j)`` and ``b = (k, l)``
       (oriented so ``i < j``) whose ends are within ``window`` poses of each other
       (``|i - k| <= window`` and ``|j - l| <= window``) close a cycle with two short stretches
       of odometry: ``z_a (+) odo(j -> l) (+) z_b^-1 (+) odo(k -> i)`` is the identity for two
       true closures. The odometry stretches are read off dead reckoning. The pair agrees when
       the cycle's squared Mahalanobis norm under
       ``Sigma_a + Sigma_b + (|j - l| + |i - k|) * mean odometry covariance`` (a first-order
       sum that ignores the rotation of covariances along the cycle) is below the
       ``probability`` quantile of chi-square(3). A closure with at least ``min_support``
       agreeing neighbours is *supported*. A random false closure almost never is (no
       neighbour, or ones that disagree; with ``min_support=1``, 1 or 2 of 560 random false
       closures on Olson's Manhattan found one agreeing neighbour by chance, with 2 none did);
       an isolated true closure is not either, and is judged in step 2.
    2. Check at the optimum: optimise (LM) the odometry plus the accepted closures (first the
       supported ones). An accepted closure stays if its error there (gtsam's ``factor.error``,
       half its squared Mahalanobis residual) is below half that chi-square quantile; a
       closure left out comes in if its *innovation* passes the chi-square test: its residual
       under its own covariance plus that of the estimated relative pose of its two ends
       (:func:`_innovation_d2`, from gtsam's joint marginals), so that a true closure into a
       weakly constrained part of the graph (whose estimate the missing closure would move) is
       not rejected for its large residual alone. With ``variance_factor`` both covariances
       are first scaled by the a posteriori variance factor ``s0^2 = chi2 / redundancy`` of the
       accepted graph at its optimum (clipped to [1e-6, 1]; ``redundancy = 3 (edges - poses
       + 1)``): where the files' information is pessimistic (Olson's Manhattan: ``s0^2`` =
       0.023) the unscaled test lets false closures into weak parts of the graph. Repeated
       until the set no longer changes (at most ``max_rounds``); ``info["variance_factor"]``
       lists ``s0^2`` per round.
    """
    from scipy.stats import chi2

    gtsam = load_gtsam()
    keys = np.asarray(keys, dtype=np.int64)
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    z = np.asarray(measurements, dtype=float).reshape(-1, 3)
    info = np.asarray(information, dtype=float).reshape(-1, 3, 3)
    index = {int(k): n for n, k in enumerate(keys)}
    a = np.array([index[int(i)] for i in edges[:, 0]], dtype=np.int64)
    b = np.array([index[int(j)] for j in edges[:, 1]], dtype=np.int64)
    odometry = b == a + 1
    first = np.full(len(keys), -1)
    for e in np.flatnonzero(odometry)[::-1]:
        first[b[e]] = e
    if np.any(first[1:] < 0):
        missing = int(keys[1:][first[1:] < 0][0])
        raise TslamError(f"no odometry edge into vertex {missing}: cannot check loop closures")
    quantile = float(chi2.ppf(probability, 3))
    # dead reckoning along the odometry
    steps = np.zeros((len(keys), 3))
    steps[1:] = z[first[1:]]
    dr = np.zeros((len(keys), 3))
    dr[0] = first_pose
    for k in range(1, len(keys)):
        dr[k] = geometry.compose(dr[k - 1], steps[k])
    odo_cov = np.linalg.inv(info[odometry]).mean(axis=0)
    # 1. pairwise consistency of nearby closures
    lc = np.flatnonzero(~odometry)
    flip = a[lc] > b[lc]
    lo, hi = np.where(flip, b[lc], a[lc]), np.where(flip, a[lc], b[lc])
    zl = z[lc].copy()
    zl[flip] = geometry.inverse(zl[flip])
    cov = np.linalg.inv(info[lc])
    support = np.zeros(len(lc), dtype=np.int64)
    for n in range(len(lc)):
        near = (np.abs(lo - lo[n]) <= window) & (np.abs(hi - hi[n]) <= window)
        near[n] = False
        k = np.flatnonzero(near)
        if not len(k):
            continue
        cycle = geometry.compose(zl[n], geometry.ominus(dr[hi[k]], dr[hi[n]]))
        cycle = geometry.compose(cycle, geometry.inverse(zl[k]))
        cycle = geometry.compose(cycle, geometry.ominus(dr[lo[n]], dr[lo[k]]))
        cycle[:, 2] = geometry.wrap_angle(cycle[:, 2])
        n_odo = np.abs(hi[k] - hi[n]) + np.abs(lo[k] - lo[n])
        total = cov[n] + cov[k] + n_odo[:, None, None] * odo_cov
        d2 = np.einsum("na,nab,nb->n", cycle, np.linalg.inv(total), cycle)
        support[n] = int(np.sum(d2 < quantile))
    accepted = odometry.copy()
    accepted[lc[support >= min_support]] = True
    stats = {"closures": int(len(lc)), "supported": int(np.sum(support >= min_support))}

    # 2. the check at the optimum, repeated
    def factor(e):
        model = gtsam.noiseModel.Gaussian.Information(info[e])
        return gtsam.BetweenFactorPose2(int(a[e]), int(b[e]), geometry.to_gtsam(z[e]), model)

    prior = gtsam.PriorFactorPose2(
        0, geometry.to_gtsam(first_pose), noise_model((GAUGE_SIGMA,) * 3)
    )
    poses = dr
    rounds = 0
    stats_rounds: list[float] = []
    for rounds in range(1, int(max_rounds) + 1):  # noqa: B007
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        graph.add(prior)
        for e in np.flatnonzero(accepted):
            graph.add(factor(e))
        for k in range(len(keys)):
            values.insert(k, geometry.to_gtsam(poses[k]))
        result = gtsam.LevenbergMarquardtOptimizer(graph, values, lm_params(100, 1e-8)).optimize()
        poses = values_to_array(result, range(len(keys)))
        u = between_errors(poses[a], poses[b], z, info)
        again = odometry | (accepted & (u < 0.5 * quantile))
        # a closure left out is judged by its innovation: residual covariance plus the
        # uncertainty of the estimated relative pose (joint marginal of its two ends)
        out = np.flatnonzero(~accepted)
        # a posteriori variance factor: chi2 / redundancy of the accepted graph at its optimum
        redundancy = 3 * (int(np.sum(accepted)) - (len(keys) - 1))
        factor2 = 2.0 * float(np.sum(u[accepted])) / max(redundancy, 1)
        factor2 = float(np.clip(factor2, 1e-6, 1.0)) if variance_factor else 1.0
        stats_rounds.append(factor2)
        if len(out):
            marginals = gtsam.Marginals(graph, result)
            for e in out:
                if u[e] > 1e3 * quantile / factor2:
                    continue  # hopeless: skip the marginal
                d2 = _innovation_d2(marginals, poses, a[e], b[e], z[e], info[e])
                again[e] = d2 / factor2 < quantile
        if np.array_equal(again, accepted):
            break
        accepted = again
    stats.update(accepted=int(np.sum(accepted[lc])), rounds=rounds, variance_factor=stats_rounds)
    return accepted, poses, stats
