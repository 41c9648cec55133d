"""Reference relations (Kümmerle et al. 2009, "On measuring the accuracy of SLAM algorithms").

A relation ``(t1, t2, delta*)`` says how the robot moved between two instants: ``delta*`` is the
pose at ``t2`` in the frame of the pose at ``t1``, i.e. ``Psi[t2] (-) Psi[t1]``
(:func:`tslam.geometry.ominus`). The relation metrics in :mod:`tslam.metrics` compare it with
the same quantity from an estimated trajectory.

File format (the one of the Freiburg SLAM benchmark, e.g. ``intel.relations``): one relation a
line, ``t1 t2 x y z roll pitch yaw``, seconds, metres and radians; lines starting with ``#`` are
comments and blank lines are skipped. tslam is planar: reading keeps ``x``, ``y`` and ``yaw``
(``z``, ``roll`` and ``pitch`` are dropped), writing puts zeros there.

For simulated logs, :func:`relations_from_ground_truth` makes relations from the true poses.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tslam.errors import FormatError, TslamError, read_text
from tslam.geometry import ominus, wrap_angle
from tslam.logs.tum import _parse_row

__all__ = ["Relations", "read_relations", "relations_from_ground_truth", "write_relations"]

logger = logging.getLogger(__name__)

FIELDS = ("t1", "t2", "x", "y", "z", "roll", "pitch", "yaw")


@dataclass
class Relations:
    """``M`` relations: times ``t1 (M,)`` and ``t2 (M,)`` (seconds) and ``delta (M, 3)``.

    ``delta[m] = (x, y, yaw)`` is the pose at ``t2[m]`` in the frame of the pose at ``t1[m]``
    (metres, metres, radians, yaw wrapped to [-pi, pi)).
    """

    t1: np.ndarray
    t2: np.ndarray
    delta: np.ndarray

    def __post_init__(self):
        self.t1 = np.asarray(self.t1, dtype=float).reshape(-1)
        self.t2 = np.asarray(self.t2, dtype=float).reshape(-1)
        self.delta = np.array(self.delta, dtype=float).reshape(-1, 3)
        m = len(self.t1)
        if len(self.t2) != m or len(self.delta) != m:
            raise TslamError(
                f"Relations: t1 has {m} rows, t2 {len(self.t2)}, delta {len(self.delta)}"
            )
        self.delta[:, 2] = wrap_angle(self.delta[:, 2])

    def __len__(self) -> int:
        return len(self.t1)


def read_relations(path: str | Path) -> Relations:
    """Read a relations file (``t1 t2 x y z roll pitch yaw`` a line, ``#`` comments).

    Raises :class:`FormatError` with the line number for a malformed line (as
    :func:`tslam.logs.tum.read_tum`: finite ASCII numbers below 1e154, UTF-8 text), and for a
    file without any relation or that cannot be read.
    """
    path = Path(path)
    text = read_text(path, "relations file")
    rows = []
    n_3d = 0
    for line_no, line in enumerate(text.split("\n"), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        row = _parse_row(path, line_no, stripped, FIELDS)
        n_3d += any(v != 0.0 for v in row[4:7])
        rows.append(row)
    if not rows:
        raise FormatError(path, "no relations in the file")
    if n_3d:
        logger.warning("%s: %d relations have a non-zero z, roll or pitch; dropped", path, n_3d)
    a = np.array(rows, dtype=float)
    return Relations(a[:, 0], a[:, 1], a[:, [2, 3, 7]])


def write_relations(path: str | Path, rel: Relations, header: str | None = None) -> Path:
    """Write relations as ``t1 t2 x y 0 0 0 yaw`` lines, values in ``repr`` (exact) form."""
    path = Path(path)
    lines = [f"# {text}" for text in (header.splitlines() if header else [])]
    lines.append("# " + " ".join(FIELDS))
    for t1, t2, (x, y, yaw) in zip(rel.t1, rel.t2, rel.delta, strict=True):
        values = (t1, t2, x, y, 0.0, 0.0, 0.0, yaw)
        lines.append(" ".join(repr(float(v)) for v in values))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def _first_at_least(values: np.ndarray, start: np.ndarray, threshold: float) -> np.ndarray:
    """For each anchor index ``i`` in ``start``: the first ``j > i`` with
    ``values[j] - values[i] >= threshold`` (``values`` non-decreasing), or -1 if none."""
    j = np.searchsorted(values, values[start] + threshold, side="left")
    j = np.maximum(j, start + 1)
    return np.where(j < len(values), j, -1)


def relations_from_ground_truth(
    t,
    poses,
    stride: int = 10,
    lags_s=(10.0,),
    distances_m=(1.0,),
    n_random: int = 100,
    rng: np.random.Generator | None = None,
) -> Relations:
    """Reference relations for a simulated log, from its ground-truth poses.

    ``t (N,)`` seconds (increasing) and ``poses (N, 3)`` world-frame ground truth. Every
    ``stride``-th pose is an anchor ``i``; it is paired with

    - for each lag in ``lags_s``: the first later pose at least that many seconds after it,
    - for each distance in ``distances_m``: the first later pose at least that far along the
      travelled path (the sum of step lengths, so a robot turning on the spot adds nothing),

    which are Kümmerle's *local* relations (the motion over a short stretch, where odometry
    drift is small and a good SLAM method must be precise); and ``n_random`` pairs ``i < j``
    drawn uniformly from all poses by ``rng``, which are *global* relations (they test the
    consistency of the whole trajectory, as loop closures do). Anchors without a later pose that
    far are skipped. Duplicate pairs are dropped; the result is sorted by ``(t1, t2)``.

    Deterministic: ``rng`` defaults to ``numpy.random.default_rng(0)``; pass a generator to
    draw other random pairs. Returns :class:`Relations` with ``delta = Psi[j] (-) Psi[i]``.
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    n = len(t)
    if len(poses) != n:
        raise TslamError(f"relations_from_ground_truth: {n} timestamps for {len(poses)} poses")
    if n < 2:
        raise TslamError("relations_from_ground_truth: need at least 2 poses")
    if np.any(np.diff(t) <= 0):
        raise TslamError("relations_from_ground_truth: timestamps must increase")
    if stride < 1:
        raise TslamError(f"relations_from_ground_truth: stride must be >= 1, got {stride}")
    rng = np.random.default_rng(0) if rng is None else rng

    anchors = np.arange(0, n, stride)
    path_length = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(poses[:, :2], axis=0).T))])
    pairs = []
    for values, thresholds in ((t, lags_s), (path_length, distances_m)):
        for threshold in thresholds:
            if threshold <= 0:
                raise TslamError("relations_from_ground_truth: lags and distances must be > 0")
            j = _first_at_least(values, anchors, float(threshold))
            keep = j >= 0
            pairs.append(np.stack([anchors[keep], j[keep]], -1))
    if n_random > 0:
        a = rng.integers(0, n, size=(n_random, 2))
        a = a[a[:, 0] != a[:, 1]]
        pairs.append(np.sort(a, axis=1))
    ij = np.unique(np.concatenate(pairs).reshape(-1, 2), axis=0)
    i, j = ij[:, 0], ij[:, 1]
    return Relations(t[i], t[j], ominus(poses[j], poses[i]))
