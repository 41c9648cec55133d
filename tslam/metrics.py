"""Trajectory metrics: the paper's zeta, E, omega_n and Omega, and Kümmerle's relations.

Defined in docs/definitions.md section 7.

Pure functions over numpy arrays, no I/O. Poses are ``(N, 3)`` arrays ``(x, y, theta)`` in the
world frame (metres, radians; :mod:`tslam.geometry`); timestamps are ``(N,)`` seconds. Names
follow the paper (Pearson et al., ICRA 2013, section II-D): ``Psi_GT`` the ground truth,
``Psi_IN`` the input (dead reckoning from ``dPsi_IN``, the paper's eq. 1) and ``Psi_X`` the
estimate of a method X.

- Pose change error, eqs. (2)-(3): :func:`pose_change_errors`, :func:`interval_steps`,
  :func:`zeta` (a ratio of sums; see there why).
- Absolute error after a rigid 2-D alignment, eqs. (4)-(7): :func:`absolute_errors`,
  :func:`median_error` (E), :func:`omega_n`, :func:`big_omega` (Omega).
- Relations (Kümmerle et al. 2009, "On measuring the accuracy of SLAM algorithms"):
  :func:`relation_residuals`, :func:`relation_errors`.
- :func:`evaluate` puts them together into one flat, JSON-able dict (the keys of
  ``tslam metrics --json`` and of ``result.json``); :func:`error_series` gives the per-sample
  series for figures.

evo's APE and RPE, for comparison, are in :mod:`tslam.evo_adapter` (evo is GPL-3.0).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from tslam.errors import TslamError
from tslam.geometry import align_2d, apply_alignment, ominus, wrap_angle

__all__ = [
    "absolute_errors",
    "big_omega",
    "error_series",
    "evaluate",
    "interval_steps",
    "largest_raw_error",
    "match_times",
    "median_error",
    "omega_n",
    "pose_change_errors",
    "relation_errors",
    "relation_residuals",
    "statistics",
    "tracking_failure",
    "zeta",
    "zeta_key",
]

logger = logging.getLogger(__name__)

#: Default tolerance (s) when associating an estimate with its reference or input by time.
SYNC_MAX_DT = 0.01
#: Kümmerle's tolerance (s) between a relation's timestamp and the estimated pose paired with it.
RELATIONS_MAX_DT = 0.1
#: The one definition of a tracking failure (docs/definitions.md, section 7): the estimate is
#: more than this far (metres) from the truth, unaligned, at some whisk.
LOST_ERROR_M = 0.3


def _poses(p, name: str) -> np.ndarray:
    a = np.asarray(p, dtype=float)
    if a.ndim != 2 or a.shape[1] != 3:
        raise TslamError(f"{name}: expected poses of shape (N, 3), got {a.shape}")
    return a


def _same_length(**arrays) -> int:
    lengths = {name: len(a) for name, a in arrays.items()}
    if len(set(lengths.values())) != 1:
        raise TslamError(f"lengths differ: {lengths}")
    n = next(iter(lengths.values()))
    if n == 0:
        raise TslamError(f"no poses: {lengths}")
    return n


def _ratio(num, den):
    """``num / den`` elementwise, with ``0 / 0 = NaN`` and ``x / 0 = inf`` for ``x > 0``."""
    num = np.asarray(num, dtype=float)
    den = np.asarray(den, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = num / den
    return np.where(den == 0, np.where(num == 0, np.nan, np.inf), r)


# ---------------------------------------------------------------- association by time
def match_times(t_query, t_ref, max_dt: float) -> np.ndarray:
    """For each time in ``t_query (M,)``, the index into ``t_ref (N,)`` of the nearest time, or
    -1 where none lies within ``max_dt`` seconds (inclusive).

    ``t_ref`` need not be sorted (CARMEN scan times sometimes go backwards). On a tie the earlier
    time wins, and among equal times the first in ``t_ref``'s order. Returns ``(M,)`` int.
    """
    tq = np.asarray(t_query, dtype=float).reshape(-1)
    tr = np.asarray(t_ref, dtype=float).reshape(-1)
    if len(tr) == 0:
        return np.full(len(tq), -1, dtype=int)
    order = np.argsort(tr, kind="stable")
    ts = tr[order]
    hi = np.searchsorted(ts, tq, side="left")
    lo = hi - 1
    hi_c = np.clip(hi, 0, len(ts) - 1)
    lo_c = np.clip(lo, 0, len(ts) - 1)
    d_hi = np.where(hi < len(ts), ts[hi_c] - tq, np.inf)
    d_lo = np.where(lo >= 0, tq - ts[lo_c], np.inf)
    k = np.where(d_lo <= d_hi, lo_c, hi_c)
    k = np.searchsorted(ts, ts[k], side="left")
    return np.where(np.minimum(d_lo, d_hi) <= max_dt, order[k], -1)


# ---------------------------------------------------------------- statistics
def statistics(values) -> dict:
    """evo's fixed statistics of an error array: ``rmse, mean, median, std, min, max``.

    ``std`` is the population standard deviation (``ddof = 0``), as in evo, so that these
    numbers compare with evo's one to one. NaN for every entry when ``values`` is empty.
    """
    v = np.asarray(values, dtype=float).reshape(-1)
    if len(v) == 0:
        return dict.fromkeys(("rmse", "mean", "median", "std", "min", "max"), math.nan)
    return {
        "rmse": float(np.sqrt(np.mean(v * v))),
        "mean": float(np.mean(v)),
        "median": float(np.median(v)),
        "std": float(np.std(v)),
        "min": float(np.min(v)),
        "max": float(np.max(v)),
    }


def _summary(values) -> tuple[float, float, float, float]:
    """Mean, sample std (``ddof = 1``, NaN for fewer than 2 values), min, max; NaN if empty."""
    v = np.asarray(values, dtype=float).reshape(-1)
    if len(v) == 0:
        return math.nan, math.nan, math.nan, math.nan
    std = float(np.std(v, ddof=1)) if len(v) > 1 else math.nan
    return float(np.mean(v)), std, float(np.min(v)), float(np.max(v))


# ---------------------------------------------------------------- absolute error, eqs. (4)-(7)
def absolute_errors(est, gt) -> tuple[np.ndarray, np.ndarray]:
    """Per-pose position error after a rigid 2-D alignment, the paper's eq. (4).

    ``H`` is the rotation and translation (no scale, never a reflection:
    :func:`tslam.geometry.align_2d`) minimising ``sum_n |H(est_n) - gt_n|^2`` over the positions;
    then ``e_n = |position of H(est[n]) - gt[n]|``. ``est`` and ``gt`` are ``(N, 3)`` world-frame
    poses at the same instants. Returns ``(e (N,) metres, H (3,))``, ``H`` as a pose to use with
    :func:`tslam.geometry.apply_alignment`.
    """
    est = _poses(est, "est")
    gt = _poses(gt, "gt")
    _same_length(est=est, gt=gt)
    h = align_2d(est[:, :2], gt[:, :2])
    aligned = apply_alignment(h, est)
    d = aligned[:, :2] - gt[:, :2]
    return np.hypot(d[:, 0], d[:, 1]), h


def median_error(e) -> float:
    """``E = median_n e_n``, the paper's eq. (5), in the unit of ``e`` (metres)."""
    e = np.asarray(e, dtype=float).reshape(-1)
    if len(e) == 0:
        raise TslamError("median_error: no errors")
    return float(np.median(e))


