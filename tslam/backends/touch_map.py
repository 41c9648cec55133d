"""Scan-to-map loop closures for the ``graph`` back-end (``front_end="map"``).

Every keyframe's submap (its last ``submap_steps`` whisks placed by odometry) is matched
against the **map**: every contact of the whisks at least ``map_min_gap`` steps older, placed
at the graph's current estimate, within ``map_radius_m`` of the keyframe. Each visit to an
object adds to that map, so an obstacle seen on twenty passes is matched against all of them.
The whisks less than ``far_gap`` steps older (the recent passes: tracking) and the older ones
(returns) are two maps, matched apart: with both in one, a return's correction would be pulled
back onto the recent, drifted copy of the same surface.

The match (:func:`tslam.matching.match`: correlative search in a window of the estimate's
uncertainty, then ICP) is refined by point-to-surface Gauss-Newton steps, and its information
is the point-to-surface Hessian ``H = sum J_i^T J_i / sigma_p^2`` in the keyframe's own tangent
(``J_i = [n_b^T, n_b^T perp(p_i)]``: ``n_b`` the surface normal in the keyframe's frame, ``p_i``
the contact), the points counting as ``independent_points`` at most. Where one circle or
straight line fits the paired map points about as well as the map's own local lines do
(``surface_fit_ratio``: a stretch of wall, a cylinder), the normals are that surface's, taken
at the contacts: on a circle each points exactly at the
centre, so no row of ``J`` has any component along the turn about it (on a line, along the
slide), whatever the sampling of the map; elsewhere (corners, boxes) each map point's own
normal. It is **degeneracy aware**: ``H`` is eigen-decomposed in metres (heading scaled by
``heading_length_m``) and every eigen-direction with less information than
``min_direction_points`` points measured straight along it (``min_direction_points /
sigma_p^2``) gets exactly none. A circular wall leaves the turn about its centre out; a
straight one the slide along it. The match's correction of the estimate is projected onto the
kept directions (nothing moves along a blind one).

Correspondences are grouped by the map whisk they fall on (bins of ``anchor_steps`` steps),
and each group with ``min_anchor_points`` becomes one between factor from the keyframe at the
group's median step (the anchor) to this keyframe, with the group's own thresholded Hessian:
a box seen long ago pulls its own pass, the wall behind pulls the recent one. The factors carry
the back-end's robust kernel. The match is accepted on score, overlap, an innovation test in
the kept subspace (against the estimate's uncertainty relative to the map plus the match's), and
ambiguity: a runner-up peak more than ``ridge_m`` from the best *in the kept directions* rejects
the match; one along the blind directions is the ridge they already leave free.
The back-end never reads the true geometry.
"""

from __future__ import annotations

import functools
import time

import numpy as np
import pydantic
from scipy import spatial, stats

from tslam import geometry
from tslam import matching as sm


class MapSettings(pydantic.BaseModel):
    """Settings of the scan-to-map front-end (lengths m, angles rad, counts in steps)."""

    model_config = pydantic.ConfigDict(extra="forbid")

    map_min_gap: int = pydantic.Field(12, ge=1, description="the map holds whisks this old")
    far_gap: int = pydantic.Field(
        100, ge=1, description="map whisks this old are matched apart from the recent ones"
    )
    map_radius_m: float = pydantic.Field(0.4, gt=0, description="map contacts this near")
    min_map_points: int = pydantic.Field(20, ge=3, description="fewer: not matched")
    map_voxel_m: float = pydantic.Field(0.01, gt=0, description="map cells (mean, oldest whisk)")
    normal_radius_m: float = pydantic.Field(0.05, gt=0, description="map normals (PCA)")
    normal_neighbours: int = pydantic.Field(40, ge=3, description="map points per normal")
    correspondence_m: float = pydantic.Field(0.03, gt=0, description="point-to-line pairs")
    point_sigma_m: float = pydantic.Field(0.01, gt=0, description="per contact, information")
    independent_points: float = pydantic.Field(
        10.0, gt=0, description="a submap's contacts count as this many at most"
    )
    min_direction_points: float = pydantic.Field(
        1.0,
        gt=0,
        description="an eigen-direction of the Hessian is kept if its information is at "
        "least that of this many contacts measured along it",
    )
    surface_fit_ratio: float = pydantic.Field(
        1.5,
        gt=0,
        description="one circle or line stands for the matched map points (a wall; its "
        "symmetry then gets exactly no information) if it fits them within this many times "
        "the map's local spread across its own lines",
    )
    heading_length_m: float = pydantic.Field(
        0.1, gt=0, description="a heading change counts as this lever, in the eigen-analysis"
    )
    refine_iterations: int = pydantic.Field(3, ge=0, description="point-to-line GN steps")
    search_icp: bool = pydantic.Field(
        True, description="ICP (the graph's icp_method) after the search, before the GN steps"
    )
    anchor_steps: int = pydantic.Field(100, ge=1, description="map whisks grouped per factor")
    min_anchor_points: int = pydantic.Field(5, ge=1, description="correspondences per factor")
    min_score: float = pydantic.Field(0.5, description="correlative score to accept")
    min_overlap: float = pydantic.Field(0.6, ge=0, le=1)
    max_ambiguity: float = pydantic.Field(0.85, ge=0)
    ridge_m: float = pydantic.Field(
        0.03,
        gt=0,
        description="a runner-up peak this far from the best in the observed directions "
        "(metres, heading times heading_length_m) makes an ambiguous match",
    )
    innovation_probability: float = pydantic.Field(0.999, gt=0, lt=1)


