"""Pose-graph optimiser benchmark: SE-Sync's optima, and outlier rejection on Olson's Manhattan.

One command: ``.venv/bin/python benchmarks/bench_posegraphs.py`` (``--help`` for options);
writes ``benchmarks/results/bench_posegraphs.json`` and ``bench_posegraphs.png``.

Part 1, optima. ``tslam graph FILE --isotropic`` (:func:`optimize_g2o_file`: SE-Sync's
isotropic weights, LAGO initialisation, Levenberg-Marquardt) on intel, manhattan (M3500),
CSAIL and city10000; ``cost`` against SE-Sync's certified optimum f* (Rosen et al. 2019,
Table 1); the median ``time_s`` over ``--repeats`` runs. Once each also from the odometry
(spanning-tree) initialisation instead of LAGO, to show what LAGO buys.

Part 2, outliers. Olson's Manhattan (3,500 poses, 5,598 edges) with its noise-free ground
truth; 10 % false loop closures (560: random vertex pairs, random relative poses, the
information of a true loop closure; ``with_false_loop_closures``, seed ``--seeds``). ATE RMSE
(after a rigid 2-D alignment, ``tslam.geometry.align_2d``) against the ground truth of:

- ``clean``: LM on the graph without false closures;
- ``robust``: ``tslam graph --robust gnc`` (consistency check, then GNC-TLS on the survivors);
- ``none``: LM on the corrupted graph (from the odometry, at most 100 iterations);
- ``check_only``: the consistency check's optimum alone (first seed only, as the next three);
- ``gnc_only``: our warm-started GNC-TLS alone, from the odometry (odometry known inliers);
- ``dcs``: LM with the dynamic-covariance-scaling kernel (phi = 1) on the loop closures;
- ``gnc_gtsam`` (only with ``--gtsam-gnc``, slow): ``gtsam.GncLMOptimizer`` alone.

Times are wall-clock on a 2-core machine shared with other jobs: inflated, and only ratios
measured in the same run mean much. The load average is recorded.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from tslam import geometry
from tslam.backends.graph_optimizer import PoseGraphOptimizer
from tslam.backends.loop_consistency import consistent_loop_closures
from tslam.graph_file import optimize_g2o_file
from tslam.logs.g2o import read_g2o, with_false_loop_closures, write_g2o
from tslam.logs.tum import read_tum

REPO = Path(__file__).resolve().parents[1]
POSEGRAPH = REPO / "datasets" / "posegraph"
OLSON = POSEGRAPH / "manhattan_ground_truth"
F_STAR = {"intel": 52.35, "manhattan": 6432.0, "CSAIL": 31.70, "city10000": 638.6}


def ate(poses, truth) -> float:
    h = geometry.align_2d(poses[:, :2], truth[:, :2])
    aligned = geometry.apply_alignment(h, poses)
    return float(np.sqrt(np.mean(np.sum((aligned[:, :2] - truth[:, :2]) ** 2, axis=1))))


def optima(repeats: int, progress) -> dict:
    out = {}
    for name, f_star in F_STAR.items():
        path = POSEGRAPH / f"{name}.g2o.bz2"
        runs = [optimize_g2o_file(path, isotropic=True) for _ in range(repeats)]
        progress.update()
        odo = optimize_g2o_file(path, isotropic=True, initial="odometry")
        progress.update()
        r = runs[0]
        out[name] = {
            "n_poses": r["n_poses"],
            "n_edges": r["n_edges"],
            "f_star": f_star,
            "cost": r["cost"],
            "relative_gap": (r["cost"] - f_star) / f_star,
            "chi2": r["chi2"],
            "iterations": r["iterations"],
            "time_s_median": statistics.median(x["time_s"] for x in runs),
            "time_s_runs": [x["time_s"] for x in runs],
            "initial": r["initial"],
            "from_odometry": {
                "cost": odo["cost"],
                "relative_gap": (odo["cost"] - f_star) / f_star,
                "iterations": odo["iterations"],
                "time_s": odo["time_s"],
            },
        }
    return out


def _build(g, robust=None, param=1.0):
    rows = np.searchsorted(g.ids, g.edges)
    odometry = rows[:, 1] == rows[:, 0] + 1
    opt = PoseGraphOptimizer()
    for vid, pose in zip(g.ids, g.poses, strict=True):
        opt.add_variable(int(vid), pose)
    opt.add_prior(int(g.ids[0]), g.poses[0])
    for (i, j), z, info, odo in zip(g.edges, g.measurements, g.information, odometry, strict=True):
        opt.add_factor(
            int(i),
            int(j),
            z,
            information=info,
            known_inlier=bool(odo),
            robust=None if odo else robust,
            robust_param=param,
        )
    opt.initialise("odometry")
    return opt


def _timed(fn):
    t0 = time.perf_counter()
    value = fn()
    return value, time.perf_counter() - t0


def outliers(seeds, gtsam_gnc: bool, progress, folder: Path) -> tuple[dict, dict]:
    clean = read_g2o(OLSON / "manhattanOlson3500.g2o.bz2")
    truth = np.loadtxt(OLSON / "manhattanOlson3500_nodes_groundTruth.dat.bz2")
    res: dict = {"n_poses": clean.n_poses, "n_edges": clean.n_edges, "seeds": {}}
    trajectories = {"truth": truth}
    clean_path = write_g2o(clean, folder / "clean.g2o")
    r, t = _timed(lambda: optimize_g2o_file(clean_path, out=folder / "clean.tum"))
    trajectories["clean"] = read_tum(folder / "clean.tum")[1]
    res["clean"] = {"ate_m": ate(trajectories["clean"], truth), "time_s": r["time_s"]}
    progress.update()
    for n, seed in enumerate(seeds):
        bad, is_false = with_false_loop_closures(clean, 0.1, seed=seed)
        path = write_g2o(bad, folder / f"bad{seed}.g2o")
        row = {"n_false": int(is_false.sum())}
        r = optimize_g2o_file(path, robust="gnc", out=folder / "robust.tum")
        poses = read_tum(folder / "robust.tum")[1]
        row["robust"] = {
            "ate_m": ate(poses, truth),
            "time_s": r["time_s"],
            "n_outliers": r["n_outliers"],
        }
        progress.update()
        row["robust_over_clean"] = row["robust"]["ate_m"] / res["clean"]["ate_m"]
        res["seeds"][str(seed)] = row
        if n > 0:
            continue
        (accepted, poses_c, info), t = _timed(
            lambda bad=bad: consistent_loop_closures(
                bad.ids, bad.edges, bad.measurements, bad.information, bad.poses[0]
            )
        )
        row["check_only"] = {
            "ate_m": ate(poses_c, truth),
            "time_s": t,
            "false_kept": int(np.sum(accepted & is_false)),
            "true_rejected": int(np.sum(~accepted & ~is_false)),
            **info,
        }
        progress.update()
        if n == 0:
            trajectories["robust"] = poses
            opt = _build(bad)
            result, t = _timed(lambda opt=opt: opt.optimize("lm"))
            trajectories["none"] = opt.estimates()[1]
            row["none"] = {
                "ate_m": ate(trajectories["none"], truth),
                "time_s": t,
                "iterations": result.iterations,
            }
            progress.update()
            opt = _build(bad)
            result, t = _timed(lambda opt=opt: opt.optimize("gnc"))
            idx, _, _ = opt.between_factors()
            rejected = result.weights[idx] < 0.5
            row["gnc_only"] = {
                "ate_m": ate(opt.estimates()[1], truth),
                "time_s": t,
                "outer_iterations": result.outer_iterations,
                "false_kept": int(np.sum(~rejected & is_false)),
                "true_rejected": int(np.sum(rejected & ~is_false)),
            }
            progress.update()
            opt = _build(bad, robust="dcs", param=1.0)
            result, t = _timed(lambda opt=opt: opt.optimize("lm"))
            row["dcs"] = {
                "ate_m": ate(opt.estimates()[1], truth),
                "time_s": t,
                "iterations": result.iterations,
            }
            progress.update()
            if gtsam_gnc:
                opt = _build(bad)
                result, t = _timed(
                    lambda opt=opt: opt.optimize("gnc-gtsam", gnc_inner_iterations=100)
                )
                idx, _, _ = opt.between_factors()
                rejected = result.weights[idx] < 0.5
                row["gnc_gtsam"] = {
                    "ate_m": ate(opt.estimates()[1], truth),
                    "time_s": t,
                    "false_kept": int(np.sum(~rejected & is_false)),
                    "true_rejected": int(np.sum(rejected & ~is_false)),
                }
                progress.update()
    return res, trajectories


def figure(trajectories, res, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    truth = trajectories["truth"]
    row = next(iter(res["seeds"].values()))
    fig, axes = plt.subplots(1, 3, figsize=(15, 5.2), sharex=True, sharey=True)
    panels = [
        ("clean", f"no false closures: ATE {res['clean']['ate_m']:.3f} m"),
        ("robust", f"10 % false, robust (check + GNC): ATE {row['robust']['ate_m']:.3f} m"),
        ("none", f"10 % false, plain LM: ATE {row['none']['ate_m']:.2f} m"),
    ]
    for ax, (key, title) in zip(axes, panels, strict=True):
        p = trajectories[key]
        h = geometry.align_2d(p[:, :2], truth[:, :2])
        q = geometry.apply_alignment(h, p)
        ax.plot(truth[:, 0], truth[:, 1], color="0.75", lw=2.5, label="ground truth")
        ax.plot(q[:, 0], q[:, 1], color="C0" if key != "none" else "C3", lw=0.8, label=key)
        ax.set_title(title, fontsize=10)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.legend(loc="lower left", fontsize=8)
    axes[0].set_ylabel("y (m)")
    fig.suptitle("Olson's Manhattan (3,500 poses), estimates aligned to the ground truth")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="runs per graph in part 1")
    parser.add_argument("--seeds", default="0,1,2", help="outlier seeds for the robust runs")
    parser.add_argument("--gtsam-gnc", action="store_true", help="also gtsam's GNC alone (slow)")
    parser.add_argument("--skip-optima", action="store_true")
    parser.add_argument("--skip-outliers", action="store_true")
    parser.add_argument("--out", default=str(REPO / "benchmarks" / "results"))
    args = parser.parse_args(argv)
    from tqdm import tqdm

    seeds = [int(s) for s in args.seeds.split(",")]
    total = (0 if args.skip_optima else 2 * len(F_STAR)) + (
        0 if args.skip_outliers else 1 + len(seeds) + 4 + int(args.gtsam_gnc)
    )
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    report = {"load_average_before": os.getloadavg(), "cpu_count": os.cpu_count()}
    t0 = time.perf_counter()
    with tqdm(total=total, desc="bench_posegraphs") as progress:
        if not args.skip_optima:
            report["optima"] = optima(args.repeats, progress)
        if not args.skip_outliers:
            with tempfile.TemporaryDirectory() as tmp:
                report["outliers"], traj = outliers(seeds, args.gtsam_gnc, progress, Path(tmp))
            figure(traj, report["outliers"], out_dir / "bench_posegraphs.png")
    report["load_average_after"] = os.getloadavg()
    report["wall_s"] = time.perf_counter() - t0
    (out_dir / "bench_posegraphs.json").write_text(json.dumps(report, indent=2) + "\n")
    for name, r in report.get("optima", {}).items():
        print(
            f"{name:10s} cost {r['cost']:10.4f}  f* {r['f_star']:8.2f}  gap {r['relative_gap']:+.2e}"
            f"  chi2 {r['chi2']:10.4f}  it {r['iterations']:2d}  {r['time_s_median']:.2f} s"
            f"  (from odometry: gap {r['from_odometry']['relative_gap']:+.2e})"
        )
    if "outliers" in report:
        o = report["outliers"]
        print(f"clean ATE {o['clean']['ate_m']:.4f} m")
        for seed, row in o["seeds"].items():
            parts = [
                f"{k} {v['ate_m']:.4f} m ({v['time_s']:.1f} s)"
                for k, v in row.items()
                if isinstance(v, dict)
            ]
            print(f"seed {seed}: " + "; ".join(parts))
    print(f"wrote {out_dir / 'bench_posegraphs.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