def omega_n(e_x, e_in) -> np.ndarray:
    """``omega_n = e_n^X / e_n^IN`` per sample, the paper's eq. (6). Shapes ``(N,)``.

    Where ``e_n^IN = 0`` the ratio is NaN if ``e_n^X = 0`` too (undefined) and ``inf`` otherwise.
    """
    e_x = np.asarray(e_x, dtype=float).reshape(-1)
    e_in = np.asarray(e_in, dtype=float).reshape(-1)
    _same_length(e_x=e_x, e_in=e_in)
    return _ratio(e_x, e_in)


def big_omega(e_x, e_in) -> float:
    """``Omega = E^X / E^IN``, the paper's eq. (7).

    Takes either the two medians ``E`` or the two error series ``e_n`` (the median of a scalar
    is itself). NaN if both medians are 0, ``inf`` if only ``E^IN`` is.
    """
    return float(_ratio(np.median(e_x), np.median(e_in)))


def largest_raw_error(est, gt) -> float:
    """``max_n |Psi_X[n].xy - Psi_GT[n].xy|``: the largest position error without alignment
    (an alignment fitted over the whole run would absorb part of a loss)."""
    est = _poses(est, "est")
    gt = _poses(gt, "gt")
    _same_length(est=est, gt=gt)
    if len(est) == 0:
        raise TslamError("largest_raw_error: no poses")
    return float(np.max(np.hypot(*(est[:, :2] - gt[:, :2]).T)))


