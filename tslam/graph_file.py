"""The ``tslam graph`` command's library function: a g2o pose-graph file optimised.

:func:`optimize_g2o_file` reads the file (:mod:`tslam.logs.g2o`), weighs its edges, checks its
loop closures (:mod:`tslam.backends.loop_consistency`), optimises it
(:class:`tslam.backends.graph_optimizer.PoseGraphOptimizer`), scores the optimum and writes the
poses as TUM rows (:mod:`tslam.logs.tum`). The CLI only parses arguments and prints its dict.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from tslam.backends.graph_optimizer import (
    PoseGraphOptimizer,
    between_errors,
    isotropic_weights,
    sesync_cost,
)
from tslam.backends.loop_consistency import consistent_loop_closures
from tslam.errors import TslamError, UsageError

log = logging.getLogger(__name__)

__all__ = ["optimize_g2o_file"]


def _write_poses(path, ids, poses, header=None) -> None:
    from tslam.logs.tum import write_tum

    write_tum(path, np.asarray(ids, dtype=float), poses, header=header)


def optimize_g2o_file(
    path,
    isotropic: bool = False,
    robust: str = "none",
    out=None,
    initial: str = "lago",
    window: int = 10,
) -> dict:
    """Optimise a 2-D g2o pose graph; the ``tslam graph`` command.

    Weights: the file's information matrices, or SE-Sync's isotropic weights
    (:func:`isotropic_weights`) with ``isotropic=True``: translation sigma ``tau^-1/2``, rotation
    sigma ``(2 kappa)^-1/2``. Gauge: a tight prior
    (:data:`~tslam.backends.graph_optimizer.GAUGE_SIGMA`) on every ``FIX``
    vertex, else on the lowest vertex id, at its file pose (or the origin). Initial values:
    ``initial="lago"`` (gtsam's LAGO over the graph, the default), ``"file"`` (the file's
    vertices) or ``"odometry"`` (spanning-tree composition).

    ``robust="gnc"``: the odometry is the edges ``(k, k+1)`` between consecutive ids; the loop
    closures first pass :func:`consistent_loop_closures` (``window``) and the survivors then
    go through GNC with the TLS loss (``PoseGraphOptimizer.optimize("gnc")``, the odometry
    known inliers), starting from the check's optimum. Without such an odometry chain only
    GNC runs, from the odometry initialisation. ``out`` writes the poses as TUM rows with the
    vertex id as the time.

    Returns a dict:

    - ``cost``: SE-Sync's objective (:func:`sesync_cost`)
      ``f = sum_e kappa_e ||R_j - R_i R_ij||_F^2 + tau_e ||t_j - t_i - R_i t_ij||^2`` over the
      inlier edges (all edges unless ``robust``), ``tau = 2 / trace(inv(I_tt))`` and
      ``kappa = I_thth`` from each edge's information ``I`` in the file, whatever the weights
      optimised; the number SE-Sync's f* refers to;
    - ``chi2``: ``sum_e r_e^T W_e r_e`` over the inlier edges, ``r_e`` gtsam's
      ``Logmap(z^-1 (x_i^-1 x_j))`` and ``W_e`` the information that was optimised (the
      file's, or the isotropic one): twice gtsam's ``graph.error`` without the gauge prior;
    - ``iterations``: of the final Levenberg-Marquardt run; ``time_s``: initialisation, check
      and optimisation (not reading the file); ``n_poses``, ``n_edges``; ``n_outliers``: loop
      closures left out by the check or by GNC (0 unless ``robust``); ``initial``: the
      initialisation used; ``robust``.
    """
    from tslam.logs.g2o import read_g2o

    if robust not in ("none", "gnc"):
        raise UsageError(f"robust must be 'none' or 'gnc', got {robust!r}")
    if initial not in ("lago", "file", "odometry"):
        raise UsageError(f"unknown initialisation {initial!r}: use lago, file or odometry")
    g = read_g2o(path)
    if initial == "file" and not g.has_initial_poses:
        raise UsageError(f"{path}: the file has no initial poses for every vertex; use lago")
    tau, kappa = isotropic_weights(g.information)
    if isotropic:
        info = np.zeros((g.n_edges, 3, 3))
        info[:, 0, 0] = info[:, 1, 1] = tau
        info[:, 2, 2] = 2.0 * kappa
    else:
        info = g.information
    start = g.poses if g.has_initial_poses else np.zeros_like(g.poses)
    anchors = g.fixed if len(g.fixed) else g.ids[:1]
    t0 = time.perf_counter()
    inlier = np.ones(g.n_edges, dtype=bool)
    seed = None
    used = initial
    if robust == "gnc":
        used = "odometry"
        try:
            inlier, seed, check = consistent_loop_closures(
                g.ids, g.edges, g.measurements, info, start[0], window=window
            )
            used = "consistency check"
        except TslamError as exc:
            log.warning("%s: %s; GNC alone", path, exc)
            seed = None
    ia, ja = g.index_of(g.edges[:, 0]), g.index_of(g.edges[:, 1])
    odometry = ja == ia + 1

    opt = PoseGraphOptimizer()
    for vid, pose in zip(g.ids, start if seed is None else seed, strict=True):
        opt.add_variable(int(vid), pose)
    for vid in anchors:
        opt.add_prior(int(vid), start[g.index_of(vid)])
    edge_factor = {}
    for e in np.flatnonzero(inlier):
        (i, j), z = g.edges[e], g.measurements[e]
        edge_factor[e] = opt.add_factor(
            int(i), int(j), z, information=info[e], known_inlier=bool(odometry[e])
        )
    if seed is None:
        if robust == "gnc" or initial == "odometry":
            opt.initialise("odometry")
            used = "odometry"
        elif initial == "lago":
            used = opt.initialise("lago")
    result = opt.optimize("gnc" if robust == "gnc" else "lm")
    for e, k in edge_factor.items():
        inlier[e] = result.weights[k] > 0.5
    elapsed = time.perf_counter() - t0
    keys, poses = opt.estimates()
    pa, pb = poses[ia[inlier]], poses[ja[inlier]]
    cost = sesync_cost(pa, pb, g.measurements[inlier], tau[inlier], kappa[inlier])
    chi2 = 2.0 * float(np.sum(between_errors(pa, pb, g.measurements[inlier], info[inlier])))
    n_outliers = int(np.sum(~inlier))
    if out is not None:
        _write_poses(
            out, keys, poses, header=f"tslam graph {Path(path).name}: vertex id as the time"
        )
    log.info("%s: cost %.6g chi2 %.6g in %d iterations", path, cost, chi2, result.iterations)
    return {
        "cost": cost,
        "chi2": chi2,
        "iterations": result.iterations,
        "time_s": elapsed,
        "n_poses": int(g.n_poses),
        "n_edges": int(g.n_edges),
        "n_outliers": n_outliers,
        "initial": used,
        "robust": robust,
    }