@functools.lru_cache(maxsize=16)
def _chi2_quantile(probability: float, dof: int) -> float:
    return float(stats.chi2.ppf(probability, dof))


def _perp(points) -> np.ndarray:
    return np.column_stack([-points[:, 1], points[:, 0]])


def point_to_line_jacobian(contacts, normals_body) -> np.ndarray:
    """``(m, 3)`` derivative of each contact's distance to its map line along the normal
    ``n_b`` (keyframe frame) with respect to the keyframe pose's right perturbation."""
    return np.column_stack([normals_body, np.sum(normals_body * _perp(contacts), axis=1)])


def observed_information(hessian, scale_m: float, threshold: float):
    """``hessian`` (3 x 3, keyframe tangent) with every eigen-direction whose information is
    below ``threshold`` (1/m^2) removed exactly; the eigen-analysis is in metres (heading
    times ``scale_m``). Returns ``(information (3, 3), kept basis (3, r) in scaled coordinates,
    kept eigenvalues (r,))``."""
    s = np.array([1.0, 1.0, scale_m])
    hs = hessian / np.outer(s, s)
    vals, vecs = np.linalg.eigh(0.5 * (hs + hs.T))
    keep = vals >= threshold
    basis, kept = vecs[:, keep], vals[keep]
    info = (basis * kept) @ basis.T * np.outer(s, s)
    return 0.5 * (info + info.T), basis, kept


def project(delta, basis, scale_m: float) -> np.ndarray:
    """A tangent vector ``(dx, dy, dtheta)`` projected onto the kept directions ``basis``."""
    s = np.array([1.0, 1.0, scale_m])
    return (basis @ (basis.T @ (np.asarray(delta, float) * s))) / s


def voxel_map(points, owner, cell: float):
    """The map on a grid of ``cell`` m: one point per occupied cell (the mean of its points),
    owned by its oldest whisk (the pass a return should close on)."""
    if len(points) == 0:
        return points, owner
    cells = np.floor(points / cell).astype(np.int64)
    cells -= cells.min(axis=0)
    # one integer per cell, ordered as the rows (x, then y) are: np.unique of rows, faster
    key = cells[:, 0] * (cells[:, 1].max() + 1) + cells[:, 1]
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    count = np.bincount(inverse)
    mean = np.column_stack([np.bincount(inverse, points[:, a]) / count for a in range(2)])
    oldest = np.full(len(first), np.iinfo(np.int64).max)
    np.minimum.at(oldest, inverse, owner)
    return mean, oldest


def map_normals(points, tree, radius: float, neighbours: int):
    """Unit normals ``(M, 2)`` of the map: the minor axis of each point's ``neighbours``
    nearest within ``radius``; zero where fewer than 3 are or the spread is not line-like
    (minor variance above a quarter of the major). And each one's spread across its line
    ``(M,)`` (root-mean-square distance of the neighbours to it, m): the map's local noise."""
    k = min(neighbours, len(points))
    # only those within the radius count: the tree need not look farther (d inf beyond)
    d, idx = tree.query(points, k=k, distance_upper_bound=radius * (1 + 1e-9))
    d, idx = d.reshape(len(points), k), idx.reshape(len(points), k)
    w = (d <= radius).astype(float)
    nb = points[np.minimum(idx, len(points) - 1)]
    count = w.sum(1)
    centre = (w[..., None] * nb).sum(1) / np.maximum(count, 1)[:, None]
    q = (nb - centre[:, None]) * w[..., None]
    vals, vecs = np.linalg.eigh(np.einsum("nka,nkb->nab", q, q))
    line = (count >= 3) & (vals[:, 1] > 0) & (vals[:, 0] <= 0.25 * vals[:, 1])
    spread = np.sqrt(np.maximum(vals[:, 0], 0.0) / np.maximum(count, 1))
    return np.where(line[:, None], vecs[:, :, 0], 0.0), spread


