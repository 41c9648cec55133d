"""Absolute and relative pose errors of planar trajectories (APE, RPE), an evo peer in SE(2).

Pure functions over numpy arrays: poses are ``(N, 3)`` ``(x, y, theta)`` in metres and radians,
the reference and the estimate already associated pose by pose (:func:`associate` pairs them by
nearest time, as evo's ``sync`` does).

- Alignment (:func:`align`): the estimate onto the reference by a rotation about +z and a
  translation (``se2``), with a scale too (``sim2``), or none. The rotation is an angle, so it
  never reflects: evo's 3-D Umeyama fit may turn a planar trajectory over (a rotation by pi
  about an axis in the plane), which scores a mirror-image failure as a small error.
- :func:`ape`: per pose, the position error (``translation``, m) or the heading error
  (``rotation``, rad) after the alignment.
- :func:`rpe`: per pair ``(i, j)``, the error of the estimate's relative pose ``P_i^-1 P_j``
  against the reference's ``Q_i^-1 Q_j``: the norm of its translation (m) or its angle (rad).
  Pairs are ``delta`` apart by frames or by travelled distance (metres), consecutive or every
  start (``all_pairs``), chosen as evo chooses them (:func:`pairs_by_frames`,
  :func:`pairs_by_distance`).
- :func:`statistics`: evo's names: ``rmse, mean, median, std, min, max, sse`` (``std`` the
  population standard deviation).

With evo's alignment a rotation about +z, these agree with evo to rounding
(``tests/test_pose_errors.py``); ``benchmarks/bench_pose_errors.py`` times both.
"""

from __future__ import annotations

import math

import numpy as np

from tslam.errors import TslamError

ALIGNMENTS = ("se2", "sim2", "none")
RELATIONS = ("translation", "rotation")
DELTA_UNITS = ("frames", "m")


