"""Sequential scan-to-submap matching: each step's odometry increment refined by its scan.

A rolling local submap holds the points of the last ``submap_keyframes`` keyframes (a scan
becomes a keyframe once the robot has moved ``keyframe_distance_m`` or turned
``keyframe_angle_rad`` since the last one), placed in the world frame with the poses this
matcher estimated, each with its surface normal (from its neighbours along the scan). A new
scan, placed with ``previous pose (+) odometry``, is matched to the submap by point-to-line ICP
(Censi 2008's metric, Gauss-Newton): correspondences are nearest submap points within a gate
that shrinks from ``max_correspondence_m`` to ``min_correspondence_m`` over the iterations;
residuals are Huber-weighted; the odometry guess enters as a prior of standard deviation
``prior_scale * step.odometry_sigma``, which keeps degenerate directions (a long corridor) on the
odometry. The refined increment is ``pose (-) previous pose``. With fewer than ``min_pairs``
correspondences (an empty scan, a new place) the odometry increment stands.

:class:`ScanOdometry` is what a back-end uses: ``refine(step)`` returns the step with its
``odometry`` replaced by the refined increment and its ``odometry_sigma`` by ``sigma_m`` /
``sigma_rad`` (the step's own sigma where the match failed). The scan is the ``points`` of the
step's :class:`~tslam.sensors.laser.LaserScan` (robot frame, in beam order) where it has one,
else the step's contacts. It keeps its own pose chain, so it is the same for every back-end.
"""

from __future__ import annotations

import dataclasses
import logging
from collections import deque

import numba
import numpy as np
import pydantic

from tslam import geometry
from tslam.backends.base import Step
from tslam.matching.icp import IcpResult, Submap, gate_schedule, icp_to_submap
from tslam.sensors.laser import LaserScan

log = logging.getLogger(__name__)

__all__ = ["ScanOdometry", "Settings", "for_context", "match_scan", "scan_normals"]


class Settings(pydantic.BaseModel):
    """Settings of the scan odometry (section ``scan_odometry`` of ``laser.yaml``)."""

    model_config = pydantic.ConfigDict(extra="forbid")

    submap_keyframes: int = pydantic.Field(20, ge=1, description="keyframes in the submap")
    keyframe_distance_m: float = pydantic.Field(0.1, ge=0, description="new keyframe after, m")
    keyframe_angle_rad: float = pydantic.Field(0.1, ge=0, description="or after turning, rad")
    point_spacing_m: float = pydantic.Field(
        0.03, ge=0, description="scan points thinned to this spacing along the scan, m"
    )
    voxel_m: float = pydantic.Field(0.03, ge=0, description="submap: one point per voxel, m")
    normal_neighbours: int = pydantic.Field(2, ge=1, description="scan neighbours each side")
    normal_max_gap_m: float = pydantic.Field(0.3, gt=0, description="farthest neighbour, m")
    max_correspondence_m: float = pydantic.Field(0.5, gt=0, description="first gate, m")
    min_correspondence_m: float = pydantic.Field(0.1, gt=0, description="last gate, m")
    coarse_iterations: int = pydantic.Field(4, ge=1, description="iterations to the last gate")
    iterations: int = pydantic.Field(12, ge=1, description="at most, in all")
    huber_m: float = pydantic.Field(0.03, gt=0, description="Huber threshold of a residual, m")
    residual_sigma_m: float = pydantic.Field(0.03, gt=0, description="point-to-line sigma, m")
    prior_scale: float = pydantic.Field(
        3.0, gt=0, description="odometry prior sigma, in step.odometry_sigma"
    )
    min_pairs: int = pydantic.Field(20, ge=3, description="correspondences needed to refine")
    sigma_m: float = pydantic.Field(0.02, gt=0, description="sigma of a refined increment, m")
    sigma_rad: float = pydantic.Field(
        0.01, gt=0, description="sigma of a refined increment's rotation, rad"
    )
    constant_velocity: bool = pydantic.Field(
        True,
        description="also match from the last step's motion (odometry that stalls and "
        "catches up); the match with more pairs at the final gate wins",
    )
    lever_m: float = pydantic.Field(
        5.0, gt=0, description="a heading gap moves points this far out by lever x angle, m"
    )


