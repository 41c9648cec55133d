"""The odometry model of the paper (section II-E) and the noise-level mix of its eq. (1).

Increments are motions from step n-1 to step n in the frame of step n-1, ``(N, 3)`` arrays with
a zero first row. Channels are ours (x forward, y left, theta), which are the paper's
(v, u, phi): the paper's "9 %, 7 % and 4 %" on (u, v, phi) are 7 % on x, 9 % on y and 4 % on theta
here.

Model: ``dPsi_GT = G dPsi_OD' + Gamma`` with ``G = diag(gain)`` and ``Gamma ~ N(0, diag(sigma^2))``
per channel; corrected odometry ``dPsi_OD = G dPsi_OD'``; input at noise level ``lambda``:
``dPsi_IN = lambda dPsi_OD + (1 - lambda) dPsi_GT`` with noise statistic ``lambda sigma``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from tslam import geometry
from tslam.errors import TslamError


@dataclass(frozen=True)
class OdometryModel:
    """Per-channel gains and noise of an odometry source (x, y, theta)."""

    gain: np.ndarray  # (3,) dimensionless
    sigma: np.ndarray  # (3,) m, m, rad per step
    relative_sigma: np.ndarray  # (3,) sigma / RMS of the true increments on that channel
    n: int = 0  # increments the fit used

    def corrected(self, odom_raw) -> np.ndarray:
        """``dPsi_OD = G dPsi_OD'``, ``(N, 3)``."""
        return np.asarray(odom_raw, dtype=float) * self.gain

    def to_dict(self) -> dict:
        return {
            k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in asdict(self).items()
        }

    @classmethod
    def identity(cls, sigma=(0.0, 0.0, 0.0)) -> OdometryModel:
        return cls(np.ones(3), np.asarray(sigma, dtype=float), np.full(3, np.nan), 0)


def increments(poses) -> np.ndarray:
    """Increments ``(N, 3)`` between consecutive poses ``(N, 3)``; the first row is zero."""
    poses = np.asarray(poses, dtype=float)
    inc = np.zeros_like(poses)
    inc[1:] = geometry.ominus(poses[1:], poses[:-1])
    return inc


def fit_odometry_model(odom_raw, dpsi_gt) -> OdometryModel:
    """Least-squares fit of ``dPsi_GT = G dPsi_OD' + Gamma`` per channel (no intercept).

    ``gain_c = sum(gt_c od_c) / sum(od_c^2)``; ``sigma_c`` is the sample standard deviation of
    the residuals ``gt_c - gain_c od_c``; the first (zero) row is left out.
    """
    od = np.asarray(odom_raw, dtype=float)[1:]
    gt = np.asarray(dpsi_gt, dtype=float)[1:]
    if od.shape != gt.shape or od.ndim != 2 or od.shape[1] != 3:
        raise TslamError(f"fit_odometry_model: shapes {od.shape} and {gt.shape} must be (N, 3)")
    if len(od) < 3:
        raise TslamError("fit_odometry_model: need at least 3 increments")
    denom = np.sum(od * od, axis=0)
    if np.any(denom == 0):
        raise TslamError("fit_odometry_model: a channel of the odometry is always zero")
    gain = np.sum(gt * od, axis=0) / denom
    resid = gt - gain * od
    sigma = resid.std(axis=0, ddof=1)
    rms = np.sqrt(np.mean(gt * gt, axis=0))
    return OdometryModel(gain, sigma, np.where(rms > 0, sigma / rms, np.nan), len(od))


def mix_input(odom_corrected, dpsi_gt, noise_level: float) -> np.ndarray:
    """The paper's eq. (1): ``lambda dPsi_OD + (1 - lambda) dPsi_GT``."""
    if not 0.0 <= noise_level <= 1.0:
        raise TslamError(f"noise_level must be in [0, 1], got {noise_level}")
    return noise_level * np.asarray(odom_corrected, float) + (1.0 - noise_level) * np.asarray(
        dpsi_gt, float
    )


def dead_reckoning(initial_pose, increments_) -> np.ndarray:
    """Poses ``(N, 3)`` from an initial pose and increments with a zero first row."""
    return geometry.integrate(initial_pose, increments_)


def propagate_covariance(pose, increment, cov, sigma) -> np.ndarray:
    """First-order covariance ``(3, 3)`` of ``pose (+) (increment + noise)`` in the world frame
    (x, y, theta), from ``cov`` of ``pose`` and independent noise of standard deviations
    ``sigma`` ``(3,)`` on the increment's channels (its own frame, as the odometry model has
    them): ``F cov F^T + G diag(sigma^2) G^T`` with ``F`` the Jacobian in the pose (the
    heading swings the increment's translation) and ``G`` the increment's rotation."""
    pose = np.asarray(pose, dtype=float)
    g = np.eye(3)
    g[:2, :2] = geometry.rotation_matrix(pose[2])
    dx, dy = g[:2, :2] @ np.asarray(increment, dtype=float)[:2]
    f = np.array([[1.0, 0.0, -dy], [0.0, 1.0, dx], [0.0, 0.0, 1.0]])
    out = f @ np.asarray(cov, dtype=float) @ f.T + (g * np.asarray(sigma, float) ** 2) @ g.T
    return 0.5 * (out + out.T)