def _poses(p, name: str) -> np.ndarray:
    p = np.asarray(p, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise TslamError(f"{name}: expected (N, 3) poses, got shape {p.shape}")
    return p


def _pair(ref, est) -> tuple[np.ndarray, np.ndarray]:
    ref, est = _poses(ref, "reference"), _poses(est, "estimate")
    if len(ref) != len(est):
        raise TslamError(f"{len(ref)} reference poses for {len(est)} estimated ones")
    if len(ref) == 0:
        raise TslamError("no poses to compare")
    return ref, est


def wrap(angle):
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def alignment(ref_xy, est_xy, with_scale: bool = False) -> tuple[float, np.ndarray, float]:
    """``(theta, t, s)`` minimising ``sum |ref - (s R(theta) est + t)|^2`` (Umeyama's least
    squares in 2-D, with the rotation an angle so that it cannot reflect); ``s = 1`` unless
    ``with_scale``."""
    ref_xy, est_xy = np.asarray(ref_xy, float), np.asarray(est_xy, float)
    mu_r, mu_e = ref_xy.mean(axis=0), est_xy.mean(axis=0)
    r, e = ref_xy - mu_r, est_xy - mu_e
    # the angle of sum(conj(e) * r) as complex numbers: the best rotation of e onto r
    cross = float(np.sum(e[:, 0] * r[:, 1] - e[:, 1] * r[:, 0]))
    dot = float(np.sum(e[:, 0] * r[:, 0] + e[:, 1] * r[:, 1]))
    theta = math.atan2(cross, dot)
    scale = 1.0
    if with_scale:
        spread = float(np.sum(e * e))
        if spread == 0:
            raise TslamError("sim2 alignment: the estimate does not move")
        scale = math.hypot(cross, dot) / spread
    c, s = math.cos(theta), math.sin(theta)
    t = mu_r - scale * np.array([c * mu_e[0] - s * mu_e[1], s * mu_e[0] + c * mu_e[1]])
    return theta, t, scale


def align(ref, est, how: str = "se2") -> np.ndarray:
    """The estimate's poses moved onto the reference (``se2``, ``sim2`` or ``none``)."""
    if how not in ALIGNMENTS:
        raise TslamError(f"alignment {how!r}: use one of {', '.join(ALIGNMENTS)}")
    ref, est = _pair(ref, est)
    if how == "none":
        return est.copy()
    theta, t, scale = alignment(ref[:, :2], est[:, :2], with_scale=how == "sim2")
    c, s = math.cos(theta), math.sin(theta)
    out = np.empty_like(est)
    out[:, 0] = scale * (c * est[:, 0] - s * est[:, 1]) + t[0]
    out[:, 1] = scale * (s * est[:, 0] + c * est[:, 1]) + t[1]
    out[:, 2] = wrap(est[:, 2] + theta)
    return out


def ape(ref, est, alignment: str = "se2", relation: str = "translation") -> np.ndarray:
    """Per pose: the position error (m) or the absolute heading error (rad) after alignment."""
    if relation not in RELATIONS:
        raise TslamError(f"relation {relation!r}: use one of {', '.join(RELATIONS)}")
    ref, est = _pair(ref, est)
    moved = align(ref, est, alignment)
    if relation == "translation":
        d = moved[:, :2] - ref[:, :2]
        return np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
    return np.abs(wrap(moved[:, 2] - ref[:, 2]))


def pairs_by_frames(n: int, delta: int, all_pairs: bool = False) -> np.ndarray:
    """``(K, 2)`` index pairs ``delta`` frames apart: from every start (``all_pairs``) or from
    0, delta, 2 delta, ... (consecutive)."""
    if delta < 1:
        raise TslamError(f"delta must be at least 1 frame, got {delta}")
    starts = np.arange(0, n - delta) if all_pairs else np.arange(0, n, delta)[:-1]
    starts = starts[starts + delta < n]
    return np.stack([starts, starts + delta], axis=1).astype(int)


def path_lengths(xy) -> np.ndarray:
    """``(N,)`` the distance travelled from the first position to each (0 first)."""
    d = np.diff(np.asarray(xy, float)[:, :2], axis=0)
    return np.concatenate(([0.0], np.cumsum(np.sqrt(np.add.reduce(d * d, axis=1)))))


def pairs_by_distance(
    xy, delta_m: float, rel_tol: float = 0.1, all_pairs: bool = False
) -> np.ndarray:
    """``(K, 2)`` index pairs about ``delta_m`` metres of travel apart, as evo picks them.

    ``all_pairs``: for every start ``i``, the ``j > i`` whose travel from ``i`` is nearest to
    ``delta_m`` (the first such ``j`` on a tie), kept when it is within ``rel_tol * delta_m``.
    Otherwise consecutive: each pair ends where the travel since the last end first reaches
    ``delta_m``, and the next starts there.
    """
    if not delta_m > 0:
        raise TslamError(f"delta must be a positive distance, got {delta_m}")
    xy = np.asarray(xy, float)[:, :2]
    n = len(xy)
    if n < 2:
        return np.empty((0, 2), int)
    if not all_pairs:
        d = np.diff(xy, axis=0)
        steps = np.sqrt(np.add.reduce(d * d, axis=1)).tolist()
        ends, travelled = [0], 0.0
        for i, step in enumerate(steps, start=1):
            travelled += step
            if travelled >= delta_m:
                ends.append(i)
                travelled = 0.0
        return np.array(list(zip(ends, ends[1:], strict=False)), dtype=int).reshape(-1, 2)
    length = path_lengths(xy)
    starts = np.arange(n - 1)
    # where the travel from i first reaches delta: the nearest j is there or just before it
    k = np.searchsorted(length, length[starts] + delta_m, side="left")
    best_j = np.full(len(starts), -1)
    best_err = np.full(len(starts), np.inf)
    for offset in (-2, -1, 0, 1):
        j = np.clip(k + offset, starts + 1, n - 1)
        # a run of equal lengths (the robot standing still) is entered at its first index
        j = np.maximum(np.searchsorted(length, length[j], side="left"), starts + 1)
        err = np.abs((length[j] - length[starts]) - delta_m)
        better = (err < best_err) | ((err == best_err) & (j < best_j))
        best_j = np.where(better, j, best_j)
        best_err = np.where(better, err, best_err)
    keep = best_err <= delta_m * rel_tol
    return np.stack([starts[keep], best_j[keep]], axis=1).astype(int)


def relative_poses(poses, pairs) -> np.ndarray:
    """``(K, 3)``: ``P_i^-1 P_j`` for each pair ``(i, j)``."""
    poses = np.asarray(poses, float)
    i, j = pairs[:, 0], pairs[:, 1]
    c, s = np.cos(poses[i, 2]), np.sin(poses[i, 2])
    dx, dy = poses[j, 0] - poses[i, 0], poses[j, 1] - poses[i, 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap(poses[j, 2] - poses[i, 2])], axis=1)


