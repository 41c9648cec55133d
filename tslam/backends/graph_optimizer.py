"""A thin facade over GTSAM for 2-D pose graphs: numpy in, numpy out.

Two classes hold the state of a graph and nothing else:

- :class:`PoseGraphOptimizer` (batch): ``add_variable``, ``add_prior``, ``add_factor``, then
  ``optimize`` with Levenberg-Marquardt (``"lm"``) or graduated non-convexity with the
  truncated-least-squares loss (Yang et al. RA-L 2020): ``"gnc"`` warm-started here,
  ``"gnc-gtsam"`` through ``gtsam.GncLMOptimizer``; then ``estimates``.
- :class:`IncrementalOptimizer` (online, iSAM2): the same ``add_*`` calls buffer new variables
  and factors; ``update`` sends only those to iSAM2 and clears them.

Poses are ``(x, y, theta)`` (``tslam.geometry``); a factor between ``i`` and ``j`` measures the
pose of ``j`` in the frame of ``i``. Keys are non-negative integers. Noise is given either as
per-channel standard deviations ``sigmas`` (m, m, rad) or as a 3 x 3 information matrix.

Beside them, the maths of an edge, numpy only: gtsam's ``BetweenFactorPose2`` residual and
error (:func:`between_residuals`, :func:`between_errors`), SE-Sync's isotropic weights and cost
(Rosen et al., IJRR 2019: :func:`isotropic_weights`, :func:`sesync_cost`) and the spanning-tree
initialisation (:func:`odometry_initialisation`). The loop-closure consistency check is
:mod:`tslam.backends.loop_consistency`; the ``tslam graph`` command's file handling is
:mod:`tslam.graph_file` (docs/pose_graph_optimizer.md).
"""

from __future__ import annotations

import logging
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from tslam import geometry
from tslam.errors import TslamError, UsageError

log = logging.getLogger(__name__)

__all__ = [
    "IncrementalOptimizer",
    "OptimizeResult",
    "PoseGraphOptimizer",
    "between_errors",
    "between_residuals",
    "information_model",
    "isotropic_weights",
    "lm_params",
    "load_gtsam",
    "noise_model",
    "odometry_initialisation",
    "sesync_cost",
    "values_to_array",
]

#: Robust kernels for :meth:`PoseGraphOptimizer.add_factor` (name -> gtsam mEstimator class name).
ROBUST_KERNELS = {
    "huber": "Huber",
    "cauchy": "Cauchy",
    "dcs": "DCS",
    "geman-mcclure": "GemanMcClure",
    "tukey": "Tukey",
}

#: Standard deviation (m, m, rad) of the prior that fixes the gauge (a FIX vertex or the first).
GAUGE_SIGMA = 1e-6


def isotropic_weights(information) -> tuple[np.ndarray, np.ndarray]:
    """SE-Sync's edge weights from information matrices ``(E, 3, 3)`` over ``(x, y, theta)``.

    ``tau = 2 / trace(inv(I_tt))`` (``I_tt`` the 2 x 2 translation block) and
    ``kappa = I_thth``. Returns ``(tau, kappa)``, each ``(E,)``.
    """
    info = np.asarray(information, dtype=float).reshape(-1, 3, 3)
    tau = 2.0 / np.trace(np.linalg.inv(info[:, :2, :2]), axis1=1, axis2=2)
    return tau, info[:, 2, 2].copy()


def sesync_cost(poses_i, poses_j, measurements, tau, kappa) -> float:
    """SE-Sync's objective ``f`` (Rosen et al. 2019, eq. 10 in 2-D) of edges at given poses.

    ``f = sum_e kappa_e ||R_j - R_i R_ij||_F^2 + tau_e ||t_j - t_i - R_i t_ij||^2`` with the
    poses ``(E, 3)`` of each edge's two ends, its measurement ``(E, 3)`` and weights ``(E,)``.
    """
    pi = np.asarray(poses_i, dtype=float).reshape(-1, 3)
    pj = np.asarray(poses_j, dtype=float).reshape(-1, 3)
    z = np.asarray(measurements, dtype=float).reshape(-1, 3)
    ri = geometry.rotation_matrix(pi[:, 2])
    rot = np.sum(
        (geometry.rotation_matrix(pj[:, 2]) - ri @ geometry.rotation_matrix(z[:, 2])) ** 2,
        axis=(1, 2),
    )
    trans = pj[:, :2] - pi[:, :2] - np.einsum("nab,nb->na", ri, z[:, :2])
    return float(np.sum(np.asarray(kappa) * rot + np.asarray(tau) * np.sum(trans**2, axis=1)))


