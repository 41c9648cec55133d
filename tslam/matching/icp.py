"""ICP: a pose refined by point-to-line Gauss-Newton with Huber weights, and its one result.

One Gauss-Newton kernel (:func:`icp_to_submap`, compiled by numba) does every point-to-line
ICP: it pairs each point with its nearest point of a :class:`Submap` (points bucketed in square
cells, with normals) within a gate that may shrink over the iterations, takes point-to-line rows
where the submap point has a normal and point-to-point rows where it has none, and weighs a
Gaussian prior on the initial guess. Its two callers:

- :func:`icp` against a :class:`~tslam.matching.field.Reference` (normals from the neighbours,
  none where too few): the kernel at a fixed gate over the reference's points with a prior too
  weak to move anything; or, ``point-to-point``, the closed-form alignment
  (:func:`tslam.geometry.align_2d`) per iteration. The loop-closure matcher
  (:func:`tslam.matching.registration.match`) refines its search's pose with it.
  ``icp_open3d`` runs open3d's ``registration_icp`` on the same points with z = 0, for
  comparison (``benchmarks/bench_scan_matching.py``).
- the scan odometry (:mod:`tslam.matching.scan_odometry`), thousands of calls per log: a scan
  against its rolling submap (normals from the scan order), the gate shrinking, the odometry as
  the prior.

A pose ``(x, y, theta)`` maps source points into the reference (submap) frame:
``q = R(theta) p + (x, y)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from tslam import geometry
from tslam.errors import TslamError
from tslam.matching.field import Reference, as_points

__all__ = [
    "IcpResult",
    "Submap",
    "gate_schedule",
    "icp",
    "icp_open3d",
    "icp_to_submap",
    "nearest_pairs",
    "pair_residuals",
]


@dataclass(frozen=True)
class IcpResult:
    """The outcome of an ICP.

    ``ok`` is False when the ICP ran short of correspondences for a step (:func:`icp_to_submap`
    then returns its guess); ``converged``: a step moved less than the tolerance.
    """

    pose: np.ndarray  # (3,)
    iterations: int
    converged: bool
    rms: float  # m, of the inlier residuals at the result
    n_inliers: int
    #: (3, 3) sum of J^T J over inliers (point-to-line), per m^2 of sigma; None where not made
    hessian: np.ndarray | None
    ok: bool = True


def icp(
    ref: Reference,
    points,
    initial=(0.0, 0.0, 0.0),
    method: str = "point-to-line",
    max_distance: float = 0.05,
    max_iterations: int = 30,
    tolerance: float = 1e-5,
    huber: float = 0.01,
) -> IcpResult:
    """Refine ``initial`` (source frame in the reference frame) by ICP.

    Correspondences: nearest reference point within ``max_distance`` (m). ``point-to-line``:
    residual ``n . (R p + t - q)`` where the reference point has a normal, ``R p + t - q``
    otherwise; Gauss-Newton steps with Huber weights (``huber`` m). ``point-to-point``: the
    closed-form rigid alignment of the correspondences each iteration. Stops when a step moves
    less than ``tolerance`` (m, rad).
    """
    pts = as_points(points, "source")
    pose = np.asarray(initial, dtype=float).reshape(3).copy()
    if method not in ("point-to-line", "point-to-point"):
        raise TslamError(f"unknown ICP method {method!r}: use point-to-line or point-to-point")
    if method == "point-to-line":
        # the one Gauss-Newton kernel (icp_to_submap's), at a fixed gate, over the reference
        submap = Submap(ref.points, ref.normals, max_distance, 0.0)
        gates = np.full(max_iterations, float(max_distance))
        out = icp_to_submap(submap, pts, pose, _NO_PRIOR, gates, 1.0, huber, 3, tolerance)
        pose, iterations, converged, starved = out.pose, out.iterations, out.converged, not out.ok
    else:
        pose, iterations, converged, starved = _point_to_point(ref, pts, pose, max_distance,
                                                               max_iterations, tolerance)  # fmt: skip
    q, nrm, ok, p_ok = nearest_pairs(ref, pts, pose, max_distance)
    if ok.sum() >= 1:
        r, jac = pair_residuals(pose, p_ok, q, nrm)
        rms = float(np.sqrt(np.mean(r**2)))
        hess = jac.T @ jac
    else:
        rms, hess = float("inf"), np.zeros((3, 3))
    return IcpResult(pose, iterations, converged, rms, int(ok.sum()), hess, not starved)


def _point_to_point(ref, pts, pose, max_distance, max_iterations, tolerance):
    """The closed-form rigid alignment of the pairs, iterated: ``(pose, iterations,
    converged, starved)``."""
    converged = starved = False
    iterations = 0
    for iterations in range(1, max_iterations + 1):  # noqa: B007 (reported after the loop)
        q, _, ok, p_ok = nearest_pairs(ref, pts, pose, max_distance)
        if ok.sum() < 3:
            starved = True
            break
        h = geometry.align_2d(geometry.transform_points(pose, p_ok), q)
        new = geometry.compose(h, pose)
        step = np.abs(np.r_[new[:2] - pose[:2], geometry.wrap_angle(new[2] - pose[2])])
        pose = new
        if step[:2].max() < tolerance and step[2] < tolerance:
            converged = True
            break
    return pose, iterations, converged, starved


#: A prior too weak to move anything (information 1e-9 per unit): it keeps the normal
#: equations regular where the pairs leave a direction free.
_NO_PRIOR = np.full(3, 1e-9**-0.5)


def nearest_pairs(ref, pts, pose, max_distance):
    """``(q, normals, ok, p)``: each source point of ``pts (N, 2)`` moved by ``pose`` and its
    nearest reference point ``q`` (with its normal) within ``max_distance``; ``ok (N,)`` marks
    the points that have one, ``p`` those points."""
    moved = geometry.transform_points(pose, pts)
    d, j = ref.tree.query(moved, distance_upper_bound=max_distance)
    ok = np.isfinite(d)
    return ref.points[j[ok]], ref.normals[j[ok]], ok, pts[ok]


def pair_residuals(pose, p, q, nrm):
    """Stacked residuals and Jacobians w.r.t. (x, y, theta): one row per point with a normal
    (point-to-line), two rows per point without (point-to-point)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    rp = np.stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]], -1)
    e = rp + pose[:2] - q
    drp = np.stack([-rp[:, 1], rp[:, 0]], -1)  # d(R p)/d theta
    has = np.any(nrm != 0, axis=1)
    n = nrm[has]
    r_line = np.sum(n * e[has], axis=1)
    j_line = np.column_stack([n[:, 0], n[:, 1], np.sum(n * drp[has], axis=1)])
    e_pt, d_pt = e[~has], drp[~has]
    m = len(e_pt)
    r_pt = e_pt.reshape(-1)
    j_pt = np.zeros((2 * m, 3))
    j_pt[0::2, 0] = 1.0
    j_pt[1::2, 1] = 1.0
    j_pt[0::2, 2] = d_pt[:, 0]
    j_pt[1::2, 2] = d_pt[:, 1]
    return np.concatenate([r_line, r_pt]), np.vstack([j_line, j_pt])


