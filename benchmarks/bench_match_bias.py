"""Is the tactile scan matcher biased? Matches of ground-truth submaps started at the truth, and
the loops the back-end adds on a whole log.

    .venv/bin/python benchmarks/bench_match_bias.py                  # default log, ~25 s
    .venv/bin/python benchmarks/bench_match_bias.py --log shrewbot-arena@7 --gaps 10 20 --no-run

Pairs: keyframes ``k`` (every 5th whisk after the 100th, 150 drawn at random) of a simulated log
and ``j = k - gap``. Source: the contacts (and free points) of whisks ``k-5 .. k`` placed by
*ground truth* in ``k``'s frame; reference: whisks ``j-6 .. j+6`` placed by ground truth in
``j``'s frame, the pose graph's submaps but without odometry error. Each pair is matched
(correlative search, ICP, the back-end's default matcher settings) from the *true* relative
pose, so a perfect matcher returns it. Reported per gap: the error along the line from ``j`` to
``k`` (negative: the match puts ``k`` too close to ``j``), its median and mean, the median error
and the median ratio of measured to true distance.

Then (unless ``--no-run``) the ``graph`` back-end runs on the log with its defaults, and the
loops it added are compared with the truth in the same way, beside the estimate's relative pose
that each match started from (its "guess"). Writes ``benchmarks/results/bench_match_bias.json``.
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


def along_error(measured, truth) -> tuple[np.ndarray, np.ndarray]:
    """Error of ``measured`` relative poses along the true direction, and the distances."""
    dist = np.hypot(truth[:, 0], truth[:, 1])
    e = measured[:, :2] - truth[:, :2]
    return np.sum(e * truth[:, :2], axis=1) / np.maximum(dist, 1e-12), dist


def similarity_scale(estimate, truth) -> float:
    """``s`` of the best ``truth ~ s R estimate + t`` (2-D Umeyama): above 1, the estimate is
    smaller than the truth."""
    a, b = estimate - estimate.mean(0), truth - truth.mean(0)
    u, sv, vt = np.linalg.svd(b.T @ a / len(a))
    d = np.array([1.0, np.sign(np.linalg.det(u @ vt))])
    return float(np.sum(sv * d) / np.mean(np.sum(a * a, axis=1)))


def added_loops(log: str, settings: dict | None = None) -> dict:
    """The loops the back-end adds on ``log`` (defaults, lambda = 1) against the truth."""
    from tslam import geometry
    from tslam.run import run

    r = run(log, "graph", settings or {}, 1.0, seed=0)
    loops = [lp for lp in r.diagnostics["loops"] if lp["status"] == "added"]
    j = np.array([lp["j"] for lp in loops])
    k = np.array([lp["k"] for lp in loops])
    truth = geometry.ominus(r.ground_truth[k], r.ground_truth[j])
    out = {
        "log": log,
        "loops_added": len(loops),
        "omega_smoothed": r.metrics_smoothed["omega"],
        "scale_smoothed": similarity_scale(r.poses_smoothed[:, :2], r.ground_truth[:, :2]),
        "scale_online": similarity_scale(r.poses[:, :2], r.ground_truth[:, :2]),
    }
    for name, rel in (("match", np.array([lp["z"] for lp in loops])),
                      ("guess", np.array([lp["guess"] for lp in loops]))):  # fmt: skip
        along, dist = along_error(rel, truth)
        far = dist > 0.05
        out[name] = {
            "n": int(far.sum()),
            "along_median_m": float(np.median(along[far])),
            "error_median_m": float(np.median(np.hypot(*(rel[:, :2] - truth[:, :2]).T))),
            "ratio_median": float(np.median(np.hypot(*rel[far, :2].T) / dist[far])),
        }
    return out


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--log", default="shrewbot-arena")
    p.add_argument("--gaps", type=int, nargs="+", default=[10, 20, 30])
    p.add_argument("--no-run", action="store_true", help="skip the whole-log back-end run")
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
    if not args.no_run:
        loops = out["added_loops"] = added_loops(args.log, settings)
        print(
            f"{args.log} graph: smoothed Omega {loops['omega_smoothed']:.3f}; truth = s x estimate "
            f"with s {loops['scale_smoothed']:.3f} smoothed, {loops['scale_online']:.3f} online"
        )
        for name in ("match", "guess"):
            v = loops[name]
            print(
                f"{args.log} {loops['loops_added']} added loops, {name:5s}: along median "
                f"{v['along_median_m'] * 100:+.1f} cm, |error| median "
                f"{v['error_median_m'] * 100:.1f} cm, distance ratio {v['ratio_median']:.2f} "
                f"({v['n']} loops over 5 cm)"
            )
    from tslam.report import write_json

    write_json(args.out, out)
    print(f"wrote {args.out}")
    return out


if __name__ == "__main__":
    main()
