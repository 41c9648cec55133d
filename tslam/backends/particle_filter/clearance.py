"""The shaft (clearance) model of localisation: the likelihood of the whiskers' shaft points in
the true geometry's signed distance (``localisation_model=clearance``), its numba kernel and the
table of its swept-point term."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numba
import numpy as np

if TYPE_CHECKING:
    from tslam.backends.particle_filter.model import Model
    from tslam.backends.particle_filter.settings import Settings


#: Cells of :func:`free_term_table` per ``free_sigma_m``, and its reach in ``free_sigma_m``.
FREE_TABLE_CELLS_PER_SIGMA = 1024
FREE_TABLE_REACH_SIGMAS = 8.5


def free_term_table(free_sigma: float, free_floor: float) -> tuple[np.ndarray, float, float]:
    """The clearance model's swept-point term ``g(d) = log(free_floor + (1 - free_floor)
    Phi(d / free_sigma))`` tabulated for the kernels: ``(values, start, step)`` with
    ``values[j] = g(start + j step)`` over ``d`` in +-``FREE_TABLE_REACH_SIGMAS`` sigmas,
    ``FREE_TABLE_CELLS_PER_SIGMA`` cells per sigma. Between nodes the filter interpolates
    linearly (:func:`free_term`; error under 1e-6 nats for floors of 0.001 and more, 8e-8
    at 0.1: a test), beyond them it takes the end values (there ``Phi`` is 1, or under
    1e-17: the end value is ``log(free_floor)`` to 1e-14 relative at a floor of 0.001). It
    replaces an ``erfc`` and a ``log`` per shaft point, three quarters of the model's time.
    ``free_floor = 0`` has no lower limit: an empty table, and the exact ``log Phi`` is used."""
    if free_floor <= 0:
        return np.zeros(0), 0.0, 1.0
    from scipy.special import ndtr

    step = free_sigma / FREE_TABLE_CELLS_PER_SIGMA
    n = 2 * int(FREE_TABLE_REACH_SIGMAS * FREE_TABLE_CELLS_PER_SIGMA) + 1
    start = -(n // 2) * step
    d = start + step * np.arange(n)
    return np.log(free_floor + (1.0 - free_floor) * ndtr(d / free_sigma)), float(start), step


@numba.njit(cache=True, inline="always")
def free_term(d: float, table: np.ndarray, start: float, step: float) -> float:
    """:func:`free_term_table`'s ``g(d)``: linear between its nodes, its end values beyond."""
    u = (d - start) / step
    last = table.shape[0] - 1
    if u <= 0.0:
        return table[0]
    if u >= last:
        return table[last]
    j = int(u)
    return table[j] + (u - j) * (table[j + 1] - table[j])


_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


@numba.njit(cache=True, inline="always")
def _log_ndtr(x: float) -> float:
    """``log Phi(x)`` to double precision: ``erfc`` in the middle, ``log1p`` of the small upper
    tail, and the asymptotic series ``-x^2/2 - log(-x sqrt(2 pi)) + log(1 - 1/x^2 + 3/x^4 ...)``
    below -20 (where ``erfc`` underflows; the series' next term is under 1e-10 there)."""
    if x > 0.0:
        return math.log1p(-0.5 * math.erfc(x / math.sqrt(2.0)))
    if x > -20.0:
        return math.log(0.5 * math.erfc(-x / math.sqrt(2.0)))
    r = 1.0 / (x * x)
    series = 1.0 - r * (1.0 - 3.0 * r * (1.0 - 5.0 * r * (1.0 - 7.0 * r * (1.0 - 9.0 * r))))
    return -0.5 * x * x - math.log(-x) - _LOG_SQRT_2PI + math.log(series)


@numba.njit(cache=True, inline="always")
def _logaddexp(a: float, b: float) -> float:
    if a == -np.inf:
        return b
    if b == -np.inf:
        return a
    top = max(a, b)
    return top + math.log1p(math.exp(-abs(a - b)))


