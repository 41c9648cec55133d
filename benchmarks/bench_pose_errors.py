"""tslam's APE and RPE against evo's on the Intel log's 13,631 poses, side by side.

    .venv/bin/python benchmarks/bench_pose_errors.py

The trajectories: the dead reckoning of the Intel log's odometry (the input) against the
particle filter's estimate on it (laser.yaml's settings, seed 0). Each metric is computed by
both libraries on the same associated poses (evo through tslam/evo_adapter.py, including its
time association, as ``evo_rpe`` does it), timed as the best of 3, and their statistics
compared. The headline is RPE over all pairs 1 m of travel apart. Writes
``benchmarks/results/bench_pose_errors.json``.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parents[1] / "benchmarks" / "results"
NAMES = ("rmse", "mean", "median", "std", "min", "max")


def best_of(fn, repeats: int = 3) -> tuple[float, object]:
    best, out = np.inf, None
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - start)
    return best, out


def main() -> int:
    from tslam import evo_adapter, pose_errors
    from tslam.run import run

    logging.basicConfig(level=logging.ERROR)
    result = run("intel", "pf", seed=0)
    t, ref, est = result.t, result.odometry, result.poses
    print(f"intel: {len(t)} poses; pf seed 0 against the dead reckoning of its input")
    cases = {
        "rpe_all_pairs_1m": (
            lambda: evo_adapter.rpe(t, ref, t, est, 1.0, "m", all_pairs=True),
            lambda: pose_errors.statistics(
                pose_errors.rpe(*pose_errors.associate(t, ref, t, est)[:2], 1.0, "m", True)[0]
            ),
        ),
        "rpe_consecutive_1m": (
            lambda: evo_adapter.rpe(t, ref, t, est, 1.0, "m"),
            lambda: pose_errors.statistics(
                pose_errors.rpe(*pose_errors.associate(t, ref, t, est)[:2], 1.0, "m")[0]
            ),
        ),
        "rpe_all_pairs_10_frames": (
            lambda: evo_adapter.rpe(t, ref, t, est, 10, "frames", all_pairs=True),
            lambda: pose_errors.statistics(
                pose_errors.rpe(*pose_errors.associate(t, ref, t, est)[:2], 10, "frames", True)[0]
            ),
        ),
        "ape_se2": (
            lambda: evo_adapter.ape(t, ref, t, est),
            lambda: pose_errors.statistics(
                pose_errors.ape(*pose_errors.associate(t, ref, t, est)[:2], "se2")
            ),
        ),
    }
    r, _ = evo_adapter.evo_alignment(t, ref, t, est)
    out = {"n_poses": int(len(t)), "evo_alignment_r22": float(r[2, 2]), "cases": {}}
    for name, (theirs, ours) in cases.items():
        evo_s, evo_stats = best_of(theirs)
        own_s, own_stats = best_of(ours)
        diff = max(abs(evo_stats[k] - own_stats[k]) for k in NAMES)
        out["cases"][name] = {
            "evo_s": evo_s, "tslam_s": own_s, "speedup": evo_s / own_s,
            "largest_difference": diff, "evo": evo_stats, "tslam": own_stats,
        }  # fmt: skip
        print(f"{name:26s} evo {evo_s * 1e3:8.1f} ms  tslam {own_s * 1e3:7.1f} ms  "
              f"x{evo_s / own_s:6.1f}  largest difference {diff:.1e}  rmse {own_stats['rmse']:.4f}")  # fmt: skip
    path = RESULTS / "bench_pose_errors.json"
    path.write_text(json.dumps(out, indent=2, sort_keys=True) + "\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
