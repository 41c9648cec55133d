"""Statistics of a whisker log: how much it touches, where it goes, how its odometry errs.

:func:`log_statistics` returns a flat dict (JSON-able: numbers and lists of numbers). Keys:

- ``n_whisks``, ``n_whiskers``, ``duration_s``, ``whisk_period_s`` (median period).
- ``contact_fraction``: the share of (whisk, whisker) pairs that report a contact.
- ``whisks_with_contact_fraction``: the share of whisks in which at least one whisker reports a
  contact; ``contacts_per_whisk_mean``, ``contacts_per_whisk_median``.
- ``longest_deprivation_whisks``: the longest run of consecutive whisks with no contact at all
  (the paper's "sensory deprivation", section IV).
- With ground truth (``pose_gt``):
  ``head_translation_m`` and ``head_rotation_deg``: ``[median, mean, p95, max]`` over the
  per-whisk increments (the head motion between whisks);
  ``path_length_m``; ``turn_in_place_fraction``: the share of increments that move the head
  less than a millimetre (it only turns, or stays); the odometry fit of the paper's section II-E
  (:func:`tslam.odometry.fit_odometry_model`): ``odometry_gain``, ``odometry_sigma`` and
  ``odometry_relative_sigma``, each ``[x, y, theta]`` (our channels: x forward, y left);
  ``odometry_aligned_error_m``: the mean position error of the dead-reckoned corrected
  odometry after the rigid alignment to the truth (the paper's ``E^IN*`` at ``lambda = 1``,
  1.26 m on its dataset);
  ``contact_error_m``: ``[median, p95]`` distance from the estimated contact (the tip) to the
  true contact, over real (not spurious) reported contacts.
- With ground truth and the arena in ``meta["arena"]`` (simulated logs):
  ``arena_visited_fraction``: the share of the arena's free ``VISIT_CELL_M`` (0.1 m) cells that
  the head origin (the nose) entered, the path between whisks sampled every centimetre;
  ``arena_swept_fraction``: the share of those cells that some swept tip point reached;
  ``head_min_clearance_m``: the smallest clearance of the head's footprint circles from solid
  space over all whisk poses (negative would mean the head entered an obstacle).
- From a simulated log's ``meta``: ``odometry_gain_generating``,
  ``odometry_relative_sigma_generating``, ``missed_contacts``, ``spurious_contacts``.

Documented ranges (:data:`DEFAULT_RANGES`) for the default dataset (``shrewbot-arena``: the
shrewbot array, tactile attention, 2857 whisks, seed 2013, checked by ``tests/test_stats.py``);
they hold for seeds 0-4 too (measured values in ``docs/simulator.md``):

=================================  ================  ============================================
statistic                          range             why
=================================  ================  ============================================
contact_fraction                   0.50 - 0.85       attention brings the nose to what it touched,
                                                     so most whiskers touch on most whisks
whisks_with_contact_fraction       0.85 - 1.00       a few whisks in open floor while exploring
contacts_per_whisk_mean            9 - 15.5          18 whiskers times ``contact_fraction``
arena_visited_fraction             0.30 - 0.80       wall-hugging with forays across the floor
head_translation_m median          0.01 - 0.08       small orients; at most 0.15 m (the limit)
head_translation_m max             <= 0.15           ``MotionLimits.max_translation_m``
head_rotation_deg median           20 - 60           orients towards lateral contacts
head_rotation_deg max              <= 60             ``MotionLimits.max_rotation_deg``
turn_in_place_fraction             0.15 - 0.50       pressed against a surface, the head can
                                                     only turn towards the next target
head_min_clearance_m               >= 0              the head never enters an obstacle
odometry_gain                      generating +- 2 % (1.05, 0.93, 0.92)
odometry_relative_sigma            0.063 - 0.077,    the paper's 7 %, 9 %, 4 % (x, y, theta)
                                   0.081 - 0.099,
                                   0.036 - 0.044
odometry_aligned_error_m           0.4 - 3.0         the paper's 1.26 m (section III-A)
contact_error_m median             0.0005 - 0.03     a wall is touched by the tip (estimate =
                                                     contact up to the angle noise); shafts on
                                                     corners and cylinders fall short of the tip
=================================  ================  ============================================

:func:`check_ranges` lists the statistics outside those ranges.
"""