@numba.njit(cache=True)
def _clearance_kernel(
    poses, pts, swept, hit, pressed, values, ox, oy, res, free_sigma, free_floor, table,
    table_start, table_step, contact_sigma, log_contact_floor, free_weight,
):  # fmt: skip
    """:func:`clearance_log_likelihood` for every particle: ``(N,)``."""
    n, nw, ns, nf = poses.shape[0], pts.shape[0], pts.shape[1], pts.shape[2]
    ny, nx = values.shape
    out = np.empty(n)
    for i in range(n):
        c, sn = math.cos(poses[i, 2]), math.sin(poses[i, 2])
        free_sum, contact_sum = 0.0, 0.0
        for w in range(nw):
            for a in range(ns):
                nearest = np.inf
                contact = hit[w] and a == ns - 1
                for f in range(nf):
                    hx, hy = pts[w, a, f, 0], pts[w, a, f, 1]
                    fx = (poses[i, 0] + c * hx - sn * hy - ox) / res - 0.5
                    fy = (poses[i, 1] + sn * hx + c * hy - oy) / res - 0.5
                    ix = min(max(int(math.floor(fx)), 0), nx - 2)
                    iy = min(max(int(math.floor(fy)), 0), ny - 2)
                    ax = min(max(fx - ix, 0.0), 1.0)
                    ay = min(max(fy - iy, 0.0), 1.0)
                    d = (
                        values[iy, ix] * (1 - ax) * (1 - ay)
                        + values[iy, ix + 1] * ax * (1 - ay)
                        + values[iy + 1, ix] * (1 - ax) * ay
                        + values[iy + 1, ix + 1] * ax * ay
                    )
                    if swept[w, a] and table.shape[0] > 0:  # free_floor > 0: tabulated
                        free_sum += free_term(d, table, table_start, table_step)
                    elif swept[w, a] and free_floor > 0.0:  # one erfc and one log
                        phi = 0.5 * math.erfc(-d / (free_sigma * math.sqrt(2.0)))
                        free_sum += math.log(free_floor + (1.0 - free_floor) * phi)
                    elif swept[w, a]:
                        free_sum += _log_ndtr(d / free_sigma)
                    if contact:  # the touching shaft's nearest approach
                        nearest = min(nearest, d)
                if contact:  # a pressed shaft may be in the surface: only a gap counts
                    z = (max(nearest, 0.0) if pressed[w] else nearest) / contact_sigma
                    contact_sum += _logaddexp(log_contact_floor, -0.5 * z * z)
        out[i] = free_weight * free_sum + contact_sum
    return out


def clearance_log_likelihood(
    s: Settings,
    m: Model,
    poses: np.ndarray,
    pts: np.ndarray,
    swept: np.ndarray,
    hit: np.ndarray,
    pressed: np.ndarray,
) -> np.ndarray:
    """The clearance model's log-likelihood ``(N,)`` of shaft points ``pts`` ``(W, S, F, 2)``
    (:func:`shaft_points`) seen from ``poses``: each point read in the true geometry's signed
    distance (bilinear between the four nearest cell centres, clamped at the edges); a swept
    point is free with probability ``Phi(d / free_sigma)`` floored by ``free_floor``, its log
    read from :func:`free_term_table` (``tabulate_free_term=False``, or a floor of 0: computed
    exactly), summed and
    times the free weight; each touching whisker's nearest approach along its shaft at contact,
    ``min_F d``, scores ``log(contact_floor + exp(-min^2 / 2 contact_sigma^2))``, where for a
    ``pressed`` whisker ``min`` is ``max(min_F d, 0)`` (in the surface is as good as on it)."""

    def log0(x: float) -> float:
        return math.log(x) if x > 0 else -math.inf

    spec = m.clearance_spec
    return _clearance_kernel(
        np.ascontiguousarray(poses, dtype=float), np.ascontiguousarray(pts, dtype=float),
        np.ascontiguousarray(swept), np.ascontiguousarray(hit), np.ascontiguousarray(pressed),
        m.clearance,
        spec.origin[0], spec.origin[1], spec.resolution, s.free_sigma_m, s.free_floor,
        m.free_table, m.free_table_start, m.free_table_step, s.contact_sigma_m,
        log0(s.contact_floor), m.free_weight,
    )  # fmt: skip