def odometry_initialisation(keys, edges, measurements, root: int, root_pose=(0.0, 0.0, 0.0)):
    """Initial poses by composing measurements along a breadth-first spanning tree from ``root``.

    ``keys`` ``(N,)``, ``edges`` ``(E, 2)`` keys, ``measurements`` ``(E, 3)``. Edges are taken
    in file order, so where the odometry chain comes first the tree is the odometry path.
    Returns ``(N, 3)`` in the order of ``keys``; raises TslamError if the graph is not connected.
    """
    keys = np.asarray(keys)
    index = {int(k): n for n, k in enumerate(keys)}
    adjacency: dict[int, list[tuple[int, int, bool]]] = {int(k): [] for k in keys}
    for e, (i, j) in enumerate(np.asarray(edges)):
        adjacency[int(i)].append((int(j), e, True))
        adjacency[int(j)].append((int(i), e, False))
    poses = np.full((len(keys), 3), np.nan)
    poses[index[int(root)]] = root_pose
    queue = deque([int(root)])
    z = np.asarray(measurements, dtype=float)
    while queue:
        a = queue.popleft()
        for b, e, forward in adjacency[a]:
            if np.isnan(poses[index[b], 0]):
                step = z[e] if forward else geometry.inverse(z[e])
                poses[index[b]] = geometry.compose(poses[index[a]], step)
                queue.append(b)
    if np.isnan(poses[:, 0]).any():
        missing = int(keys[np.isnan(poses[:, 0])][0])
        raise TslamError(f"the pose graph is not connected: vertex {missing} is unreachable")
    return poses


def between_residuals(poses_i, poses_j, measurements) -> np.ndarray:
    """``Logmap(z^-1 (x_i^-1 x_j))`` ``(E, 3)``: gtsam's ``BetweenFactorPose2`` residual."""
    d = geometry.ominus(
        geometry.ominus(np.asarray(poses_j, float), np.asarray(poses_i, float)),
        np.asarray(measurements, float),
    )
    d = np.atleast_2d(d)
    w = geometry.wrap_angle(d[:, 2])
    c1, s = np.cos(w) - 1.0, np.sin(w)
    det = c1**2 + s**2
    small = np.abs(w) < 1e-10
    # Pose2 Logmap: v = w / det * R(pi/2) (R^T t - t)
    ut = np.column_stack([np.cos(w) * d[:, 0] + s * d[:, 1], -s * d[:, 0] + np.cos(w) * d[:, 1]])
    q = ut - d[:, :2]
    q = np.column_stack([-q[:, 1], q[:, 0]])
    scale = np.where(small, 1.0, w / np.where(small, 1.0, det))
    v = np.where(small[:, None], d[:, :2], scale[:, None] * q)
    return np.column_stack([v, w])


def between_errors(poses_i, poses_j, measurements, information) -> np.ndarray:
    """gtsam's ``BetweenFactorPose2`` error (half the squared Mahalanobis norm of
    ``Logmap(z^-1 (x_i^-1 x_j))``) of each edge at the given end poses, vectorised."""
    e = between_residuals(poses_i, poses_j, measurements)
    return 0.5 * np.einsum("na,nab,nb->n", e, np.asarray(information, float).reshape(-1, 3, 3), e)


@dataclass(frozen=True)
class OptimizeResult:
    """What one batch optimisation did. ``error`` is gtsam's ``graph.error`` (half the sum of
    squared whitened residuals) of the whole graph at the result (outliers included); ``weights``
    ``(F,)`` are GNC's final factor weights (1 inlier, 0 outlier; all ones for ``"lm"``);
    ``iterations`` those of the final LM run; ``outer_iterations`` GNC's (0 for ``"lm"``)."""

    method: str
    iterations: int
    error: float
    time_s: float
    weights: np.ndarray
    outer_iterations: int = 0


