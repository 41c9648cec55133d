"""SE(2) maths, vectorised over arrays of poses.

A pose is ``(x, y, theta)``: metres, metres, radians, world frame, ``theta`` counter-clockwise
from +x and wrapped to [-pi, pi). This is the ``gtsam.Pose2`` convention. Every function takes
arrays of shape ``(..., 3)`` and broadcasts over the leading axes.

Operators (Lu & Milios 1997):

- ``compose(a, d)`` is ``a (+) d``: the motion ``d``, given in the frame of ``a``, applied to ``a``.
- ``ominus(b, a)`` is ``b (-) a``: the pose of ``b`` in the frame of ``a``, so that
  ``compose(a, ominus(b, a)) == b``.
- ``between(a, b)`` is the same quantity with gtsam's argument order (``a.between(b)``).
"""

from __future__ import annotations

import numpy as np

from tslam.errors import TslamError

__all__ = [
    "align_2d",
    "apply_alignment",
    "between",
    "compose",
    "from_gtsam",
    "from_tum",
    "integrate",
    "inverse",
    "ominus",
    "rotation_matrix",
    "to_gtsam",
    "to_tum",
    "transform_points",
    "wrap_angle",
]


def wrap_angle(angle):
    """Wrap angles (radians, any shape) to [-pi, pi)."""
    return (np.asarray(angle, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def _poses(p) -> np.ndarray:
    p = np.asarray(p, dtype=float)
    if p.shape[-1:] != (3,):
        raise TslamError(f"expected poses of shape (..., 3), got {p.shape}")
    return p


def _last_axis(parts) -> np.ndarray:
    """``np.stack(parts, -1)``, without its overhead for scalars (the hot single-pose case)."""
    if np.ndim(parts[0]) == 0:
        return np.array(parts, dtype=float)
    return np.stack(parts, -1)


def rotation_matrix(theta) -> np.ndarray:
    """Rotation matrices of shape ``(..., 2, 2)`` for angles of shape ``(...)``."""
    c, s = np.cos(theta), np.sin(theta)
    if np.ndim(c) == 0:
        return np.array([[c, -s], [s, c]], dtype=float)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def compose(a, d) -> np.ndarray:
    """``a (+) d``: apply the motion ``d`` (in the frame of ``a``) to ``a``. Shapes ``(..., 3)``."""
    a, d = _poses(a), _poses(d)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * d[..., 0] - s * d[..., 1]
    y = a[..., 1] + s * d[..., 0] + c * d[..., 1]
    return _last_axis([x, y, wrap_angle(a[..., 2] + d[..., 2])])


def inverse(a) -> np.ndarray:
    """The inverse pose: ``compose(a, inverse(a)) == 0``."""
    a = _poses(a)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = -c * a[..., 0] - s * a[..., 1]
    y = s * a[..., 0] - c * a[..., 1]
    return _last_axis([x, y, wrap_angle(-a[..., 2])])


def ominus(b, a) -> np.ndarray:
    """``b (-) a``: the pose of ``b`` expressed in the frame of ``a``."""
    a, b = _poses(a), _poses(b)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    return _last_axis([c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[..., 2] - a[..., 2])])


def between(a, b) -> np.ndarray:
    """The pose of ``b`` in the frame of ``a`` (gtsam's ``a.between(b)``)."""
    return ominus(b, a)


def transform_points(pose, points) -> np.ndarray:
    """Map points ``(..., 2)`` given in the frame of ``pose`` (shape ``(3,)``) to the world."""
    pose = _poses(pose)
    points = np.asarray(points, dtype=float)
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    x = pose[..., 0] + c * points[..., 0] - s * points[..., 1]
    y = pose[..., 1] + s * points[..., 0] + c * points[..., 1]
    return _last_axis([x, y])


def integrate(initial, increments) -> np.ndarray:
    """Dead reckoning: poses ``P[0] = initial``, ``P[n] = P[n-1] (+) increments[n]``.

    ``increments`` has shape ``(N, 3)``; its first row is applied to ``initial`` too, so pass a
    zero first row when ``increments[n]`` is the motion from ``n-1`` to ``n`` and ``initial`` is
    pose 0. Returns ``(N, 3)``. Exact (no small-angle approximation), vectorised by cumulative sums.
    """
    initial = _poses(initial).reshape(3)
    inc = _poses(increments).reshape(-1, 3)
    heading = initial[2] + np.cumsum(inc[:, 2])
    heading_before = np.concatenate([[initial[2]], heading[:-1]])
    c, s = np.cos(heading_before), np.sin(heading_before)
    x = initial[0] + np.cumsum(c * inc[:, 0] - s * inc[:, 1])
    y = initial[1] + np.cumsum(s * inc[:, 0] + c * inc[:, 1])
    return np.stack([x, y, wrap_angle(heading)], -1)


def align_2d(source_xy, target_xy, weights=None) -> np.ndarray:
    """The rigid 2-D transform ``H`` minimising ``sum_n w_n |H(source_n) - target_n|^2``.

    Rotation and translation only: no scale, and never a reflection (in 2-D the optimal proper
    rotation has the closed form ``atan2(sum cross, sum dot)`` of the centred point sets).
    ``source_xy`` and ``target_xy`` have shape ``(N, 2)``; returns ``H`` as a pose ``(3,)`` to be
    used with :func:`apply_alignment`.
    """
    src = np.asarray(source_xy, dtype=float).reshape(-1, 2)
    dst = np.asarray(target_xy, dtype=float).reshape(-1, 2)
    if src.shape != dst.shape:
        raise TslamError(f"align_2d: shapes differ, {src.shape} and {dst.shape}")
    if len(src) == 0:
        raise TslamError("align_2d: no points to align")
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=float).reshape(-1)
    w = w / w.sum()
    mu_s, mu_d = w @ src, w @ dst
    a, b = src - mu_s, dst - mu_d
    dot = np.sum(w * (a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]))
    cross = np.sum(w * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))
    theta = np.arctan2(cross, dot) if (dot != 0 or cross != 0) else 0.0
    t = mu_d - rotation_matrix(theta) @ mu_s
    return np.array([t[0], t[1], wrap_angle(theta)])


