"""Is the tactile scan matcher biased? Matches of ground-truth submaps started at the truth.

    .venv/bin/python benchmarks/bench_match_bias.py                  # default log, ~25 s
    .venv/bin/python benchmarks/bench_match_bias.py --log shrewbot-arena@7 --gaps 10 20

Pairs: keyframes ``k`` (every 5th whisk after the 100th, 150 drawn at random) of a simulated log
and ``j = k - gap``. Source: the contacts (and free points) of whisks ``k-5 .. k`` placed by
*ground truth* in ``k``'s frame; reference: whisks ``j-6 .. j+6`` placed by ground truth in
``j``'s frame, the pose graph's submaps but without odometry error. Each pair is matched
(correlative search, ICP, the back-end's default matcher settings) from the *true* relative
pose, so a perfect matcher returns it. Reported per gap: the error along the line from ``j`` to
``k`` (negative: the match puts ``k`` too close to ``j``), its median and mean, the median error
and the median ratio of measured to true distance. A probe of one component (the matcher, no
back-end run), so a script; the loops the ``graph`` back-end adds on a whole log, against the
truth, are the sweep ``benchmarks/sweeps/graph_loops.yaml``. Writes
``benchmarks/results/bench_match_bias.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent / "results" / "bench_match_bias.json"


def submap(steps, poses, centre, start, stop, contact_voxel, free_voxel):
    from tslam import geometry
    from tslam import matching as sm

    c, f = [], []
    for i in range(max(start, 0), min(stop, len(steps))):
        rel = geometry.ominus(poses[i], poses[centre])
        c.append(geometry.transform_points(rel, steps[i].contacts))
        f.append(geometry.transform_points(rel, steps[i].free))
    return (
        sm.voxel_downsample(np.concatenate(c), contact_voxel),
        sm.voxel_downsample(np.concatenate(f), free_voxel),
    )


def measure(log: str, gap: int, settings: dict | None = None, n_pairs: int = 150) -> dict:
    from tslam import geometry, sources
    from tslam import matching as sm
    from tslam.backends.pose_graph import Settings

    s = Settings(**(settings or {}))
    src = sources.open_source(log, 1.0)
    steps, gt = list(src.steps()), src.ground_truth
    rng = np.random.default_rng(0)
    along, errors, ratios = [], [], []
    for k in rng.permutation(np.arange(100, len(gt), 5))[:n_pairs]:
        j = int(k) - gap
        truth = geometry.ominus(gt[k], gt[j])
        dist = float(np.hypot(*truth[:2]))
        if dist < 0.05:
            continue
        vox = (s.submap_voxel_m, s.free_voxel_m)
        ref_c, ref_f = submap(steps, gt, j, j - s.reference_steps, j + s.reference_steps + 1, *vox)
        src_c, src_f = submap(steps, gt, k, k - s.submap_steps + 1, k + 1, *vox)
        if len(ref_c) < s.min_submap_points or len(src_c) < s.min_submap_points:
            continue
        ref = sm.Reference.build(
            ref_c, s.field_resolution_m, s.field_sigma_m, margin=s.search_xy_max_m,
            observed=ref_f if s.match_region == "observed" else None,
            observed_radius=s.observed_radius_m,
        )  # fmt: skip
        r = sm.match(
            ref, src_c, truth, free_points=src_f,
            search=sm.SearchOptions(
                search_xy=0.12, search_theta=0.3, free_weight=s.free_weight,
                levels=s.search_levels, region=s.match_region,
                min_observed=s.min_observed_fraction,
            ),
            icp_options=sm.IcpOptions(method=s.icp_method, max_distance=s.icp_max_distance_m),
            information=sm.InformationOptions(
                method=s.match_covariance, independent_points=s.independent_points,
                min_sigma=s.match_min_sigma,
            ),
        )  # fmt: skip
        e = r.pose[:2] - truth[:2]
        along.append(float(e @ truth[:2] / dist))
        errors.append(float(np.hypot(*e)))
        ratios.append(float(np.hypot(*r.pose[:2]) / dist))
    return {
        "log": log, "gap": gap, "n_pairs": len(along),
        "along_median_m": float(np.median(along)), "along_mean_m": float(np.mean(along)),
        "error_median_m": float(np.median(errors)), "ratio_median": float(np.median(ratios)),
    }  # fmt: skip


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--log", default="shrewbot-arena")
    p.add_argument("--gaps", type=int, nargs="+", default=[10, 20, 30])
    p.add_argument("--settings", default="{}", help="graph settings as JSON (submaps, matcher)")
    p.add_argument("--out", type=Path, default=OUT)
    args = p.parse_args(argv)
    settings = json.loads(args.settings)
    rows = []
    for gap in args.gaps:
        row = measure(args.log, gap, settings)
        rows.append(row)
        print(
            f"{args.log} ground-truth submaps, gap {gap:2d}: {row['n_pairs']} pairs, along "
            f"median {row['along_median_m'] * 100:+.1f} cm (mean {row['along_mean_m'] * 100:+.1f}),"
            f" |error| median {row['error_median_m'] * 100:.1f} cm, distance ratio "
            f"{row['ratio_median']:.2f}",
            flush=True,
        )
    out = {
        "what": "matcher bias on ground-truth submaps, started at the truth",
        "settings": settings,
        "rows": rows,
    }
    from tslam.report import write_json

    write_json(args.out, out)
    print(f"wrote {args.out}")
    return out


if __name__ == "__main__":
    main()