@numba.njit(cache=True)
def _thin(points: np.ndarray, spacing: float) -> np.ndarray:
    keep = np.empty(len(points), dtype=np.int64)
    keep[0] = 0
    n = 1
    lx, ly = points[0, 0], points[0, 1]
    for i in range(1, len(points)):
        dx, dy = points[i, 0] - lx, points[i, 1] - ly
        if dx * dx + dy * dy >= spacing * spacing:
            keep[n] = i
            n += 1
            lx, ly = points[i, 0], points[i, 1]
    return keep[:n]


def thin(points: np.ndarray, spacing: float) -> np.ndarray:
    """Indices of ``points (P, 2)`` (in scan order) keeping one at least ``spacing`` m from the
    last kept one."""
    if spacing <= 0 or len(points) < 2:
        return np.arange(len(points))
    return _thin(np.ascontiguousarray(points, dtype=np.float64), float(spacing))


@numba.njit(cache=True)
def _scan_normals(points, k, max_gap):
    n = len(points)
    out = np.full((n, 2), np.nan)
    for i in range(n):
        count = 0
        sx = sy = 0.0
        for j in range(max(i - k, 0), min(i + k + 1, n)):
            dx, dy = points[j, 0] - points[i, 0], points[j, 1] - points[i, 1]
            if dx * dx + dy * dy <= max_gap * max_gap:
                count += 1
                sx += points[j, 0]
                sy += points[j, 1]
        if count < 3:
            continue
        mx, my = sx / count, sy / count
        cxx = cyy = cxy = 0.0
        for j in range(max(i - k, 0), min(i + k + 1, n)):
            dx, dy = points[j, 0] - points[i, 0], points[j, 1] - points[i, 1]
            if dx * dx + dy * dy <= max_gap * max_gap:
                ex, ey = points[j, 0] - mx, points[j, 1] - my
                cxx += ex * ex
                cyy += ey * ey
                cxy += ex * ey
        major = 0.5 * np.arctan2(2.0 * cxy, cxx - cyy)
        out[i, 0] = -np.sin(major)
        out[i, 1] = np.cos(major)
    return out


def scan_normals(points: np.ndarray, k: int, max_gap: float) -> np.ndarray:
    """Unit normals ``(P, 2)`` of scan points ``(P, 2)`` in scan order; NaN where fewer than two
    of the ``k`` neighbours each side lie within ``max_gap`` (an isolated point).

    The normal is the minor axis of the covariance of the point and its near neighbours.
    """
    pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
    return _scan_normals(pts, int(k), float(max_gap))


def _better(a: IcpResult, b: IcpResult | None) -> bool:
    """``a`` explains more of the scan than ``b``: more pairs at the final gate, then a lower
    rms (a failed match explains nothing)."""
    if not a.ok:
        return False
    if b is None or not b.ok:
        return True
    return (a.n_inliers, -a.rms) > (b.n_inliers, -b.rms)


def _gates(s: Settings) -> np.ndarray:
    """The correspondence gate of each iteration (:func:`tslam.matching.icp.gate_schedule`)."""
    return gate_schedule(
        s.max_correspondence_m, s.min_correspondence_m, s.coarse_iterations, s.iterations
    )


def match_scan(
    points: np.ndarray,
    guess: np.ndarray,
    submap: Submap,
    prior_sigma: np.ndarray,
    s: Settings,
    gates: np.ndarray | None = None,
) -> IcpResult:
    """Point-to-line ICP of ``points (P, 2)`` (robot frame) against ``submap`` (world frame)
    from ``guess (3,)``, with a Gaussian prior of ``prior_sigma (3,)`` on ``guess`` (see the
    module docstring): :func:`tslam.matching.icp.icp_to_submap` with the settings ``s``."""
    gates = _gates(s) if gates is None else gates
    return icp_to_submap(
        submap, points, guess, prior_sigma, gates, s.residual_sigma_m, s.huber_m, s.min_pairs
    )


