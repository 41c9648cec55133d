"""ICP refinement on real whisker submaps: our 2-D point-to-line and point-to-point ICP against
open3d's ``registration_icp`` (points with z = 0), side by side on the same pairs.

Pairs: keyframes of the default log (``shrewbot-arena``, lambda = 1) at least 30 whisks apart
whose true positions are within 0.15 m. Source: the contacts of 6 whisks placed by odometry in
the keyframe's frame; reference: the contacts of 13 whisks about the older keyframe placed by
ground truth. Every method starts from the same correlative-search pose (window +-0.15 m,
+-0.3 rad around the truth perturbed by (0.05, -0.05, 0.15)); errors are against the true
relative pose. Also timed: the correlative search itself.

    .venv/bin/python benchmarks/bench_scan_matching.py     # writes results/bench_scan_matching.json
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from tslam import geometry, sources
from tslam import matching as sm
from tslam.matching.icp import icp_open3d

OUT = Path(__file__).resolve().parent / "results" / "bench_scan_matching.json"


def submap(steps, poses, centre, start, stop):
    pts = []
    for i in range(max(start, 0), min(stop, len(steps))):
        rel = geometry.ominus(poses[i], poses[centre])
        pts.append(geometry.transform_points(rel, steps[i].contacts))
    return sm.voxel_downsample(np.concatenate(pts), 0.005)


def pairs(gt, n_pairs, rng):
    keyframes = np.arange(0, len(gt), 5)
    out = []
    for k in rng.permutation(keyframes[keyframes > 100]):
        old = keyframes[keyframes <= k - 30]
        d = np.linalg.norm(gt[old, :2] - gt[k, :2], axis=1)
        if d.min() < 0.15:
            out.append((int(old[np.argmin(d)]), int(k)))
        if len(out) == n_pairs:
            break
    return out


def main(n_pairs: int = 80) -> dict:
    src = sources.open_source("shrewbot-arena", 1.0)
    steps = list(src.steps())
    gt, dr = src.ground_truth, src.input_poses
    rng = np.random.default_rng(0)
    methods = {
        "search only": None,
        "own point-to-line": lambda r, p, x: sm.icp.icp(r, p, x, "point-to-line", 0.04, 30),
        "own point-to-point": lambda r, p, x: sm.icp.icp(r, p, x, "point-to-point", 0.04, 30),
        "open3d point-to-point": lambda r, p, x: icp_open3d(r, p, x, "point-to-point", 0.04),
        "open3d point-to-plane": lambda r, p, x: icp_open3d(r, p, x, "point-to-plane", 0.04),
    }
    err = {m: [] for m in methods}
    times = {m: [] for m in methods}
    n_used = 0
    for j, k in pairs(gt, n_pairs, rng):
        source = submap(steps, dr, k, k - 5, k + 1)
        if len(source) < 20:
            continue
        ref = sm.Reference.build(submap(steps, gt, j, j - 6, j + 7), 0.01, 0.02, margin=0.3)
        truth = geometry.ominus(gt[k], gt[j])
        guess = geometry.compose(truth, [0.05, -0.05, 0.15])
        t0 = time.perf_counter()
        search = sm.SearchOptions(search_xy=0.15, search_theta=0.3, levels=3)
        found = sm.correlative_search(ref, source, guess, options=search, runner_up=False)
        times["search only"].append(time.perf_counter() - t0)
        n_used += 1
        for name, fn in methods.items():
            if fn is None:
                pose = found.pose
            else:
                t0 = time.perf_counter()
                pose = fn(ref, source, found.pose).pose
                times[name].append(time.perf_counter() - t0)
            e = geometry.ominus(pose, truth)
            err[name].append((np.hypot(e[0], e[1]), abs(e[2])))
    summary = {"n_pairs": n_used, "methods": {}}
    for name in methods:
        a = np.asarray(err[name])
        summary["methods"][name] = {
            "trans_err_median_m": float(np.median(a[:, 0])),
            "trans_err_p90_m": float(np.percentile(a[:, 0], 90)),
            "rot_err_median_rad": float(np.median(a[:, 1])),
            "rot_err_p90_rad": float(np.percentile(a[:, 1], 90)),
            "time_median_ms": float(np.median(times[name]) * 1e3),
        }
    return summary


if __name__ == "__main__":
    result = main(int(sys.argv[1]) if len(sys.argv) > 1 else 80)
    from tslam.report import write_json

    write_json(OUT, result)
    print(f"{result['n_pairs']} submap pairs of the default log")
    print(f"{'method':24s} {'trans med':>10s} {'p90':>8s} {'rot med':>9s} {'p90':>8s} {'ms':>7s}")
    for name, m in result["methods"].items():
        print(
            f"{name:24s} {m['trans_err_median_m']:10.4f} {m['trans_err_p90_m']:8.4f} "
            f"{m['rot_err_median_rad']:9.4f} {m['rot_err_p90_rad']:8.4f} {m['time_median_ms']:7.2f}"
        )
    print(f"wrote {OUT}")