def tracking_failure(metrics: dict) -> bool | None:
    """Whether a run lost track: its ``error_max_m`` (the largest unaligned position error)
    exceeds :data:`LOST_ERROR_M`; None where the run has no such metric (no ground truth, or
    stored before the metric existed)."""
    value = metrics.get("error_max_m")
    if not isinstance(value, int | float) or isinstance(value, bool) or math.isnan(value):
        return None
    return bool(value > LOST_ERROR_M)


# ---------------------------------------------------------------- pose change error, eqs. (2)-(3)
def interval_steps(t, interval_s: float) -> int:
    """``L = T_zeta / T``, the pose-change interval in steps (the paper's eq. 2).

    ``T = (t[-1] - t[0]) / (N - 1)`` is the mean step period of ``t (N,)`` (seconds); ``L`` is
    rounded to the nearest integer (halves up) and is at least 1. It may be ``>= N``, in which
    case no pair of poses is that far apart and :func:`zeta` is NaN.
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    if len(t) < 2:
        raise TslamError(f"interval_steps: need at least 2 timestamps, got {len(t)}")
    span = t[-1] - t[0]
    if not span > 0:
        raise TslamError(f"interval_steps: the timestamps span {span} s, not a positive time")
    if not interval_s > 0:
        raise TslamError(f"interval_steps: T_zeta must be > 0 s, got {interval_s}")
    period = span / (len(t) - 1)
    return max(1, int(math.floor(interval_s / period + 0.5)))


def pose_change_errors(est, gt, interval_steps: int) -> np.ndarray:
    """``q_n = |trans((Psi_X[n+L] (-) Psi_X[n]) (-) (Psi_GT[n+L] (-) Psi_GT[n]))|``, eq. (3).

    ``est`` and ``gt`` are ``(N, 3)``, ``L = interval_steps``; returns ``q (N - L,)`` metres for
    ``n = 0 .. N-L-1`` (empty if ``L >= N``). The norm of the translation of ``a (-) b`` equals
    ``|a.xy - b.xy|``, the paper's ``Q(.)`` of a difference. With ``L`` steps this is evo's RPE
    (translation part, all pairs).
    """
    est = _poses(est, "est")
    gt = _poses(gt, "gt")
    n = _same_length(est=est, gt=gt)
    steps = int(interval_steps)
    if steps < 1:
        raise TslamError(f"pose_change_errors: L must be >= 1, got {interval_steps}")
    if steps >= n:
        return np.zeros(0)
    r = ominus(ominus(est[steps:], est[:-steps]), ominus(gt[steps:], gt[:-steps]))
    return np.hypot(r[:, 0], r[:, 1])


def zeta(est, inp, gt, interval_steps: int) -> float:
    """``zeta(T_zeta) = sum_n q_n^X / sum_n q_n^IN``, the paper's eqs. (2)-(3).

    ``est``, ``inp`` and ``gt`` are ``(N, 3)`` poses of the method X, the input (dead reckoning)
    and the ground truth at the same instants; ``interval_steps`` is ``L`` (see
    :func:`interval_steps`). No alignment is needed: pose changes do not depend on the frame.

    The paper's eq. (2) writes ``sum_n q_n^PF / q_n^IN`` and is ambiguous about where the sum
    goes. Read as a sum of per-sample ratios it grows with ``N - L`` (it would be about
    ``N - L``, not 1, for a method no better than its input) and a single ``q_n^IN`` near 0
    dominates it; the paper's own reading of zeta ("a fraction of that due to the odometry",
    unity meaning no improvement) needs a ratio of sums, which is what this computes.

    Returns NaN if ``L >= N`` (no pair of poses ``L`` steps apart; logged) or if both sums are
    0, and ``inf`` if only the input's sum is 0.
    """
    q_x = pose_change_errors(est, gt, interval_steps)
    q_in = pose_change_errors(inp, gt, interval_steps)
    if len(q_x) == 0:
        logger.warning(
            "zeta: L = %d steps is not shorter than the %d poses; zeta is undefined (NaN)",
            interval_steps,
            len(_poses(est, "est")),
        )
        return math.nan
    return float(_ratio(np.sum(q_x), np.sum(q_in)))


def zeta_key(interval_s: float) -> str:
    """The metrics key for zeta at ``T_zeta = interval_s``: ``zeta_1800s`` for 1800 s."""
    s = float(interval_s)
    return f"zeta_{int(s)}s" if s.is_integer() else f"zeta_{s:g}s"


# ---------------------------------------------------------------- Kümmerle's relations
def relation_residuals(
    t, poses, relations, max_dt: float = RELATIONS_MAX_DT
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-relation errors of an estimated trajectory (Kümmerle et al. 2009).

    ``t (N,)`` and ``poses (N, 3)`` are the estimate; ``relations`` is a
    :class:`tslam.logs.relations.Relations` (``t1, t2 (M,)``, ``delta (M, 3)``). As in the
    reference tool (Freiburg's ``metricEvaluator``), each of a relation's timestamps is paired
    with the estimated pose nearest in time (:func:`match_times`); a relation with either
    timestamp farther than ``max_dt`` seconds from every pose is skipped. For the others,
    ``delta_ij = P_j (-) P_i`` is compared with the reference ``delta*_ij`` component-wise:
    translational error ``|(dx, dy)|`` (metres) and rotational error ``|wrap(dyaw)|`` (radians),
    where ``(dx, dy, dyaw) = delta_ij - delta*_ij``.

    Returns ``(used (K,) indices of the relations scored, trans (K,), rot (K,))``.
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    poses = _poses(poses, "poses")
    _same_length(t=t, poses=poses)
    i = match_times(relations.t1, t, max_dt)
    j = match_times(relations.t2, t, max_dt)
    used = np.flatnonzero((i >= 0) & (j >= 0))
    delta = ominus(poses[j[used]], poses[i[used]])
    diff = delta - relations.delta[used]
    return used, np.hypot(diff[:, 0], diff[:, 1]), np.abs(wrap_angle(diff[:, 2]))


def relation_errors(t, poses, relations, max_dt: float = RELATIONS_MAX_DT) -> dict:
    """Kümmerle's relation metrics of an estimated trajectory, as a flat JSON-able dict.

    Per relation (:func:`relation_residuals`) the translational and rotational errors, absolute
    and squared; over the relations their mean, sample standard deviation (``ddof = 1``, as
    docs/definitions.md section 7 defines and Cartographer's re-implementation of the tool
    computes), min and max. On the Intel log's dead reckoning (FLASER odometry poses) tslam
    measures 7.37 +- 14.35 m (this code's own figure, kept as a regression check, not a
    published one). Keys: ``relations_n`` (relations scored), ``relations_skipped`` (no pose
    within ``max_dt``),
    ``relations_{trans,rot}_abs_{mean,std,min,max}_{m,rad}`` and
    ``relations_{trans,rot}_sq_{mean,std}_{m2,rad2}``. Statistics are NaN where undefined (no
    relation scored, or a std of fewer than 2).
    """
    used, trans, rot = relation_residuals(t, poses, relations, max_dt)
    out = {"relations_n": int(len(used)), "relations_skipped": int(len(relations) - len(used))}
    if len(used) == 0:
        logger.warning("relation_errors: no relation has estimated poses within %g s", max_dt)
    for part, values, unit in (("trans", trans, "m"), ("rot", rot, "rad")):
        mean, std, lo, hi = _summary(values)
        out[f"relations_{part}_abs_mean_{unit}"] = mean
        out[f"relations_{part}_abs_std_{unit}"] = std
        out[f"relations_{part}_abs_min_{unit}"] = lo
        out[f"relations_{part}_abs_max_{unit}"] = hi
        mean, std, _, _ = _summary(values * values)
        out[f"relations_{part}_sq_mean_{unit}2"] = mean
        out[f"relations_{part}_sq_std_{unit}2"] = std
    return out


# ---------------------------------------------------------------- putting it together
def error_series(
    t_est, est, reference, odometry=None, max_dt: float = SYNC_MAX_DT
) -> dict[str, np.ndarray]:
    """The per-sample series behind E, Omega and zeta, for figures.

    ``t_est (N,)``, ``est (N, 3)``; ``reference`` and ``odometry`` are ``(t, poses)`` tuples
    (ground truth and input). Each estimated pose is paired with the reference pose (and input
    pose) nearest in time within ``max_dt`` seconds; estimated poses without both are dropped.
    Returns arrays over the ``K`` kept poses, in the estimate's order:

    - ``index (K,)`` into the estimate, ``t (K,)``, ``est``, ``gt`` (and ``inp``) ``(K, 3)``;
    - ``e_m (K,)`` and ``H (3,)`` from :func:`absolute_errors`, ``est_aligned (K, 3)``;
    - with ``odometry``: ``e_in_m``, ``H_in``, ``inp_aligned`` likewise, and ``omega_n (K,)``.

    Raises :class:`TslamError` if no estimated pose has a reference pose within ``max_dt``.
    """
    t_est = np.asarray(t_est, dtype=float).reshape(-1)
    est = _poses(est, "est")
    _same_length(t_est=t_est, est=est)
    t_gt, gt = np.asarray(reference[0], dtype=float).reshape(-1), _poses(reference[1], "reference")
    _same_length(t_reference=t_gt, reference=gt)
    k_gt = match_times(t_est, t_gt, max_dt)
    keep = k_gt >= 0
    if odometry is not None:
        t_in = np.asarray(odometry[0], dtype=float).reshape(-1)
        inp = _poses(odometry[1], "odometry")
        _same_length(t_odometry=t_in, odometry=inp)
        k_in = match_times(t_est, t_in, max_dt)
        keep &= k_in >= 0
    index = np.flatnonzero(keep)
    if len(index) == 0:
        raise TslamError(f"no estimated pose has a reference pose within {max_dt} s")
    if len(index) < len(t_est):
        logger.info("error_series: %d of %d estimated poses matched", len(index), len(t_est))
    out = {"index": index, "t": t_est[index], "est": est[index], "gt": gt[k_gt[index]]}
    out["e_m"], out["H"] = absolute_errors(out["est"], out["gt"])
    out["est_aligned"] = apply_alignment(out["H"], out["est"])
    if odometry is not None:
        out["inp"] = inp[k_in[index]]
        out["e_in_m"], out["H_in"] = absolute_errors(out["inp"], out["gt"])
        out["inp_aligned"] = apply_alignment(out["H_in"], out["inp"])
        out["omega_n"] = omega_n(out["e_m"], out["e_in_m"])
    return out


#: chi-square(3) at 0.999: a pose error beyond it lies outside the estimate's own 99.9 % region
NEES_999 = 16.2662361962381


def nees(est, cov, gt) -> np.ndarray:
    """Per step ``d^T C^-1 d`` ``(N,)``: ``d`` the truth ``gt (N, 3)`` minus the estimate
    ``est (N, 3)`` with the heading wrapped, ``C`` the estimator's covariance ``cov (N, 3, 3)``
    of (x, y, theta), all in one frame (no alignment); NaN where ``C`` is not positive definite
    or an input is not finite."""
    est, gt = _poses(est, "est"), _poses(gt, "gt")
    cov = np.asarray(cov, dtype=float)
    if cov.shape != (len(est), 3, 3):
        raise TslamError(f"nees: cov has shape {cov.shape}, want ({len(est)}, 3, 3)")
    _same_length(est=est, gt=gt)
    d = np.c_[gt[:, :2] - est[:, :2], wrap_angle(gt[:, 2] - est[:, 2])]
    ok = np.all(np.isfinite(cov), axis=(1, 2)) & np.all(np.isfinite(d), axis=1)
    ok[ok] = np.all(np.linalg.eigvalsh(cov[ok]) > 0, axis=1)
    out = np.full(len(est), np.nan)
    out[ok] = np.einsum("ni,ni->n", d[ok], np.linalg.solve(cov[ok], d[ok][..., None])[..., 0])
    return out


def consistency(est, cov, gt) -> dict:
    """How well an estimator's stated uncertainty covers its error (NEES, :func:`nees`;
    Bar-Shalom, Li and Kirubarajan, "Estimation with Applications to Tracking and Navigation",
    5.4.2). For a consistent Gaussian estimator the NEES is chi-square with 3 degrees of
    freedom (mean 3). For localisation and for runs that start at the true pose. Steps whose
    covariance is not positive definite are left out. Keys: ``nees_median``, ``nees_mean``,
    ``nees_outside_999`` (the fraction of steps beyond chi-square(3) at 0.999,
    :data:`NEES_999`; 0.001 if consistent), ``nees_steps``.
    """
    values = nees(est, cov, gt)
    values = values[np.isfinite(values)]
    if not len(values):
        return {"nees_median": math.nan, "nees_mean": math.nan, "nees_outside_999": math.nan,
                "nees_steps": 0}  # fmt: skip
    return {
        "nees_median": float(np.median(values)),
        "nees_mean": float(np.mean(values)),
        "nees_outside_999": float(np.mean(values > NEES_999)),
        "nees_steps": int(len(values)),
    }


def evaluate(
    t_est,
    est,
    reference=None,
    odometry=None,
    relations=None,
    zeta_interval_s: float = 1800.0,
    max_dt: float = SYNC_MAX_DT,
    relations_max_dt: float = RELATIONS_MAX_DT,
    zeta_curve_s: tuple[float, ...] = (),
) -> dict:
    """All metrics of an estimate that its inputs allow, as one flat JSON-able dict.

    ``t_est (N,)`` seconds and ``est (N, 3)`` the estimate; ``reference`` (ground truth) and
    ``odometry`` (the input, dead reckoning) are ``(t, poses)`` tuples, associated with the
    estimate by nearest time within ``max_dt`` seconds (for tslam's runs the times are
    identical); ``relations`` a :class:`tslam.logs.relations.Relations`. Keys:

    - with ``reference``: ``E_m`` (eq. 5), ``n_matched`` (estimated poses with a reference),
      ``error_max_m`` (the largest unaligned position error: :func:`tracking_failure`);
    - with ``reference`` and ``odometry``: also ``E_in_m``, ``omega`` (Omega, eq. 7),
      ``omega_last`` (omega_n at the last matched pose, eq. 6) and ``zeta_<T>s`` (eq. 2 at
      ``T_zeta = zeta_interval_s``, e.g. ``zeta_1800s``; NaN if the run is shorter than
      ``T_zeta``) with ``zeta_interval_steps`` (its ``L``); and ``zeta_<T>s`` for every ``T``
      in ``zeta_curve_s`` (the paper's Fig. 2, zeta against T), left out where the run is
      shorter than ``T``;
    - with ``relations``: the keys of :func:`relation_errors`.

    Values are plain floats and ints; NaN only where a value is undefined.
    """
    t_est = np.asarray(t_est, dtype=float).reshape(-1)
    est = _poses(est, "est")
    _same_length(t_est=t_est, est=est)
    out: dict = {}
    if reference is not None:
        s = error_series(t_est, est, reference, odometry, max_dt)
        out["n_matched"] = int(len(s["index"]))
        out["E_m"] = median_error(s["e_m"])
        out["error_max_m"] = largest_raw_error(s["est"], s["gt"])
        if odometry is not None:
            out["E_in_m"] = median_error(s["e_in_m"])
            out["omega"] = big_omega(out["E_m"], out["E_in_m"])
            out["omega_last"] = float(s["omega_n"][-1])
            if len(s["t"]) >= 2 and s["t"][-1] > s["t"][0]:
                steps = interval_steps(s["t"], zeta_interval_s)
                out[zeta_key(zeta_interval_s)] = zeta(s["est"], s["inp"], s["gt"], steps)
                out["zeta_interval_steps"] = int(steps)
                for interval in zeta_curve_s:
                    steps = interval_steps(s["t"], interval)
                    if steps < len(s["t"]) and zeta_key(interval) not in out:
                        out[zeta_key(interval)] = zeta(s["est"], s["inp"], s["gt"], steps)
            else:
                out[zeta_key(zeta_interval_s)] = math.nan
    elif odometry is not None:
        logger.info("evaluate: odometry given without a reference; Omega and zeta need both")
    if relations is not None:
        out.update(relation_errors(t_est, est, relations, relations_max_dt))
    return out