class ScanOdometry:
    """Refines each step's odometry by scan-to-submap matching (see the module docstring)."""

    def __init__(self, **settings):
        self.settings = Settings(**settings)
        self.pose: np.ndarray | None = None
        self.keyframes: deque = deque(maxlen=self.settings.submap_keyframes)
        self.last_keyframe: np.ndarray | None = None
        self.submap: Submap | None = None
        self._gates = _gates(self.settings)
        self.last_increment: np.ndarray | None = None
        self.n_steps = 0
        self.n_refined = 0
        self.n_failed = 0
        self.n_constant_velocity = 0

    def refine(self, step: Step) -> Step:
        """The step with its odometry refined by its scan (see the module docstring)."""
        s = self.settings
        scan = step.observation
        raw = scan.points if isinstance(scan, LaserScan) else step.contacts
        raw = np.asarray(raw, dtype=float).reshape(-1, 2)
        points = raw[thin(raw, s.point_spacing_m)] if len(raw) else raw
        self.n_steps += 1
        odometry = np.asarray(step.odometry, dtype=float)
        if self.pose is None:
            self.pose = np.zeros(3)
            self._add_keyframe(points)
            return step
        guess = geometry.compose(self.pose, odometry)
        result = None
        if self.submap is not None and len(self.submap) and len(points) >= s.min_pairs:
            prior = s.prior_scale * np.asarray(step.odometry_sigma, dtype=float)
            result = match_scan(points, guess, self.submap, prior, s, self._gates)
            if s.constant_velocity and self.last_increment is not None:
                # Odometry can stall and then catch up in one step (the MIT CSAIL log): the
                # scan also tries the last step's motion (its prior then centred there), and
                # the match explaining more of the scan wins.
                moving = geometry.compose(self.pose, self.last_increment)
                gap = geometry.ominus(moving, guess)
                if np.hypot(gap[0], gap[1]) + abs(gap[2]) * s.lever_m > s.min_correspondence_m:
                    other = match_scan(points, moving, self.submap, prior, s, self._gates)
                    if _better(other, result) and self._distinct(other, result):
                        result = other
                        self.n_constant_velocity += 1
        if result is not None and result.ok:
            pose = result.pose
            sigma = np.array([s.sigma_m, s.sigma_m, s.sigma_rad])
            self.n_refined += 1
        else:
            pose = guess
            sigma = np.asarray(step.odometry_sigma, dtype=float)
            self.n_failed += 1
        increment = (
            geometry.ominus(pose, self.pose) if result is not None and result.ok else odometry
        )
        self.last_increment = increment if result is not None and result.ok else None
        self.pose = pose
        moved = geometry.ominus(pose, self.last_keyframe)
        if (
            np.hypot(moved[0], moved[1]) >= s.keyframe_distance_m
            or abs(moved[2]) >= s.keyframe_angle_rad
        ):
            self._add_keyframe(points)
        extras = dict(step.extras)
        extras["scan_match"] = {
            "ok": bool(result is not None and result.ok),
            "n_pairs": 0 if result is None else result.n_inliers,
            "rms_m": np.nan if result is None else result.rms,
        }
        return dataclasses.replace(step, odometry=increment, odometry_sigma=sigma, extras=extras)

    def _distinct(self, a: IcpResult, b: IcpResult | None) -> bool:
        """The two matches reached different poses (beyond the final gate at ``lever_m``)."""
        if b is None or not b.ok:
            return True
        gap = geometry.ominus(a.pose, b.pose)
        s = self.settings
        return bool(np.hypot(gap[0], gap[1]) + abs(gap[2]) * s.lever_m > s.min_correspondence_m)

    def _add_keyframe(self, points: np.ndarray) -> None:
        s = self.settings
        normals = scan_normals(points, s.normal_neighbours, s.normal_max_gap_m)
        good = np.isfinite(normals[:, 0])
        c, sn = np.cos(self.pose[2]), np.sin(self.pose[2])
        rot = np.array([[c, -sn], [sn, c]])
        world = points[good] @ rot.T + self.pose[:2]
        self.keyframes.append((world, normals[good] @ rot.T))
        self.last_keyframe = self.pose.copy()
        self.submap = Submap(
            np.concatenate([k[0] for k in self.keyframes]),
            np.concatenate([k[1] for k in self.keyframes]),
            s.min_correspondence_m,
            s.voxel_m,
        )

    def diagnostics(self) -> dict:
        return {
            "scan_odometry_steps": self.n_steps,
            "scan_odometry_refined": self.n_refined,
            "scan_odometry_failed": self.n_failed,
            "scan_odometry_constant_velocity": self.n_constant_velocity,
        }


def for_context(context) -> ScanOdometry:
    """The scan odometry a back-end builds for a run: the settings the log's source gave
    (``context.meta["scan_odometry"]``, from ``laser.yaml`` for laser logs), else defaults."""
    return ScanOdometry(**dict(context.meta.get("scan_odometry") or {}))