def icp_open3d(
    ref: Reference,
    points,
    initial=(0.0, 0.0, 0.0),
    method: str = "point-to-point",
    max_distance: float = 0.05,
    max_iterations: int = 30,
) -> IcpResult:
    """open3d's ``registration_icp`` on the points with z = 0 (for comparison only).

    ``point-to-plane`` uses the reference's 2-D normals with z = 0 (points without one get
    ``(0, 0, 1)``, which constrains nothing in the plane). The 4 x 4 result is projected back
    to ``(x, y, theta)``.
    """
    import open3d as o3d

    reg = o3d.pipelines.registration

    def cloud(p, normals=None):
        pc = o3d.geometry.PointCloud()
        pc.points = o3d.utility.Vector3dVector(np.column_stack([p, np.zeros(len(p))]))
        if normals is not None:
            n3 = np.column_stack([normals, np.zeros(len(normals))])
            n3[~np.any(normals != 0, axis=1)] = (0.0, 0.0, 1.0)
            pc.normals = o3d.utility.Vector3dVector(n3)
        return pc

    pts = as_points(points, "source")
    x, y, th = np.asarray(initial, dtype=float).reshape(3)
    init = np.eye(4)
    init[:2, :2] = geometry.rotation_matrix(th)
    init[:2, 3] = (x, y)
    if method == "point-to-plane":
        est = reg.TransformationEstimationPointToPlane()
        target = cloud(ref.points, ref.normals)
    elif method == "point-to-point":
        est = reg.TransformationEstimationPointToPoint()
        target = cloud(ref.points)
    else:
        raise TslamError(f"unknown open3d ICP method {method!r}")
    crit = reg.ICPConvergenceCriteria(max_iteration=int(max_iterations))
    out = reg.registration_icp(cloud(pts), target, max_distance, init, est, crit)
    t = np.asarray(out.transformation)
    pose = np.array([t[0, 3], t[1, 3], np.arctan2(t[1, 0], t[0, 0])])
    return IcpResult(
        pose,
        max_iterations,
        True,
        float(out.inlier_rmse),
        len(out.correspondence_set),
        np.zeros((3, 3)),
    )