from __future__ import annotations

import numpy as np

from tslam import geometry, odometry

VISIT_CELL_M = 0.1

#: Ranges of the default dataset's statistics (see the module docstring): key -> (low, high),
#: or key -> list of (low, high) per element for list-valued statistics, ``None`` for no bound
#: on an element.
DEFAULT_RANGES: dict = {
    "contact_fraction": (0.50, 0.85),
    "whisks_with_contact_fraction": (0.85, 1.00),
    "contacts_per_whisk_mean": (9.0, 15.5),
    "arena_visited_fraction": (0.30, 0.80),
    "head_translation_m": [(0.01, 0.08), None, None, (0.0, 0.15 + 1e-9)],
    "head_rotation_deg": [(20.0, 60.0), None, None, (0.0, 60.0 + 1e-6)],
    "turn_in_place_fraction": (0.15, 0.50),
    "head_min_clearance_m": (0.0, np.inf),
    "odometry_gain": [
        (1.05 * 0.98, 1.05 * 1.02),
        (0.93 * 0.98, 0.93 * 1.02),
        (0.92 * 0.98, 0.92 * 1.02),
    ],
    "odometry_relative_sigma": [(0.063, 0.077), (0.081, 0.099), (0.036, 0.044)],
    "odometry_aligned_error_m": (0.4, 3.0),
    "contact_error_m": [(0.0005, 0.03), None],
}


def _summary(x) -> list[float]:
    x = np.asarray(x, float)
    if len(x) == 0:
        return [float("nan")] * 4
    return [float(np.median(x)), float(x.mean()), float(np.percentile(x, 95)), float(x.max())]


def _longest_run(mask) -> int:
    best = run = 0
    for m in np.asarray(mask, bool):
        run = run + 1 if m else 0
        best = max(best, run)
    return best


def _cells(points, cell: float) -> set:
    idx = np.floor(np.asarray(points, float).reshape(-1, 2) / cell).astype(np.int64)
    return set(map(tuple, np.unique(idx, axis=0)))


def _dense_path(poses, step_m: float = 0.01) -> np.ndarray:
    """Head positions ``(M, 2)`` along the straight segments between consecutive poses."""
    p = np.asarray(poses, float)[:, :2]
    if len(p) < 2:
        return p
    seg = np.diff(p, axis=0)
    n = np.maximum(1, np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / step_m).astype(int))
    rows = [p[:1]]
    for a, d, k in zip(p[:-1], seg, n, strict=True):
        f = (np.arange(1, k + 1) / k)[:, None]
        rows.append(a + f * d)
    return np.concatenate(rows)