# ---------------------------------------------------------------- gtsam building blocks
# Public for the other modules that speak gtsam (loop_consistency); poses go in and out through
# tslam.geometry.to_gtsam / from_gtsam and values_to_array.
def load_gtsam():
    """The gtsam module, imported on first use (tslam imports without it)."""
    import gtsam

    return gtsam


def noise_model(sigmas=None, information=None, robust=None, robust_param=None):
    """A factor's noise model from ``sigmas (3,)`` or ``information (3, 3)`` (exactly one),
    wrapped in the robust kernel ``robust`` (:data:`ROBUST_KERNELS`) of ``robust_param``."""
    gtsam = load_gtsam()
    if (sigmas is None) == (information is None):
        raise TslamError("give exactly one of sigmas and information for a factor")
    if sigmas is not None:
        sigmas = np.asarray(sigmas, dtype=float).reshape(3)
        if np.any(~np.isfinite(sigmas)) or np.any(sigmas <= 0):
            raise TslamError(f"factor sigmas must be positive and finite, got {sigmas}")
        model = gtsam.noiseModel.Diagonal.Sigmas(sigmas)
    else:
        model = information_model(np.asarray(information, dtype=float).reshape(3, 3))
    if robust is None:
        return model
    if robust not in ROBUST_KERNELS:
        raise UsageError(
            f"unknown robust kernel {robust!r}: use one of {', '.join(ROBUST_KERNELS)}"
        )
    kernel = getattr(gtsam.noiseModel.mEstimator, ROBUST_KERNELS[robust])
    return gtsam.noiseModel.Robust.Create(kernel.Create(float(robust_param)), model)


def information_model(info):
    """A Gaussian noise model of information ``info`` (3 x 3, symmetric positive semi-definite).
    A singular one (a factor that observes only some directions) goes in as its square root
    ``R`` (``R^T R = info``, from its eigen-decomposition), so that the unobserved directions
    get exactly zero information."""
    gtsam = load_gtsam()
    vals, vecs = np.linalg.eigh(0.5 * (info + info.T))
    if vals.min() > 1e-12 * max(vals.max(), 0.0):
        return gtsam.noiseModel.Gaussian.Information(info)
    if vals.max() <= 0 or vals.min() < -1e-9 * vals.max():
        raise TslamError(f"factor information must be positive semi-definite and non-zero: {info}")
    root = np.sqrt(np.clip(vals, 0.0, None))[:, None] * vecs.T
    return gtsam.noiseModel.Gaussian.SqrtInformation(np.linalg.qr(root)[1], False)


def lm_params(max_iterations, tolerance):
    """Levenberg-Marquardt parameters: at most ``max_iterations``, relative and absolute
    error tolerance ``tolerance``."""
    params = load_gtsam().LevenbergMarquardtParams()
    params.setMaxIterations(int(max_iterations))
    params.setRelativeErrorTol(float(tolerance))
    params.setAbsoluteErrorTol(float(tolerance))
    return params


def values_to_array(values, keys) -> np.ndarray:
    """The ``Pose2`` values of ``keys`` as an array ``(len(keys), 3)``."""
    rows = [[p.x(), p.y(), p.theta()] for p in (values.atPose2(int(k)) for k in keys)]
    return np.array(rows, dtype=float).reshape(-1, 3)