def fit_circle_or_line(points):
    """The circle or straight line ``A |u|^2 + D u_x + E u_y + F = 0`` through ``points``
    (n, 2) by the algebraic fit with a unit coefficient vector, ``u = (x - origin) / scale``
    (a circle and a line are one family, so exact points of either are fitted exactly).
    Returns ``(origin (2,), scale, coef (4,))``."""
    origin = points.mean(axis=0)
    scale = float(np.sqrt(max(np.mean(np.sum((points - origin) ** 2, axis=1)), 1e-18)))
    u = (points - origin) / scale
    z = np.column_stack([np.sum(u * u, axis=1), u, np.ones(len(u))])
    coef = np.linalg.eigh(z.T @ z)[1][:, 0]
    return origin, scale, coef


def surface_normal_and_distance(surface, points):
    """Unit normals ``(n, 2)`` (the gradient, at each point) and first-order signed distances
    ``(n,)`` of ``points`` to the :func:`fit_circle_or_line` ``surface``. On a circle every
    normal points exactly at its centre: a point-to-surface Jacobian then has no component
    along the turn about it (on a line, none along the slide)."""
    origin, scale, coef = surface
    u = (points - origin) / scale
    grad = 2 * coef[0] * u + coef[1:3]
    norm = np.maximum(np.linalg.norm(grad, axis=1), 1e-12)
    value = coef[0] * np.sum(u * u, axis=1) + u @ coef[1:3] + coef[3]
    return grad / norm[:, None], value / norm * scale