@numba.njit(cache=True)
def _bucket(points, normals, ox, oy, cell, nx, ny, min_dist):
    """Counting sort of points into cells, newest (last) first; within a cell a point closer
    than ``min_dist`` to one already kept is dropped."""
    n = len(points)
    cells = np.empty(n, dtype=np.int64)
    counts = np.zeros(nx * ny + 1, dtype=np.int64)
    for i in range(n):
        ix = int((points[i, 0] - ox) / cell)
        iy = int((points[i, 1] - oy) / cell)
        cells[i] = iy * nx + ix
        counts[cells[i] + 1] += 1
    for c in range(nx * ny):
        counts[c + 1] += counts[c]
    fill = counts[:-1].copy()
    order = np.empty(n, dtype=np.int64)
    for i in range(n - 1, -1, -1):
        order[fill[cells[i]]] = i
        fill[cells[i]] += 1
    out_p = np.empty((n, 2))
    out_n = np.empty((n, 2))
    start = np.zeros(nx * ny + 1, dtype=np.int64)
    m = 0
    md2 = min_dist * min_dist
    for c in range(nx * ny):
        first = m
        for q in range(counts[c], counts[c + 1]):
            i = order[q]
            keep = True
            for r in range(first, m):
                dx, dy = out_p[r, 0] - points[i, 0], out_p[r, 1] - points[i, 1]
                if dx * dx + dy * dy < md2:
                    keep = False
                    break
            if keep:
                out_p[m, 0], out_p[m, 1] = points[i, 0], points[i, 1]
                out_n[m, 0], out_n[m, 1] = normals[i, 0], normals[i, 1]
                m += 1
        start[c + 1] = m
    return out_p[:m], out_n[:m], start


class Submap:
    """Points ``(M, 2)`` and unit normals ``(M, 2)`` (world frame) bucketed in square cells of
    ``cell_m`` for nearest-neighbour queries within a gate. Of points closer than ``voxel_m``
    in one cell only the newest (last given) is kept."""

    def __init__(self, points: np.ndarray, normals: np.ndarray, cell_m: float, voxel_m: float):
        points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
        normals = np.ascontiguousarray(normals, dtype=np.float64).reshape(-1, 2)
        self.cell = float(cell_m)
        lo = points.min(0) - cell_m if len(points) else np.zeros(2)
        hi = points.max(0) + cell_m if len(points) else np.zeros(2)
        self.origin = lo
        self.nx, self.ny = (int(v) + 1 for v in np.ceil((hi - lo) / cell_m))
        self.points, self.normals, self.start = _bucket(
            points, normals, lo[0], lo[1], self.cell, self.nx, self.ny, float(voxel_m)
        )

    def __len__(self) -> int:
        return len(self.points)


@numba.njit(cache=True)
def _nearest(px, py, ox, oy, cell, nx, ny, start, mp, gate):
    cx = int(np.floor((px - ox) / cell))
    cy = int(np.floor((py - oy) / cell))
    ring = int(np.ceil(gate / cell))
    best = gate * gate
    found = -1
    for iy in range(max(cy - ring, 0), min(cy + ring + 1, ny)):
        for ix in range(max(cx - ring, 0), min(cx + ring + 1, nx)):
            c = iy * nx + ix
            for k in range(start[c], start[c + 1]):
                dx = mp[k, 0] - px
                dy = mp[k, 1] - py
                d = dx * dx + dy * dy
                if d < best:
                    best = d
                    found = k
    return found


@numba.njit(cache=True)
def _accumulate(h, g, w, j0, j1, j2, r):
    h[0, 0] += w * j0 * j0
    h[0, 1] += w * j0 * j1
    h[0, 2] += w * j0 * j2
    h[1, 1] += w * j1 * j1
    h[1, 2] += w * j1 * j2
    h[2, 2] += w * j2 * j2
    g[0] += w * j0 * r
    g[1] += w * j1 * r
    g[2] += w * j2 * r