def log_statistics(log) -> dict:
    """Statistics of a :class:`tslam.logs.whisker.WhiskerLog`; see the module docstring."""
    contact = np.asarray(log.contact, bool)
    per_whisk = contact.sum(1)
    out: dict = {
        "n_whisks": int(log.n_whisks),
        "n_whiskers": int(log.n_whiskers),
        "duration_s": float(
            log.t[-1] - log.t[0] + (np.median(np.diff(log.t)) if len(log.t) > 1 else 0.0)
        ),
        "whisk_period_s": float(np.median(np.diff(log.t))) if len(log.t) > 1 else float("nan"),
        "contact_fraction": float(contact.mean()),
        "whisks_with_contact_fraction": float((per_whisk > 0).mean()),
        "contacts_per_whisk_mean": float(per_whisk.mean()),
        "contacts_per_whisk_median": float(np.median(per_whisk)),
        "longest_deprivation_whisks": _longest_run(per_whisk == 0),
    }
    meta = log.meta or {}
    if log.pose_gt is not None:
        inc = odometry.increments(log.pose_gt)[1:]
        trans = np.hypot(inc[:, 0], inc[:, 1])
        out["head_translation_m"] = _summary(trans)
        out["head_rotation_deg"] = _summary(np.degrees(np.abs(inc[:, 2])))
        out["path_length_m"] = float(trans.sum())
        out["turn_in_place_fraction"] = float(np.mean(trans < 0.001))
        if len(inc) >= 3:
            fit = odometry.fit_odometry_model(log.odom_raw, odometry.increments(log.pose_gt))
            out["odometry_gain"] = fit.gain.tolist()
            out["odometry_sigma"] = fit.sigma.tolist()
            out["odometry_relative_sigma"] = fit.relative_sigma.tolist()
            dead = odometry.dead_reckoning(log.pose_gt[0], fit.corrected(log.odom_raw))
            h = geometry.align_2d(dead[:, :2], log.pose_gt[:, :2])
            aligned = geometry.apply_alignment(h, dead)
            out["odometry_aligned_error_m"] = float(
                np.mean(np.hypot(*(aligned[:, :2] - log.pose_gt[:, :2]).T))
            )
        if log.contact_true is not None:
            spurious = np.zeros_like(contact)
            for n, i in meta.get("sensor_events", {}).get("spurious", []):
                spurious[n, i] = True
            real = contact & ~spurious & np.isfinite(log.contact_true[..., 0])
            err = np.hypot(*(log.contact_est[real] - log.contact_true[real]).T)
            out["contact_error_m"] = (
                [float(np.median(err)), float(np.percentile(err, 95))]
                if len(err)
                else [float("nan")] * 2
            )
        if "arena" in meta:
            out.update(_arena_statistics(log, meta))
    model = meta.get("odometry_model")
    if model:
        out["odometry_gain_generating"] = list(model["gain"])
        out["odometry_relative_sigma_generating"] = list(model["relative_sigma"])
    events = meta.get("sensor_events")
    if events:
        out["missed_contacts"] = len(events.get("missed", []))
        out["spurious_contacts"] = len(events.get("spurious", []))
    return out


def _arena_statistics(log, meta) -> dict:
    from tslam.robot import physics
    from tslam.robot.arena import Arena

    arena = Arena.from_dict(meta["arena"], "meta['arena']")
    origin = np.array(arena.bounds[0::2])  # the grid of free_cells starts at (xmin, ymin)
    free = _cells(arena.free_cells(VISIT_CELL_M) - origin, VISIT_CELL_M)
    visited = _cells(_dense_path(log.pose_gt) - origin, VISIT_CELL_M) & free
    tips = geometry.transform_points(
        log.pose_gt[:, None, :], log.sweep_tips.reshape(log.n_whisks, -1, 2)
    )
    swept = _cells(tips - origin, VISIT_CELL_M) & free
    circles = physics.footprint(log.array)
    centres = geometry.transform_points(log.pose_gt[:, None, :], circles[:, :2])
    # In chunks of whisks: a map's world has thousands of edges, each point is tested on all.
    clearance = np.concatenate(
        [
            arena.clearance(c) - circles[:, 2]
            for c in np.array_split(centres, -(-len(centres) // 64))
        ]
    )
    return {
        "arena_visited_fraction": len(visited) / len(free),
        "arena_swept_fraction": len(swept) / len(free),
        "head_min_clearance_m": float(clearance.min()),
    }


def check_ranges(stats: dict, ranges: dict = DEFAULT_RANGES) -> list[str]:
    """The statistics outside ``ranges``, one message each (empty when all are inside); a
    statistic missing from ``stats`` is reported too."""
    bad = []
    for key, want in ranges.items():
        if key not in stats:
            bad.append(f"{key}: missing")
            continue
        value = stats[key]
        if isinstance(want, tuple):
            pairs = [(key, value, want)]
        else:
            pairs = [
                (f"{key}[{i}]", v, w) for i, (v, w) in enumerate(zip(value, want, strict=True))
            ]
        for name, v, w in pairs:
            if w is not None and not (w[0] <= v <= w[1]):
                bad.append(f"{name} = {v:.4g} outside [{w[0]:.4g}, {w[1]:.4g}]")
    return bad


def format_statistics(stats: dict) -> str:
    """The statistics as aligned ``key value`` lines, numbers to 4 significant digits."""

    def fmt(v):
        if isinstance(v, list):
            return "[" + ", ".join(fmt(x) for x in v) + "]"
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    return "\n".join(f"{key:36s} {fmt(stats[key])}" for key in sorted(stats))