class MapFrontEnd:
    """Scan-to-map loop closures for a :class:`tslam.backends.pose_graph.PoseGraph` (module
    doc). It reads the graph's stored whisks and estimates and adds loop factors to it."""

    def __init__(self, graph, settings: MapSettings):
        self.graph = graph
        self.s = settings
        self.n_map_matches = 0
        # every contact so far in its whisk's frame, flat, with its whisk (grown per keyframe)
        self._body = np.zeros((0, 2))
        self._owner = np.zeros(0, dtype=np.int64)
        self._stored = 0  # whisks in _body

    def keyframe(self, kf) -> None:
        """Match keyframe ``kf`` against the map; add the accepted factors and update iSAM2."""
        g, s, gs = self.graph, self.s, self.graph.s
        n = kf.step
        last = n - s.map_min_gap
        if last < 0 or len(kf.contacts) < gs.min_submap_points:
            return
        t0 = time.perf_counter()
        poses = g.opt.estimates()[: last + 1]
        here = g.opt.estimate(n)
        reach = s.map_radius_m + g.context.sensor_range
        near = np.hypot(*(poses[:, :2] - here[:2]).T) <= reach
        world, owner = self._map_points(near, poses)
        inside = np.hypot(*(world - here[:2]).T) <= s.map_radius_m
        world, owner = world[inside], owner[inside]
        recent = owner > n - s.far_gap
        loops = []
        # the recent passes (tracking) and the older ones (returns), matched apart: a return's
        # correction would otherwise be pulled back onto the recent, drifted copy of the map
        for part in (recent, ~recent):
            w, o = voxel_map(world[part], owner[part], s.map_voxel_m)
            if len(w) >= s.min_map_points:
                loops += self._match(kf, here, w, o, poses)
        g._timers.match_s += time.perf_counter() - t0
        added = False
        for loop in loops:
            g._loops.append(loop)
            if loop.status == "pending":
                g._add(loop)
                added = True
        if added:
            t0 = time.perf_counter()
            g.opt.update(extra_iterations=gs.isam_extra_iterations)
            g._online = g.opt.estimate(n)
            g._timers.isam_s += time.perf_counter() - t0

    def _map_points(self, near, poses):
        """The contacts of the whisks ``near`` (bool mask over ``poses``) at ``poses``
        (world), with each one's whisk."""
        contacts = self.graph._contacts
        new = range(self._stored, len(poses))
        if len(new):
            self._body = np.concatenate([self._body, *(contacts[i] for i in new)])
            counts = [len(contacts[i]) for i in new]
            self._owner = np.concatenate([self._owner, np.repeat(np.asarray(new), counts)])
            self._stored = len(poses)
        pick = np.flatnonzero(near[self._owner])
        owner = self._owner[pick]
        p, b = poses[owner], self._body[pick]
        c, s = np.cos(p[:, 2]), np.sin(p[:, 2])
        world = np.column_stack(
            [p[:, 0] + c * b[:, 0] - s * b[:, 1], p[:, 1] + s * b[:, 0] + c * b[:, 1]]
        )
        return world, owner

    def _window(self, n: int, here, j: int, poses):
        """Search half-widths from the estimate's uncertainty relative to keyframe ``j`` (at the
        map's median whisk)."""
        g, gs = self.graph, self.graph.s
        cov = g._relative_covariance(j, n, poses[j], here)
        sxy = float(np.sqrt(np.max(np.linalg.eigvalsh(cov[:2, :2]))))
        xy = float(np.clip(gs.search_sigmas * sxy, gs.search_xy_min_m, gs.search_xy_max_m))
        th = float(
            np.clip(gs.search_sigmas * np.sqrt(cov[2, 2]), gs.search_theta_min, gs.search_theta_max)
        )
        return xy, th

    def _anchor_step(self, step: int) -> int:
        """The keyframe at or before ``step`` (a keyframe has a stored marginal)."""
        k = self.graph.s.keyframe_interval
        return (step // k) * k

    def _match(self, kf, here, world, owner, poses):
        """Match ``kf`` (estimated at ``here``) against the map ``world`` (whisks ``owner``);
        ``poses``: the current estimate of every map whisk. Returns its loops (or one rejected
        entry)."""
        from tslam.backends.pose_graph import Loop

        g, s, gs = self.graph, self.s, self.graph.s
        n = kf.step
        ref = sm.Reference.build(
            world, gs.field_resolution_m, gs.field_sigma_m, margin=gs.search_xy_max_m
        )
        normals, spread = map_normals(world, ref.tree, s.normal_radius_m, s.normal_neighbours)
        lines = np.flatnonzero(np.any(normals != 0, axis=1))
        if len(lines) < s.min_anchor_points:
            return []
        # pairs only with map points that have a normal
        lines = (
            spatial.cKDTree(world[lines]),
            world[lines],
            normals[lines],
            owner[lines],
            spread[lines],
        )
        j0 = self._anchor_step(int(np.median(owner)))
        search_xy, search_th = self._window(n, here, j0, poses)
        r = sm.match(
            ref,
            kf.contacts,
            here,
            free_points=kf.free,
            search=gs.search_options(search_xy, search_th, region="all"),
            icp_options=sm.IcpOptions(
                method=gs.icp_method if s.search_icp else "none",
                max_distance=gs.icp_max_distance_m,
            ),
            information=sm.InformationOptions(method="hessian"),
            overlap_distance=gs.overlap_distance_m,
            min_search_score=gs.early_reject_score(s.min_score),
        )
        self.n_map_matches += 1
        g._timers.n_matches += 1

        def rejected(reason):
            z = geometry.ominus(here, poses[j0])
            loop = Loop(j0, n, z, np.zeros((3, 3)), r.score, r.overlap, r.ambiguity)
            loop.keyframe, loop.guess = len(g._keyframes), z
            loop.status, loop.reason = "rejected", reason
            return [loop]

        if not np.all(np.isfinite(r.covariance)) or r.score < s.min_score:
            return rejected("score")
        if r.overlap < s.min_overlap:
            return rejected("overlap")
        threshold = s.min_direction_points / s.point_sigma_m**2
        # the correction of the estimate, only along what the map observes at the match
        pose = here
        delta = geometry.ominus(r.pose, here)
        basis = None
        for _ in range(s.refine_iterations + 1):
            jac, res, own = self._pairs(lines, kf.contacts, geometry.compose(here, delta))
            if len(res) < s.min_anchor_points:
                return rejected("overlap")
            weight = min(1.0, s.independent_points / len(res)) / s.point_sigma_m**2
            hessian = weight * jac.T @ jac
            info, basis, kept = observed_information(hessian, s.heading_length_m, threshold)
            if len(kept) == 0:
                return rejected("uninformative")
            delta = project(delta, basis, s.heading_length_m)
            # one Gauss-Newton step in the kept subspace (pseudo-inverse of the kept part)
            step = -np.linalg.pinv(info) @ (weight * jac.T @ res)
            delta = delta + project(step, basis, s.heading_length_m)
        pose = geometry.compose(here, delta)
        jac, res, own = self._pairs(lines, kf.contacts, pose)
        if len(res) < s.min_anchor_points:
            return rejected("overlap")
        weight = min(1.0, s.independent_points / len(res)) / s.point_sigma_m**2
        info, basis, kept = observed_information(
            weight * jac.T @ jac, s.heading_length_m, threshold
        )
        if len(kept) == 0:
            return rejected("uninformative")
        delta = geometry.ominus(pose, here)
        scale = np.array([1.0, 1.0, s.heading_length_m])
        if r.ambiguity > s.max_ambiguity and np.all(np.isfinite(r.second_pose)):
            d = geometry.ominus(r.second_pose, r.search_pose)
            d = d * scale  # in the search pose's frame, about k's
            # a distinct peak in what is observed; one along the blind directions is a ridge
            if np.linalg.norm(basis.T @ d) > s.ridge_m:
                return rejected("ambiguity")
        # innovation in the kept subspace, against the estimate's uncertainty relative to
        # the map's main anchor and the match's own
        j_main = self._anchor_step(int(np.median(own)))
        xj = poses[j_main]
        prior = g._relative_covariance(j_main, n, xj, here)
        from tslam.backends.pose_graph import to_k_frame

        prior_k = to_k_frame(prior, geometry.ominus(here, xj)[2]) * np.outer(scale, scale)
        dr = basis.T @ (delta * scale)
        c = basis.T @ prior_k @ basis + np.diag(1.0 / kept)
        chi2 = float(dr @ np.linalg.solve(c, dr))
        if chi2 > _chi2_quantile(s.innovation_probability, len(kept)):
            return rejected("innovation")
        # one factor per group of map whisks, each with its own observed information
        loops = []
        bins = own // s.anchor_steps
        for b in np.unique(bins):
            rows = bins == b
            if rows.sum() < s.min_anchor_points:
                continue
            hb = weight * jac[rows].T @ jac[rows]
            info_b, _, kept_b = observed_information(hb, s.heading_length_m, threshold)
            if len(kept_b) == 0:
                continue
            j = self._anchor_step(int(np.median(own[rows])))
            xj = poses[j]
            z = geometry.ominus(pose, xj)
            loop = Loop(j, n, z, info_b, r.score, r.overlap, r.ambiguity)
            loop.keyframe, loop.guess = len(g._keyframes), geometry.ominus(here, xj)
            loops.append(loop)
        return loops or rejected("uninformative")

    def _pairs(self, lines, contacts, pose):
        """Point-to-surface pairs of the contacts at ``pose`` (world) with the map's ``lines``
        (tree, points, normals, whisks, local spreads): the Jacobian ``(m, 3)``, the signed
        distances ``(m,)`` and each pair's map whisk ``(m,)``. Where one circle or line fits
        the paired map points about as well as their own local lines do (root-mean-square
        distance at most ``surface_fit_ratio`` times theirs: a stretch of wall, a cylinder),
        its normals at the contacts are used, so its symmetry (the turn about the centre, the
        slide) gets exactly no information; elsewhere (a corner) each map point's own normal."""
        tree, points, normals, owner, spread = lines
        world = geometry.transform_points(pose, contacts)
        d, idx = tree.query(world, distance_upper_bound=self.s.correspondence_m)
        ok = np.isfinite(d)
        idx = idx[ok]
        nrm = normals[idx]
        res = np.sum(nrm * (world[ok] - points[idx]), axis=1)
        unique = np.unique(idx)
        if len(unique) >= 5:
            paired = points[unique]
            surface = fit_circle_or_line(paired)
            _, fit = surface_normal_and_distance(surface, paired)
            local = np.sqrt(np.mean(spread[unique] ** 2))
            if np.sqrt(np.mean(fit**2)) <= self.s.surface_fit_ratio * local:
                nrm, res = surface_normal_and_distance(surface, world[ok])
        nb = nrm @ geometry.rotation_matrix(pose[2])  # world normal into k's frame: R^T n
        return point_to_line_jacobian(contacts[ok], nb), res, owner[idx]
