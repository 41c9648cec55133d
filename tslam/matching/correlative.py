"""Correlative search: every pose of a grid of (x, y, theta) scored by the likelihood field.

:func:`correlative_search` scores candidate poses by the mean field value under the moved
source points (Olson, ICRA 2009) on a regular grid of x, y (one cell) and theta (about one
cell of motion at the farthest point), minus ``free_weight`` times the mean under the moved
free-space points where given. It is exact over that grid, found by branch and bound
(after Olson 2009 and Hess et al. 2016): per angle, blocks of ``2^l`` x ``2^l`` shifts are
bounded from above by the score on the field's maximum over the block (for the free points,
its minimum); blocks are split depth first until no unexplored bound beats both the best
score and the best *distinct* peak, one at least ``distinct_xy`` m or ``distinct_theta`` rad
from the best. ``region="observed"`` (a :class:`~tslam.matching.field.Reference` built with
``observed`` points) scores only the source points inside what the reference observed, so a
source that reaches past the reference is not pulled into it
(``benchmarks/bench_match_bias.py``).

:func:`sampled_information` scores the whole window on a coarser grid and turns the scores
into a covariance (after Olson 2009). The branch and bound and the window scores run as
numba kernels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from tslam import geometry
from tslam.errors import TslamError
from tslam.matching.field import Reference, as_points

__all__ = [
    "SearchOptions",
    "SearchResult",
    "correlative_search",
    "grid_ambiguity",
    "mean_score",
    "sampled_information",
]


@dataclass(frozen=True)
class SearchOptions:
    """What :func:`correlative_search` searches and how it scores (module doc).

    The window is ``initial (+/-) (search_xy, search_xy, search_theta)`` (m, m, rad); angles
    step by ``theta_step`` (rad; None: one cell of motion at the farthest source point). The
    free points' mean field counts ``-free_weight``. ``levels``: branch-and-bound levels above
    single cells. A runner-up is at least ``distinct_xy`` m or ``distinct_theta`` rad from the
    best. ``region``: ``"all"`` or ``"observed"`` (only the contacts inside what the reference
    observed count, at least ``min_observed`` of them).
    """

    search_xy: float = 0.2
    search_theta: float = 0.3
    theta_step: float | None = None
    free_weight: float = 0.5
    levels: int = 4
    distinct_xy: float = 0.05
    distinct_theta: float = 0.1
    region: str = "all"
    min_observed: float = 0.5


@dataclass(frozen=True)
class SearchResult:
    """The best pose of a correlative search and its distinct runner-up."""

    pose: np.ndarray  # (3,) best grid pose
    score: float
    second_pose: np.ndarray  # (3,) best pose at least distinct_* away (nan if none)
    second_score: float
    n_evaluated: int  # fine poses scored
    n_total: int  # fine poses in the search grid


def mean_score(values_contacts: np.ndarray, values_free: np.ndarray | None, free_weight: float):
    s = values_contacts.mean(-1)
    if values_free is not None and values_free.shape[-1]:
        s = s - free_weight * values_free.mean(-1)
    return s


def correlative_search(
    ref: Reference,
    points,
    initial=(0.0, 0.0, 0.0),
    *,
    options: SearchOptions | None = None,
    free_points=None,
    runner_up: bool = True,
) -> SearchResult:
    """Exact grid search of ``initial (+/-) (search_xy, search_xy, search_theta)``.

    ``region="observed"`` (a reference with ``seen``): the contacts' term is the mean field over
    the contacts that fall in what the reference observed, and a pose where fewer than
    ``min_observed`` of them do is not a candidate; so reaching past the reference's extent is
    neither rewarded nor punished (with ``"all"``, the mean over all contacts, which read 0
    there, pulls a partly overlapping source into the reference). Its block bound is the
    bound of the sum over the fewest contacts a block's poses can have inside.

    Translations step by one cell around ``initial[:2]``; angles by ``theta_step`` (default:
    one cell of motion at the farthest source point). Branch and bound over square blocks of
    ``2^level`` x ``2^level`` shifts (``levels`` levels above single cells), per angle: a
    block's bound is the score with the field replaced by its maximum over the block (for
    free points, its minimum), never below the score of any shift in it. See the module doc
    for the score and the distinct runner-up (``runner_up=False``: the best only, which
    prunes far more; the runner-up reported is then the best distinct pose among those that
    happened to be scored).
    """
    o = options or SearchOptions()
    search_xy, search_theta, theta_step = o.search_xy, o.search_theta, o.theta_step
    levels = o.levels
    free_weight, region, min_observed = o.free_weight, o.region, o.min_observed
    distinct_xy, distinct_theta = o.distinct_xy, o.distinct_theta
    pts = as_points(points, "source")
    if len(pts) == 0:
        raise TslamError("correlative_search: no source points")
    free = None if free_points is None else as_points(free_points, "free points")
    if free is not None and len(free) == 0:
        free = None
    x0, y0, th0 = np.asarray(initial, dtype=float).reshape(3)
    res = ref.resolution
    if theta_step is None:
        reach = max(float(np.max(np.linalg.norm(pts, axis=1))), res)
        theta_step = res / reach
    n_th = int(np.floor(search_theta / theta_step))
    thetas = th0 + theta_step * np.arange(-n_th, n_th + 1)
    n_xy = int(np.ceil(search_xy / res))
    n_shift = 2 * n_xy + 1  # shifts -n_xy .. n_xy, stored as offsets 0 .. n_shift - 1
    top = max(0, int(levels))
    size = 1 << top
    n_blocks = int(np.ceil(n_shift / size))
    width = n_blocks * size

    # Pad so that every shift indexes inside; outside the reference reads 0.
    ny, nx = ref.shape
    pad = width + 2
    fine = np.zeros((ny + 2 * pad + size, nx + 2 * pad + size))
    fine[pad : pad + ny, pad : pad + nx] = ref.field
    # upper[l][iy, ix] = max (lower: min) of fine over [iy, iy + 2^l) x [ix, ix + 2^l)
    inside = np.zeros((0, 1, 1))
    if region == "observed":
        if ref.seen is None:
            raise TslamError("correlative_search: region='observed' needs a reference with seen")
        fine_seen = np.zeros_like(fine)
        fine_seen[pad : pad + ny, pad : pad + nx] = ref.seen
        inside = _pyramid(fine_seen, top, False)  # fewest observed cells under a block
        lower = _pyramid(fine, top, False) if free is not None else fine[None]
        fine = fine * fine_seen  # contacts read the field only where the reference observed
        upper = _pyramid(fine, top, True)
    elif region == "all":
        upper = _pyramid(fine, top, True)
        lower = _pyramid(fine, top, False) if free is not None else upper[:1]
    else:
        raise TslamError(f"correlative_search: unknown region {region!r}: use all or observed")
    hi_y, hi_x = fine.shape[0] - 1, fine.shape[1] - 1
    rot = geometry.rotation_matrix(thetas)  # (T, 2, 2)

    def base_cells(p):
        q = np.einsum("tab,nb->tna", rot, p) + np.array([x0, y0])
        u = np.floor((q - ref.origin) / res).astype(np.int64) + pad - n_xy
        return np.clip(u[..., 0], 0, hi_x - width), np.clip(u[..., 1], 0, hi_y - width)

    bx, by = base_cells(pts)  # (T, P): cell of each point at offset (0, 0)
    if free is not None:
        fx, fy = base_cells(free)
    else:
        fx = fy = np.zeros((len(thetas), 0), dtype=np.int64)
    n_min = max(1.0, float(min_observed) * len(pts))
    leaf_score, leaf_t, leaf_x, leaf_y, n_eval = _branch_and_bound(
        upper, lower, inside, n_min, bx, by, fx, fy, float(free_weight), n_shift, n_blocks, top,
        bool(runner_up), n_xy, res, thetas, float(distinct_xy), float(distinct_theta),
    )  # fmt: skip
    scores = leaf_score[:n_eval]
    all_poses = np.column_stack([
        x0 + (leaf_x[:n_eval] - n_xy) * res, y0 + (leaf_y[:n_eval] - n_xy) * res,
        thetas[leaf_t[:n_eval]],
    ])  # fmt: skip
    k = int(np.argmax(scores))
    best_score, best_pose = float(scores[k]), all_poses[k].copy()
    i2 = _runner_up(scores, all_poses, k, distinct_xy, distinct_theta)
    if i2 is not None:
        second_score, second_pose = float(scores[i2]), all_poses[i2].copy()
    else:
        second_score, second_pose = -np.inf, np.full(3, np.nan)
    best_pose[2] = geometry.wrap_angle(best_pose[2])
    return SearchResult(
        best_pose, best_score, second_pose, second_score, int(n_eval), len(thetas) * n_shift**2
    )


@numba.njit(cache=True)
def _pyramid(fine, top, take_max):
    """``(top + 1, H, W)``: level ``l`` holds the max (or min) of ``fine`` over the
    ``2^l x 2^l`` block starting at each cell (cells past the edge read 0), by doubling."""
    h_, w_ = fine.shape
    out = np.zeros((top + 1, h_, w_))
    out[0] = fine
    for level in range(1, top + 1):
        h = 1 << (level - 1)
        prev = out[level - 1]
        cur = out[level]
        for iy in range(h_):
            for ix in range(w_):
                v = prev[iy, ix]
                for dy, dx in ((0, h), (h, 0), (h, h)):
                    y, x = iy + dy, ix + dx
                    u = prev[y, x] if (y < h_ and x < w_) else 0.0
                    if take_max:
                        v = max(v, u)
                    else:
                        v = min(v, u)
                cur[iy, ix] = v
    return out


@numba.njit(cache=True, inline="always")
def _block_score(upper, lower, inside, n_min, level, bx, by, fx, fy, t, ox, oy, free_weight):
    """Score (level 0) or bound (level > 0) of the block at shift ``(ox, oy)``, angle ``t``.
    With ``inside`` (region="observed"): the contacts' sum over at least ``n_min`` observed
    contacts (a pose with fewer scores -inf; a block's bound divides by its fewest, at least
    ``n_min``)."""
    acc = 0.0
    for p in range(bx.shape[1]):
        acc += upper[level, by[t, p] + oy, bx[t, p] + ox]
    if inside.shape[0]:
        n_in = 0.0
        for p in range(bx.shape[1]):
            n_in += inside[level, by[t, p] + oy, bx[t, p] + ox]
        if level == 0 and n_in < n_min:
            return -np.inf
        v = acc / max(n_in, n_min)
    else:
        v = acc / bx.shape[1]
    if fx.shape[1]:
        acc = 0.0
        for p in range(fx.shape[1]):
            acc += lower[level, fy[t, p] + oy, fx[t, p] + ox]
        v -= free_weight * acc / fx.shape[1]
    return v


@numba.njit(cache=True, inline="always")
def _is_distinct(t, ox, oy, bt, box, boy, n_xy, res, thetas, dxy, dth):
    dx = (ox - box) * res
    dy = (oy - boy) * res
    d = thetas[t] - thetas[bt]
    d = (d + np.pi) % (2.0 * np.pi) - np.pi
    return math.hypot(dx, dy) >= dxy or abs(d) >= dth


@numba.njit(cache=True)
def _branch_and_bound(
    upper, lower, inside, n_min, bx, by, fx, fy, free_weight, n_shift, n_blocks, top, runner_up, n_xy, res,
    thetas, dxy, dth,
):  # fmt: skip
    """Depth-first branch and bound over blocks (best child first). Returns every scored
    shift ``(scores, t, ox, oy, n)``; a block is split only while its bound beats the best
    score (``runner_up``: the smaller of the best and the best distinct score so far)."""
    n_t = bx.shape[0]
    cap = n_t * n_shift * n_shift
    leaf_s = np.empty(cap)
    leaf_t = np.empty(cap, dtype=np.int64)
    leaf_x = np.empty(cap, dtype=np.int64)
    leaf_y = np.empty(cap, dtype=np.int64)
    n_eval = 0
    size = 1 << top
    n_roots = n_t * n_blocks * n_blocks
    root_b = np.empty(n_roots)
    root_k = np.empty((n_roots, 3), dtype=np.int64)
    r = 0
    for t in range(n_t):
        for by_ in range(n_blocks):
            for bx_ in range(n_blocks):
                oy, ox = by_ * size, bx_ * size
                root_b[r] = _block_score(
                    upper, lower, inside, n_min, top, bx, by, fx, fy, t, ox, oy, free_weight
                )
                root_k[r, 0], root_k[r, 1], root_k[r, 2] = t, ox, oy
                r += 1
    if top == 0:
        for i in range(n_roots):
            leaf_s[i] = root_b[i]
            leaf_t[i], leaf_x[i], leaf_y[i] = root_k[i, 0], root_k[i, 1], root_k[i, 2]
        return leaf_s, leaf_t, leaf_x, leaf_y, n_roots
    stack_cap = n_roots + 4 * (top + 2)
    st_l = np.empty(stack_cap, dtype=np.int64)
    st_k = np.empty((stack_cap, 3), dtype=np.int64)
    st_b = np.empty(stack_cap)
    sp = 0
    for i in np.argsort(root_b, kind="mergesort"):  # ascending: the best root is popped first
        st_l[sp], st_b[sp] = top, root_b[i]
        st_k[sp, 0], st_k[sp, 1], st_k[sp, 2] = root_k[i, 0], root_k[i, 1], root_k[i, 2]
        sp += 1
    best, second = -np.inf, -np.inf
    bt = bxo = byo = -1
    kid_b = np.empty(4)
    kid_k = np.empty((4, 3), dtype=np.int64)
    while sp > 0:
        sp -= 1
        level, b = st_l[sp], st_b[sp]
        t, ox, oy = st_k[sp, 0], st_k[sp, 1], st_k[sp, 2]
        threshold = min(best, second) if runner_up else best
        if not b > threshold:
            continue
        half = 1 << (level - 1)
        n_kids = 0
        for dx in (0, half):
            for dy in (0, half):
                kx, ky = ox + dx, oy + dy
                if kx < n_shift and ky < n_shift:
                    kid_b[n_kids] = _block_score(
                        upper, lower, inside, n_min, level - 1, bx, by, fx, fy, t, kx, ky,
                        free_weight,
                    )  # fmt: skip
                    kid_k[n_kids, 0], kid_k[n_kids, 1], kid_k[n_kids, 2] = t, kx, ky
                    n_kids += 1
        if level - 1 == 0:
            for j in range(n_kids):
                v = kid_b[j]
                kt, kx, ky = kid_k[j, 0], kid_k[j, 1], kid_k[j, 2]
                leaf_s[n_eval], leaf_t[n_eval], leaf_x[n_eval], leaf_y[n_eval] = v, kt, kx, ky
                n_eval += 1
                if v > best:
                    best, bt, bxo, byo = v, kt, kx, ky
                    if runner_up:
                        second = -np.inf
                        for q in range(n_eval):
                            if leaf_s[q] > second and _is_distinct(
                                leaf_t[q], leaf_x[q], leaf_y[q], bt, bxo, byo, n_xy, res,
                                thetas, dxy, dth,
                            ):  # fmt: skip
                                second = leaf_s[q]
                elif (
                    runner_up
                    and v > second
                    and _is_distinct(kt, kx, ky, bt, bxo, byo, n_xy, res, thetas, dxy, dth)
                ):
                    second = v
            continue
        threshold = min(best, second) if runner_up else best
        order = np.argsort(kid_b[:n_kids], kind="mergesort")  # ascending: best on top
        for j in order:
            if kid_b[j] > threshold:
                st_l[sp], st_b[sp] = level - 1, kid_b[j]
                st_k[sp, 0], st_k[sp, 1], st_k[sp, 2] = kid_k[j, 0], kid_k[j, 1], kid_k[j, 2]
                sp += 1
    return leaf_s, leaf_t, leaf_x, leaf_y, n_eval


def _distinct_mask(poses, best, dxy, dth) -> np.ndarray:
    d = np.hypot(poses[:, 0] - best[0], poses[:, 1] - best[1])
    return (d >= dxy) | (np.abs(geometry.wrap_angle(poses[:, 2] - best[2])) >= dth)


def _runner_up(scores, poses, best: int, dxy, dth) -> int | None:
    """Index of the best score among the poses distinct from ``poses[best]``, or None."""
    far = _distinct_mask(poses, poses[best], dxy, dth)
    if not far.any():
        return None
    return int(np.flatnonzero(far)[int(np.argmax(scores[far]))])


def sampled_information(
    ref, pts, initial, pose, search_xy, search_theta, theta_step, xy_step, n_independent,
    min_sigma, max_sigma, region="all", min_observed=0.5,
):  # fmt: skip
    """``(information, covariance)`` from the score over the whole search window (after Olson
    2009): poses on a grid of ``xy_step`` and ``theta_step`` weighted by the likelihood
    ``exp(n_independent * (mean_p log F_p - best))`` (``F`` the field, floored at 3 sigma),
    their covariance about ``pose``. A featureless direction (a wall, along which the match
    slides, turning with its curvature) stays as wide as the window allows, with its coupling
    of turn and slide; ``max_sigma`` bounds it, ``min_sigma`` is added. ``region="observed"``:
    means over the contacts inside what the reference observed; a pose with fewer than
    ``min_observed`` of them inside gets no weight."""
    x0, y0, th0 = np.asarray(initial, dtype=float).reshape(3)
    gx = np.arange(-search_xy, search_xy + 1e-12, xy_step)
    gt = np.arange(-search_theta, search_theta + 1e-12, theta_step)
    th = th0 + gt
    rot = geometry.rotation_matrix(th)
    q = np.einsum("tab,nb->tna", rot, pts)  # (T, P, 2)
    xs, ys = x0 + gx, y0 + gx
    log_field = np.log(np.maximum(ref.field, np.exp(-4.5)))
    seen = np.ones((1, 1), dtype=bool)  # unused unless region="observed"
    if region == "observed":
        if ref.seen is None:
            raise TslamError("sampled_information: region='observed' needs a reference with seen")
        seen = ref.seen
    ell, lik_mean = _window_scores(
        ref.field, log_field, float(ref.origin[0]), float(ref.origin[1]), float(ref.resolution),
        np.ascontiguousarray(q[..., 0]), np.ascontiguousarray(q[..., 1]), xs, ys,
        float(n_independent), -4.5, seen, region == "observed",
        max(1.0, float(min_observed) * len(pts)),
    )  # fmt: skip
    if not np.isfinite(ell).any():  # no pose sees enough of the reference: uniform weights
        ell = np.zeros_like(ell)
    w = np.exp(ell - ell.max())
    w /= w.sum()
    d = np.stack(
        np.broadcast_arrays(
            (xs[None, None, :] - pose[0]),
            (ys[None, :, None] - pose[1]),
            geometry.wrap_angle(th[:, None, None] - pose[2]),
        ),
        -1,
    ).reshape(-1, 3)
    cov = np.einsum("n,na,nb->ab", w.reshape(-1), d, d)
    cov = cov + np.diag(np.asarray(min_sigma, dtype=float) ** 2)
    cap = np.asarray(max_sigma, dtype=float) ** 2
    cov = np.linalg.inv(np.linalg.inv(cov) + np.diag(1.0 / cap))
    cov = 0.5 * (cov + cov.T)
    return np.linalg.inv(cov), cov, d + pose, lik_mean.reshape(-1)


@numba.njit(cache=True)
def _window_scores(
    field, log_field, x0, y0, res, qx, qy, xs, ys, n_independent, log_floor, seen, observed, n_min
):  # fmt: skip
    """For every angle ``t`` (rotated points ``qx[t], qy[t]``) and shift ``(xs[i], ys[j])``:
    ``n_independent`` times the mean of ``log_field`` (the log of the field floored at
    ``exp(log_floor)``; ``log_floor`` off the grid) under the points, and the mean field (0 off
    the grid). Both ``(T, len(ys), len(xs))``. ``observed``: both means over the points inside
    ``seen`` only; fewer than ``n_min`` inside gives ``-inf`` and 0."""
    n_t, n_p = qx.shape
    ny, nx = field.shape
    ell = np.empty((n_t, len(ys), len(xs)))
    mean = np.empty((n_t, len(ys), len(xs)))
    for t in range(n_t):
        for j in range(len(ys)):
            for i in range(len(xs)):
                acc_log = 0.0
                acc = 0.0
                n_in = 0
                for p in range(n_p):
                    ix = int(math.floor((qx[t, p] + xs[i] - x0) / res))
                    iy = int(math.floor((qy[t, p] + ys[j] - y0) / res))
                    if 0 <= ix < nx and 0 <= iy < ny:
                        if observed and not seen[iy, ix]:
                            continue
                        acc += field[iy, ix]
                        acc_log += log_field[iy, ix]
                        n_in += 1
                    elif not observed:
                        acc_log += log_floor
                if not observed:
                    ell[t, j, i] = n_independent * acc_log / n_p
                    mean[t, j, i] = acc / n_p
                elif n_in >= n_min:
                    ell[t, j, i] = n_independent * acc_log / n_in
                    mean[t, j, i] = acc / n_in
                else:
                    ell[t, j, i] = -np.inf
                    mean[t, j, i] = 0.0
    return ell, mean


def grid_ambiguity(poses, scores, dxy, dth) -> tuple[float, np.ndarray]:
    """Best distinct score over the best score on a sampled grid, and the runner-up pose."""
    k = int(np.argmax(scores))
    i = _runner_up(scores, poses, k, dxy, dth)
    if i is None or scores[k] <= 0:
        return 0.0, np.full(3, np.nan)
    return float(max(scores[i], 0.0) / scores[k]), poses[i].copy()