@numba.njit(cache=True)
def _gauss_newton(
    points, guess, prior_info, ox, oy, cell, nx, ny, start, mp, mn, gates, info_r, huber,
    min_pairs, tolerance,
):  # fmt: skip
    """The ICP kernel (:func:`icp_to_submap`): ``(pose, pairs, rms, iterations, ok,
    converged)``."""
    pose = guess.copy()
    converged = False
    n_pairs = 0
    rms = np.nan
    it = 0
    h = np.zeros((3, 3))
    g = np.zeros(3)
    min_gate = gates[-1]
    for it in range(1, len(gates) + 1):
        gate = gates[it - 1]
        c, s = np.cos(pose[2]), np.sin(pose[2])
        h[:, :] = 0.0
        g[:] = 0.0
        n_pairs = 0
        sq = 0.0
        for i in range(len(points)):
            wx = c * points[i, 0] - s * points[i, 1] + pose[0]
            wy = s * points[i, 0] + c * points[i, 1] + pose[1]
            k = _nearest(wx, wy, ox, oy, cell, nx, ny, start, mp, gate)
            if k < 0:
                continue
            n_pairs += 1
            nxk, nyk = mn[k, 0], mn[k, 1]
            if nxk == 0.0 and nyk == 0.0:
                # a reference point without a normal: two point-to-point rows
                for axis in range(2):
                    r = (wx - mp[k, 0]) if axis == 0 else (wy - mp[k, 1])
                    sq += r * r
                    a = abs(r)
                    w = info_r if a <= huber else info_r * huber / a
                    j2 = -(wy - pose[1]) if axis == 0 else wx - pose[0]
                    _accumulate(h, g, w, 1.0 - axis, float(axis), j2, r)
                continue
            r = nxk * (wx - mp[k, 0]) + nyk * (wy - mp[k, 1])
            sq += r * r
            a = abs(r)
            w = info_r if a <= huber else info_r * huber / a
            j0, j1, j2 = nxk, nyk, nyk * (wx - pose[0]) - nxk * (wy - pose[1])
            _accumulate(h, g, w, j0, j1, j2, r)
        if n_pairs < min_pairs:
            # starved: the pose reached so far (the guess if it starved at once), not ok
            return pose, n_pairs, np.nan, it, False, False
        h[1, 0] = h[0, 1]
        h[2, 0] = h[0, 2]
        h[2, 1] = h[1, 2]
        dth = pose[2] - guess[2]
        dth = (dth + np.pi) % (2.0 * np.pi) - np.pi
        dev0, dev1 = pose[0] - guess[0], pose[1] - guess[1]
        for d in range(3):
            h[d, d] += prior_info[d]
        g[0] += prior_info[0] * dev0
        g[1] += prior_info[1] * dev1
        g[2] += prior_info[2] * dth
        delta = -np.linalg.solve(h, g)
        pose += delta
        rms = np.sqrt(sq / n_pairs)
        small = abs(delta[0]) + abs(delta[1]) < tolerance and abs(delta[2]) < tolerance
        if small and gate <= min_gate:
            converged = True
            break
    pose[2] = (pose[2] + np.pi) % (2.0 * np.pi) - np.pi
    return pose, n_pairs, rms, it, True, converged


def gate_schedule(
    max_gate: float, min_gate: float, coarse_iterations: int, iterations: int
) -> np.ndarray:
    """The correspondence gate (m) of each iteration of :func:`icp_to_submap`:
    ``coarse_iterations`` from ``max_gate`` down to ``min_gate`` (geometric), then ``min_gate``
    until ``iterations`` (the ICP stops early once it has converged at the smallest gate)."""
    n = min(coarse_iterations, iterations)
    coarse = np.geomspace(max_gate, min_gate, n)
    return np.concatenate([coarse, np.full(iterations - n, min_gate)])


def icp_to_submap(
    submap: Submap,
    points: np.ndarray,
    guess: np.ndarray,
    prior_sigma: np.ndarray,
    gates: np.ndarray,
    residual_sigma: float,
    huber: float,
    min_pairs: int,
    tolerance: float = 1e-4,
) -> IcpResult:
    """Point-to-line ICP of ``points (P, 2)`` (robot frame) against ``submap`` (world frame)
    from ``guess (3,)``, with a Gaussian prior of ``prior_sigma (3,)`` on ``guess``.

    Iteration ``i`` pairs each point with its nearest submap point within ``gates[i]`` (m);
    residuals of ``residual_sigma`` (m) are Huber-weighted beyond ``huber`` (m). Fewer than
    ``min_pairs`` pairs at an iteration: ``ok`` False and the pose reached so far returned (the
    guess, if it starved at once). It stops once a step moves less than ``tolerance`` (the sum
    of its x and y, m, and its turn, rad) at the smallest gate. A submap point without a normal
    (``(0, 0)``) gives two point-to-point rows."""
    prior_info = 1.0 / np.maximum(np.asarray(prior_sigma, float), 1e-6) ** 2
    pose, n_pairs, rms, it, ok, converged = _gauss_newton(
        np.ascontiguousarray(points, dtype=np.float64),
        np.asarray(guess, dtype=np.float64),
        prior_info,
        float(submap.origin[0]),
        float(submap.origin[1]),
        submap.cell,
        submap.nx,
        submap.ny,
        submap.start,
        submap.points,
        submap.normals,
        np.asarray(gates, dtype=np.float64),
        1.0 / residual_sigma**2,
        huber,
        min_pairs,
        tolerance,
    )
    return IcpResult(pose, int(it), bool(converged), float(rms), int(n_pairs), None, bool(ok))
