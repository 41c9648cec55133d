"""How well a laser log's scans agree with each other at a set of poses, with no reference.

A map drawn from wrong poses contradicts itself: where a loop was missed, one side of the
building is drawn twice, and the beams of one visit pass through the walls another visit drew.
:func:`free_space_contradiction` counts exactly that. On a grid of ``cell`` metres, every beam
end adds a *hit* to its cell and every cell the beam crossed before it (sampled every ``cell``
from the laser to ``stop`` short of the end) a *pass*. The figure is

    C = sum_c min(hits_c, passes_c) / sum_c hits_c,

the share of beam ends that land where as many beams went through: under 1 % for one scan (a
beam grazing a corner, ``tests/test_scan_consistency.py``), and on real logs well above 0 even
for a good map (people, glass, doors that open). Lower is more consistent, and only comparisons
on one log mean anything (``benchmarks/results/bench_laser.md`` has each log's figures). It needs neither relations nor ground truth, so
it scores a log that has none, and it ranks poses as relation errors do where both exist
(``benchmarks/sweeps/laser.yaml``'s tables give both).
"""

from __future__ import annotations

import numpy as np

from tslam import geometry
from tslam.errors import TslamError

__all__ = ["free_space_contradiction"]


def free_space_contradiction(
    ends,
    returned,
    laser_poses,
    cell: float = 0.1,
    scan_stride: int = 2,
    beam_stride: int = 2,
    max_range: float = 15.0,
    stop: float = 0.3,
    chunk: int = 256,
) -> float:
    """``C`` (module doc) of scans at poses.

    ``ends (N, B, 2)``: each beam's end in its laser's frame; ``returned (N, B)``: the beam hit
    something; ``laser_poses (N, 3)``: the laser's world pose of each scan (robot pose (+) mount).
    Every ``scan_stride``-th scan and ``beam_stride``-th beam is used, returns within
    ``max_range`` metres; a beam's passes stop ``stop`` metres short of its end (a wall's own
    thickness in cells and the range noise are no contradiction). Returns NaN only if no beam
    returned."""
    ends = np.asarray(ends, dtype=float)
    returned = np.asarray(returned, dtype=bool)
    poses = np.asarray(laser_poses, dtype=float).reshape(-1, 3)
    if ends.ndim != 3 or ends.shape[:2] != returned.shape or len(poses) != len(ends):
        raise TslamError(
            f"free_space_contradiction: shapes {ends.shape}, {returned.shape}, {poses.shape}"
        )
    if not (cell > 0 and max_range > 0):
        raise TslamError("free_space_contradiction: cell and max_range must be positive")
    idx = np.arange(0, len(ends), max(1, int(scan_stride)))
    beams = np.arange(0, ends.shape[1], max(1, int(beam_stride)))
    hits_xy, pass_xy = [], []
    steps = np.arange(cell, max_range, cell)
    for start in range(0, len(idx), chunk):
        sel = idx[start : start + chunk]
        e = ends[sel][:, beams]
        ok = returned[sel][:, beams]
        rng = np.hypot(e[..., 0], e[..., 1])
        ok &= rng <= max_range
        if not ok.any():
            continue
        scan, beam = np.nonzero(ok)
        local = e[scan, beam]
        world = _apply(poses[sel][scan], local)
        hits_xy.append(world)
        r = rng[scan, beam]
        take = steps[None, :] <= (r - stop)[:, None]
        k, s = np.nonzero(take)
        along = local[k] * (steps[s] / r[k])[:, None]
        pass_xy.append(_apply(poses[sel][scan[k]], along))
    if not hits_xy:
        return float("nan")
    hits = np.concatenate(hits_xy)
    passes = np.concatenate(pass_xy) if pass_xy else np.zeros((0, 2))
    lo = hits.min(0) - max_range
    h = _cell_counts(hits, lo, cell)
    p = _cell_counts(passes, lo, cell)
    keys = np.union1d(h[0], p[0])
    hc = np.zeros(len(keys))
    pc = np.zeros(len(keys))
    hc[np.searchsorted(keys, h[0])] = h[1]
    pc[np.searchsorted(keys, p[0])] = p[1]
    return float(np.minimum(hc, pc).sum() / hc.sum())


def _apply(poses, points) -> np.ndarray:
    """Each point ``(M, 2)`` moved by its own pose ``(M, 3)``."""
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    x, y = points[:, 0], points[:, 1]
    return np.stack([c * x - s * y + poses[:, 0], s * x + c * y + poses[:, 1]], -1)


def _cell_counts(points, lo, cell):
    """``(unique cell keys, counts)`` of points on the grid from ``lo``."""
    ij = np.floor((points - lo) / cell).astype(np.int64)
    keys = ij[:, 0] * 1_000_003 + ij[:, 1]
    return np.unique(keys, return_counts=True)


def laser_world_poses(robot_poses, laser_in_robot) -> np.ndarray:
    """The laser's world pose of each scan, ``robot pose (+) mount``."""
    return geometry.compose(np.asarray(robot_poses, float), np.asarray(laser_in_robot, float))