def apply_alignment(h, poses) -> np.ndarray:
    """Apply the rigid transform ``h`` (a pose, from :func:`align_2d`) to poses ``(..., 3)``."""
    return compose(h, poses)


def to_gtsam(pose):
    """One pose ``(3,)`` to ``gtsam.Pose2``, or an ``(N, 3)`` array to a list of them."""
    import gtsam

    p = _poses(pose)
    if p.ndim == 1:
        return gtsam.Pose2(float(p[0]), float(p[1]), float(p[2]))
    return [gtsam.Pose2(float(x), float(y), float(t)) for x, y, t in p.reshape(-1, 3)]


def from_gtsam(pose) -> np.ndarray:
    """``gtsam.Pose2`` (or an iterable of them) to an array ``(3,)`` (or ``(N, 3)``)."""
    if hasattr(pose, "theta"):
        return np.array([pose.x(), pose.y(), pose.theta()])
    return np.array([[p.x(), p.y(), p.theta()] for p in pose]).reshape(-1, 3)


def to_tum(t, poses) -> np.ndarray:
    """Timestamps ``(N,)`` and poses ``(N, 3)`` to TUM rows ``t x y z qx qy qz qw`` ``(N, 8)``.

    The yaw becomes the unit quaternion about +z: ``(0, 0, sin(theta/2), cos(theta/2))``.
    """
    poses = _poses(poses).reshape(-1, 3)
    t = np.asarray(t, dtype=float).reshape(-1)
    if len(t) != len(poses):
        raise TslamError(f"to_tum: {len(t)} timestamps for {len(poses)} poses")
    half = poses[:, 2] / 2.0
    zeros = np.zeros(len(t))
    return np.stack(
        [t, poses[:, 0], poses[:, 1], zeros, zeros, zeros, np.sin(half), np.cos(half)], -1
    )


def from_tum(rows) -> tuple[np.ndarray, np.ndarray]:
    """TUM rows ``(N, 8)`` to ``(t, poses)``; the yaw is that of the quaternion (roll and pitch,
    if any, are dropped, and z is ignored)."""
    rows = np.asarray(rows, dtype=float).reshape(-1, 8)
    qx, qy, qz, qw = rows[:, 4], rows[:, 5], rows[:, 6], rows[:, 7]
    yaw = np.arctan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return rows[:, 0].copy(), np.stack([rows[:, 1], rows[:, 2], wrap_angle(yaw)], -1)