def rpe(
    ref,
    est,
    delta: float = 1,
    unit: str = "frames",
    all_pairs: bool = False,
    relation: str = "translation",
    rel_tol: float = 0.1,
    pairs_from_reference: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """``(errors (K,), pairs (K, 2))``: per pair, the translation norm (m) or the angle (rad) of
    ``(Q_i^-1 Q_j)^-1 (P_i^-1 P_j)``. Pairs by ``unit`` (``frames`` or ``m`` of travel along
    the estimate, or along the reference with ``pairs_from_reference``)."""
    if relation not in RELATIONS:
        raise TslamError(f"relation {relation!r}: use one of {', '.join(RELATIONS)}")
    if unit not in DELTA_UNITS:
        raise TslamError(f"delta unit {unit!r}: use one of {', '.join(DELTA_UNITS)}")
    ref, est = _pair(ref, est)
    if unit == "frames":
        if float(delta) != int(delta):
            raise TslamError(f"a delta in frames is a whole number, got {delta}")
        pairs = pairs_by_frames(len(ref), int(delta), all_pairs)
    else:
        along = ref if pairs_from_reference else est
        pairs = pairs_by_distance(along, float(delta), rel_tol, all_pairs)
    if not len(pairs):
        raise TslamError(f"no pairs {delta} {unit} apart in {len(ref)} poses")
    q, p = relative_poses(ref, pairs), relative_poses(est, pairs)
    if relation == "rotation":
        return np.abs(wrap(p[:, 2] - q[:, 2])), pairs
    d = p[:, :2] - q[:, :2]  # the error's translation is R_q^T d: the same norm
    return np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]), pairs


def statistics(errors) -> dict:
    """evo's statistics of an error array: rmse, mean, median, std, min, max, sse."""
    e = np.asarray(errors, dtype=float)
    if e.size == 0:
        raise TslamError("no errors to summarise")
    squared = e * e
    return {
        "rmse": math.sqrt(float(np.mean(squared))),
        "mean": float(np.mean(e)),
        "median": float(np.median(e)),
        "std": float(np.std(e)),
        "min": float(np.min(e)),
        "max": float(np.max(e)),
        "sse": float(np.sum(squared)),
    }


def associate(t_ref, ref, t_est, est, max_dt: float = 0.01):
    """``(ref, est, t)``: the reference and estimated poses paired by nearest time within
    ``max_dt`` seconds, and the estimate's times of the pairs."""
    from tslam.metrics import match_times

    t_ref = np.asarray(t_ref, float).reshape(-1)
    t_est = np.asarray(t_est, float).reshape(-1)
    ref, est = _poses(ref, "reference"), _poses(est, "estimate")
    k = match_times(t_est, t_ref, max_dt)
    keep = k >= 0
    if not keep.any():
        raise TslamError(f"no estimated pose has a reference pose within {max_dt} s")
    return ref[k[keep]], est[keep], t_est[keep]