class _Graph:
    """Variables and factors in gtsam form, plus a numpy record of every between factor."""

    def __init__(self):
        gtsam = load_gtsam()
        self.graph = gtsam.NonlinearFactorGraph()
        self.values = gtsam.Values()
        self.between: list[tuple[int, int, int]] = []  # (factor index, i, j)
        self.measurements: list[np.ndarray] = []
        self.sigmas: list[np.ndarray] = []  # per-channel sigmas of each between factor
        self.information: list[np.ndarray] = []  # 3 x 3 information of each between factor
        self.known_inliers: list[int] = []

    def add_variable(self, key: int, pose) -> None:
        if self.values.exists(int(key)):
            raise TslamError(f"variable {key} already exists")
        self.values.insert(int(key), geometry.to_gtsam(pose))

    def add_prior(self, key: int, pose, sigmas) -> int:
        gtsam = load_gtsam()
        self.graph.add(
            gtsam.PriorFactorPose2(int(key), geometry.to_gtsam(pose), noise_model(sigmas))
        )
        index = self.graph.size() - 1
        self.known_inliers.append(index)
        return index

    def add_factor(
        self, i, j, measurement, sigmas, information, robust, robust_param, known_inlier
    ):
        gtsam = load_gtsam()
        model = noise_model(sigmas, information, robust, robust_param)
        self.graph.add(
            gtsam.BetweenFactorPose2(int(i), int(j), geometry.to_gtsam(measurement), model)
        )
        index = self.graph.size() - 1
        self.between.append((index, int(i), int(j)))
        self.measurements.append(np.asarray(measurement, dtype=float).reshape(3))
        if sigmas is None:
            info = np.asarray(information, dtype=float).reshape(3, 3)
            # pinv: a singular information (some directions unobserved) is allowed
            sigmas = np.sqrt(np.diag(np.linalg.pinv(info)))
        else:
            info = np.diag(1.0 / np.asarray(sigmas, dtype=float).reshape(3) ** 2)
        self.sigmas.append(np.asarray(sigmas, dtype=float).reshape(3))
        self.information.append(info)
        if known_inlier:
            self.known_inliers.append(index)
        return index


class PoseGraphOptimizer:
    """A batch 2-D pose graph (kiss-slam's pose_graph_optimizer, over gtsam)."""

    def __init__(self):
        self._g = _Graph()

    @property
    def n_variables(self) -> int:
        return self._g.values.size()

    @property
    def n_factors(self) -> int:
        return self._g.graph.size()

    def add_variable(self, key: int, pose) -> None:
        """A pose variable ``key`` with its initial value ``pose`` ``(3,)``."""
        self._g.add_variable(key, pose)

    def set_initial(self, keys, poses) -> None:
        """Replace the current values of ``keys`` by ``poses`` ``(N, 3)``."""
        for k, p in zip(
            np.asarray(keys), np.asarray(poses, dtype=float).reshape(-1, 3), strict=True
        ):
            self._g.values.update(int(k), geometry.to_gtsam(p))

    def add_prior(self, key: int, pose, sigmas=(GAUGE_SIGMA,) * 3) -> int:
        """A prior on ``key`` (always a known inlier for GNC); returns the factor index."""
        return self._g.add_prior(key, pose, sigmas)

    def add_factor(
        self,
        i: int,
        j: int,
        measurement,
        *,
        sigmas=None,
        information=None,
        robust: str | None = None,
        robust_param: float = 1.0,
        known_inlier: bool = False,
    ) -> int:
        """A between factor: ``measurement`` ``(3,)`` is the pose of ``j`` in the frame of ``i``.

        ``robust`` names an M-estimator (:data:`ROBUST_KERNELS`) with parameter ``robust_param``
        (on the whitened residual). ``known_inlier`` marks it as never an outlier for GNC (the
        odometry chain). Returns the factor's index in the graph.
        """
        return self._g.add_factor(
            i, j, measurement, sigmas, information, robust, robust_param, known_inlier
        )

    def keys(self) -> np.ndarray:
        return np.array(sorted(int(k) for k in self._g.values.keys()), dtype=np.int64)

    def estimates(self) -> tuple[np.ndarray, np.ndarray]:
        """``(keys (N,), poses (N, 3))``, keys sorted."""
        keys = self.keys()
        return keys, values_to_array(self._g.values, keys)

    def estimate(self, key: int) -> np.ndarray:
        p = self._g.values.atPose2(int(key))
        return np.array([p.x(), p.y(), p.theta()])

    def error(self) -> float:
        """gtsam's ``graph.error(values)``: half the sum of squared whitened residuals."""
        return float(self._g.graph.error(self._g.values))

    def initialise(self, method: str = "lago") -> str:
        """Replace the current values by an initial guess computed from the factors; returns
        the method used (``"odometry"`` where LAGO fails, below).

        ``"lago"``: gtsam's LAGO (Carlone et al. 2014): orientations from a linear least-squares
        problem over the graph's cycles, then positions by linear least squares given them (run
        on a copy of the between factors with diagonal Gaussian noise, the marginal sigmas of
        each factor, since LAGO accepts nothing else);
        ``"odometry"``: composition along a breadth-first spanning tree. Uses between factors
        only, so LAGO should not be used while outliers are in the graph.
        """
        gtsam = load_gtsam()
        if method == "lago":
            graph = gtsam.NonlinearFactorGraph()
            for (_, i, j), z, sig in zip(
                self._g.between, self._g.measurements, self._g.sigmas, strict=True
            ):
                graph.add(gtsam.BetweenFactorPose2(i, j, geometry.to_gtsam(z), noise_model(sig)))
            root = int(self.keys()[0])
            graph.add(
                gtsam.PriorFactorPose2(
                    root, self._g.values.atPose2(root), noise_model((GAUGE_SIGMA,) * 3)
                )
            )
            try:
                initial = gtsam.lago.initialize(graph)
            except IndexError:
                # gtsam's LAGO fails with std::map::at on some connected graphs (its spanning
                # tree misses a key); the spanning-tree composition always works
                log.warning("LAGO failed on this graph (std::map::at); initialising by odometry")
                return self.initialise("odometry")
            for k in self.keys():
                self._g.values.update(int(k), initial.atPose2(int(k)))
            return "lago"
        if method == "odometry":
            keys = self.keys()
            edges = np.array([(i, j) for _, i, j in self._g.between]).reshape(-1, 2)
            root = int(keys[0])
            poses = odometry_initialisation(
                keys, edges, np.array(self._g.measurements), root, self.estimate(root)
            )
            self.set_initial(keys, poses)
            return "odometry"
        raise UsageError(f"unknown initialisation {method!r}: use 'lago' or 'odometry'")

    def optimize(
        self,
        method: str = "lm",
        max_iterations: int = 100,
        relative_tolerance: float = 1e-10,
        gnc_inlier_probability: float = 0.99,
        gnc_inner_iterations: int = 10,
        gnc_inner_tolerance: float = 1e-5,
        gnc_step: float = 1.4,
        gnc_max_outer: int = 100,
        gnc_initial_weights=None,
    ) -> OptimizeResult:
        """Optimise from the current values and store the result.

        ``"lm"``: Levenberg-Marquardt (at most ``max_iterations``, stopping when the error
        changes by less than ``relative_tolerance``, relative or absolute).

        ``"gnc"``: graduated non-convexity with the truncated-least-squares loss (Yang,
        Antonante, Tzoumas, Carlone, RA-L 2020), written here so that each outer step starts
        from the previous one (:meth:`_gnc_tls`); ``"gnc-gtsam"``: the same loss through
        ``gtsam.GncLMOptimizer``, which restarts every inner LM from the initial values (slower:
        see docs/pose_graph_optimizer.md). Both: the inlier threshold is the
        ``gnc_inlier_probability`` quantile of the chi-square of the factor's dimension (on
        gtsam's ``factor.error``, half the squared Mahalanobis residual), priors and
        ``known_inlier`` factors are fixed inliers, each inner LM runs at most
        ``gnc_inner_iterations`` with tolerance ``gnc_inner_tolerance``, the control parameter
        ``mu`` grows by ``gnc_step`` per outer step, and an LM polish (``max_iterations``,
        ``relative_tolerance``) of the factors whose final weight exceeds 0.5 follows.
        """
        gtsam = load_gtsam()
        params = lm_params(max_iterations, relative_tolerance)
        t0 = time.perf_counter()
        n = self.n_factors
        weights = np.ones(n)
        outer = 0
        graph = self._g.graph
        if method in ("gnc", "gnc-gtsam"):
            inner = lm_params(gnc_inner_iterations, gnc_inner_tolerance)
            known = sorted(set(self._g.known_inliers))
            if method == "gnc":
                weights, outer = self._gnc_tls(
                    inner,
                    known,
                    gnc_inlier_probability,
                    gnc_step,
                    gnc_max_outer,
                    gnc_initial_weights,
                )
            else:
                gnc_params = gtsam.GncLMParams(inner)
                gnc_params.setLossType(gtsam.GncLossType.TLS)
                gnc_params.setLambdaStep(float(gnc_step))
                if int(gnc_max_outer) != gnc_params.maxIterations:
                    gnc_params.setMaxIterations(int(gnc_max_outer))
                gnc_params.setKnownInliers(known)
                gnc = gtsam.GncLMOptimizer(graph, self._g.values, gnc_params)
                gnc.setInlierCostThresholdsAtProbability(gnc_inlier_probability)
                self._g.values = gnc.optimize()
                weights = np.asarray(gnc.getWeights(), dtype=float).reshape(n)
            graph = gtsam.NonlinearFactorGraph()
            for k in range(n):
                if weights[k] > 0.5:
                    graph.add(self._g.graph.at(k))
        elif method != "lm":
            raise UsageError(
                f"unknown optimisation method {method!r}: use 'lm', 'gnc' or 'gnc-gtsam'"
            )
        optimizer = gtsam.LevenbergMarquardtOptimizer(graph, self._g.values, params)
        self._g.values = optimizer.optimize()
        elapsed = time.perf_counter() - t0
        return OptimizeResult(
            method, int(optimizer.iterations()), self.error(), elapsed, weights, outer
        )

    def _gnc_tls(self, inner, known_inliers, probability, step, max_outer, initial=None):
        """GNC with the TLS loss, warm-started: returns ``(weights (F,), outer iterations)`` and
        leaves the last inner estimate in the values.

        With ``u_k`` gtsam's ``error`` of factor ``k`` (half its squared Mahalanobis residual,
        Gaussian noise, any robust kernel removed) and ``c_k`` its threshold, the TLS weights
        at control parameter ``mu`` are ``1`` where ``u <= mu/(mu+1) c``, ``0`` where
        ``u >= (mu+1)/mu c`` and ``sqrt(c mu (mu+1) / u) - mu`` between (Yang et al. 2020,
        Prop. 3 and Remark 5). ``mu`` starts at ``c / (2 max u - c)`` at the least-squares
        solution (stopping there if no residual exceeds its threshold) and grows by ``step``;
        the loop ends when every weight is within 1e-4 of 0 or 1, or the weighted cost changes
        by less than 1e-5 relative. Each step's LM starts from the previous step's estimate.
        """
        from scipy.stats import chi2

        gtsam = load_gtsam()
        n = self.n_factors
        free = np.ones(n, dtype=bool)
        free[list(known_inliers)] = False
        between = {idx: k for k, (idx, _, _) in enumerate(self._g.between)}
        free_idx = np.flatnonzero(free)
        for idx in free_idx:
            if int(idx) not in between:
                raise TslamError(f"factor {idx} is neither a between factor nor a known inlier")
        rows = [between[int(idx)] for idx in free_idx]
        gauss = []  # each free factor with its Gaussian noise (robust kernel removed)
        for k in rows:
            _, i, j = self._g.between[k]
            model = gtsam.noiseModel.Gaussian.Information(self._g.information[k])
            gauss.append(
                gtsam.BetweenFactorPose2(i, j, geometry.to_gtsam(self._g.measurements[k]), model)
            )
        fixed = gtsam.NonlinearFactorGraph()
        for idx in np.flatnonzero(~free):
            fixed.add(self._g.graph.at(int(idx)))
        threshold = 0.5 * chi2.ppf(probability, 3)

        def residuals(values):
            return np.array([f.error(values) for f in gauss])

        def weighted(w):
            graph = gtsam.NonlinearFactorGraph(fixed)
            for wk, f, k in zip(w, gauss, rows, strict=True):
                if wk >= 1.0:
                    graph.add(f)
                elif wk > 0.0:
                    _, i, j = self._g.between[k]
                    model = gtsam.noiseModel.Gaussian.Information(wk * self._g.information[k])
                    graph.add(gtsam.BetweenFactorPose2(i, j, f.measured(), model))
            return graph

        w = np.ones(len(gauss))
        if initial is not None:
            initial = np.asarray(initial, dtype=float).reshape(n)
            w = np.clip(initial[free_idx], 0.0, 1.0)
        values = gtsam.LevenbergMarquardtOptimizer(weighted(w), self._g.values, inner).optimize()
        u = residuals(values)
        outer = 0
        if len(u) and u.max() > threshold:
            mu = threshold / (2.0 * u.max() - threshold)
            prev_cost = None
            for outer in range(1, int(max_outer) + 1):  # noqa: B007
                with np.errstate(divide="ignore"):
                    w = np.sqrt(threshold * mu * (mu + 1.0) / u) - mu
                w = np.clip(np.nan_to_num(w, nan=1.0, posinf=1.0), 0.0, 1.0)
                w[u >= (mu + 1.0) / mu * threshold] = 0.0
                w[u <= mu / (mu + 1.0) * threshold] = 1.0
                graph = weighted(w)
                values = gtsam.LevenbergMarquardtOptimizer(graph, values, inner).optimize()
                u = residuals(values)
                cost = graph.error(values)
                binary = np.all(np.minimum(w, 1.0 - w) < 1e-4)
                if binary or (prev_cost is not None and abs(cost - prev_cost) <= 1e-5 * prev_cost):
                    break
                prev_cost = cost
                mu *= step
            # final weights at the final estimate, as binary decisions
            w = (u < threshold).astype(float)
        self._g.values = values
        weights = np.ones(n)
        weights[free_idx] = w
        return weights, outer

    def between_factors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(factor indices (E,), edges (E, 2), measurements (E, 3))`` of the between factors."""
        rows = np.array(self._g.between, dtype=np.int64).reshape(-1, 3)
        return rows[:, 0], rows[:, 1:], np.array(self._g.measurements).reshape(-1, 3)


# Below this many keys, estimates() retracts each pose alone rather than every pose of the graph.
_FEW_KEYS = 256


class IncrementalOptimizer:
    """An online 2-D pose graph on iSAM2 (Kaess et al. 2012).

    ``add_variable`` / ``add_prior`` / ``add_factor`` buffer; ``update`` sends only the new
    factors and values to iSAM2, then clears the buffers. Estimates and marginal covariances
    are those of iSAM2 after the last update.
    """

    def __init__(
        self,
        relinearize_threshold: float = 0.01,
        relinearize_skip: int = 1,
        factorization: str = "cholesky",
    ):
        """``factorization``: ``"cholesky"`` (gtsam's default, the faster) or ``"qr"``. A long
        unclosed chain (a straight 720-step one with 0.02 rad of heading noise a step, or the
        Freiburg clinic log's first 3,560 scans) squares Cholesky's conditioning past what its
        pivots survive, and iSAM2 stops with "Indeterminate linear system": then the optimiser
        rebuilds itself with QR from every factor so far and goes on (:attr:`factorization`
        says which is in use)."""
        if factorization not in ("cholesky", "qr"):
            raise TslamError(f"unknown factorization {factorization!r}: use cholesky or qr")
        self._relinearize = (relinearize_threshold, relinearize_skip)
        self.factorization = factorization
        self._isam = self._make_isam(factorization)
        self._history = load_gtsam().NonlinearFactorGraph()  # every factor sent, in order
        self._new = _Graph()
        self._estimate = None  # every pose, computed on demand: most updates need only a few
        self._updated = False
        self._n_factors = 0

    def _make_isam(self, factorization: str):
        gtsam = load_gtsam()
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(self._relinearize[0])
        params.relinearizeSkip = self._relinearize[1]
        params.setFactorization("QR" if factorization == "qr" else "CHOLESKY")
        return gtsam.ISAM2(params)

    def add_variable(self, key: int, pose) -> None:
        self._new.add_variable(key, pose)

    def add_prior(self, key: int, pose, sigmas=(GAUGE_SIGMA,) * 3) -> int:
        self._new.add_prior(key, pose, sigmas)
        return self._n_factors + self._new.graph.size() - 1

    def add_factor(
        self,
        i: int,
        j: int,
        measurement,
        *,
        sigmas=None,
        information=None,
        robust: str | None = None,
        robust_param: float = 1.0,
    ) -> int:
        """Buffer a between factor (see :meth:`PoseGraphOptimizer.add_factor`); returns the index
        it will have in iSAM2's factor list."""
        self._new.add_factor(i, j, measurement, sigmas, information, robust, robust_param, False)
        return self._n_factors + self._new.graph.size() - 1

    def update(self, extra_iterations: int = 0) -> None:
        """Send the buffered factors and values to iSAM2 (then ``extra_iterations`` more
        relinearisation steps with nothing new, useful after a loop closure)."""
        try:
            self._isam.update(self._new.graph, self._new.values)
        except RuntimeError as exc:
            if self.factorization != "cholesky" or "Indeterminate" not in str(exc):
                raise
            self._rebuild_with_qr()
        self._history.push_back(self._new.graph)
        self._n_factors += self._new.graph.size()
        for _ in range(extra_iterations):
            self._isam.update()
        self._new = _Graph()
        self._estimate, self._updated = None, True

    def _full_estimate(self):
        if self._estimate is None:
            self._estimate = self._isam.calculateEstimate()
        return self._estimate

    def _rebuild_with_qr(self) -> None:
        """A fresh iSAM2 by QR over every factor so far and the new ones, from the failed
        update's linearisation point (the last estimate, but for the latest relinearisation
        step), so that no update has to extract every pose in case one fails. Factor indices
        stay as they were: the factors go in in the same order."""
        log.warning("iSAM2 by Cholesky met an indeterminate system; going on by QR")
        gtsam = load_gtsam()
        values = gtsam.Values()
        if self._updated:  # from the failed update's linearisation point (its new keys aside)
            before = self._isam.getLinearizationPoint()
            for key in before.keys():
                if not self._new.values.exists(key):
                    values.insert(key, before.atPose2(key))
        values.insert(self._new.values)
        graph = gtsam.NonlinearFactorGraph()
        graph.push_back(self._history)
        graph.push_back(self._new.graph)
        self.factorization = "qr"
        self._isam = self._make_isam("qr")
        self._isam.update(graph, values)

    def estimate(self, key: int) -> np.ndarray:
        p = self._isam.calculateEstimatePose2(int(key))
        return np.array([p.x(), p.y(), p.theta()])

    def estimates(self, keys=None) -> np.ndarray:
        """Poses ``(N, 3)`` of ``keys`` (default: every key, sorted) after the last update."""
        if not self._updated:
            raise TslamError("no estimate yet: call update() first")
        if keys is None:  # every key, sorted: gtsam's own extraction (fast)
            return np.asarray(load_gtsam().utilities.extractPose2(self._full_estimate())).reshape(
                -1, 3
            )
        if self._estimate is None and len(keys) <= _FEW_KEYS:
            return np.array([self.estimate(k) for k in keys], dtype=float).reshape(-1, 3)
        return values_to_array(self._full_estimate(), keys)

    def marginal_covariance(self, key: int) -> np.ndarray:
        """The 3 x 3 marginal covariance of ``key`` in gtsam's tangent order (x, y, theta),
        in the frame of the pose (gtsam's right-perturbation convention)."""
        return np.asarray(self._isam.marginalCovariance(int(key)))

    def relative_covariance(self, i: int, j: int) -> np.ndarray:
        """The 3 x 3 covariance of ``x_i^-1 x_j`` in ``j``'s frame (right perturbation), from
        the joint marginal of the two poses: ``S_jj + A S_ii A^T - A S_ij - S_ji A^T`` with
        ``A = Ad(x_j^-1 x_i)``, since ``d(x_i^-1 x_j) = d_j - A d_i`` to first order."""
        joint = np.asarray(self._isam.jointMarginalCovariance([int(i), int(j)]).fullMatrix())
        xi, xj = (
            self._isam.calculateEstimatePose2(int(i)),
            self._isam.calculateEstimatePose2(int(j)),
        )
        a = xi.between(xj).inverse().AdjointMap()
        s_ii, s_ij, s_jj = joint[:3, :3], joint[:3, 3:], joint[3:, 3:]
        out = s_jj + a @ s_ii @ a.T - a @ s_ij - s_ij.T @ a.T
        return 0.5 * (out + out.T)
