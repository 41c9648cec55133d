"""Laser benchmark: dead reckoning, scan matching, ``pf`` and ``graph`` on a CARMEN log, scored on
its reference relations (Kümmerle et al. 2009).

    .venv/bin/python benchmarks/bench_intel.py                 # the full Intel log
    .venv/bin/python benchmarks/bench_intel.py --log my.clf --relations my.relations

Each method runs in its own process pinned to one core (so ``peak_rss_mb`` is that method's
own and the time is one core's), with the settings of ``tslam/data/config/laser.yaml`` (or
``--config``). Writes ``benchmarks/results/bench_<name>.json`` (per method: translational and
rotational relation errors, mean and std, absolute and squared; total time; ms per step; peak
memory; the effective settings), ``bench_<name>.md`` (the table) and ``bench_<name>_maps.png``
(every scan's beam ends placed with each method's poses). The run folders go to
``benchmarks/results/runs_<name>/<method>/``. Nothing here is specific to the Intel log.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results"
METHODS = ("dead-reckoning", "scan-matching", "pf", "graph")
#: Methods whose result depends on the seed.
STOCHASTIC = ("pf",)
ONE_THREAD = dict(
    OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1", NUMBA_NUM_THREADS="1"
)
#: Methods of this benchmark that are not built-in names.
ALIASES = {"scan-matching": "tslam.scan_odometry:ScanMatching"}
#: Published figures on the Intel log (absolute translational error, m, mean and std), and
#: figures measured on this machine by the people who set the issue.
REFERENCES = {
    "intel": [
        ("Kümmerle et al. 2009: scan matching", 0.220, 0.296, None),
        ("Kümmerle et al. 2009: RBPF (GMapping)", 0.070, 0.083, None),
        ("Kümmerle et al. 2009: graph mapping", 0.031, 0.026, None),
        ("GMapping, measured here (issue)", 0.060, 0.067, 62.0),
        ("Karto, measured here (issue)", 0.022, 0.015, 99.0),
    ]
}


def open_laser_source(log, relations=None, config=None, max_steps=None):
    """The :class:`tslam.sources.Source` of a CARMEN log with a laser configuration."""
    from tslam import datasets, laser, sources
    from tslam.logs import carmen
    from tslam.logs import relations as relations_io

    path, shipped = datasets.resolve(log)
    rel_path = relations if relations is not None else shipped
    rel = relations_io.read_relations(rel_path) if rel_path is not None else None
    cfg = laser.load_config(config)
    return sources.laser_source(carmen.read_carmen(path), str(log), rel, max_steps, config=cfg)


def run_one(log, method, out, relations=None, config=None, max_steps=None, seed=0, progress=False):
    """One method on one log, in this process; the run folder is written to ``out``."""
    from tslam import laser, run

    cfg = laser.load_config(config)
    src = open_laser_source(log, relations, config, max_steps)
    settings = cfg.backend_settings(method)
    cpu0 = time.process_time()
    result = run.run(src, ALIASES.get(method, method), settings, seed=seed, progress=progress)
    # CPU seconds of the run (steps, smoothing, scoring): less inflated by other jobs than
    # the wall-clock total_s on a shared machine
    result.timing["cpu_s"] = time.process_time() - cpu0
    result.method = method
    result.save(out)
    return result


def _child(args) -> int:
    try:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    except (AttributeError, OSError):
        pass
    run_one(
        args.log,
        args.single,
        args.out,
        args.relations,
        args.config,
        args.max_steps,
        args.seed,
        progress=not args.quiet,
    )
    return 0


def _row(result) -> dict:
    m = result.metrics_smoothed if result.metrics_smoothed is not None else result.metrics
    row = {
        "trajectory": "smoothed" if result.metrics_smoothed is not None else "online",
        "relations_n": m["relations_n"],
        "relations_skipped": m["relations_skipped"],
    }
    for part, unit in (("trans", "m"), ("rot", "rad")):
        for stat in ("mean", "std"):
            row[f"{part}_abs_{stat}_{unit}"] = m[f"relations_{part}_abs_{stat}_{unit}"]
            row[f"{part}_sq_{stat}_{unit}2"] = m[f"relations_{part}_sq_{stat}_{unit}2"]
    if result.metrics_smoothed is not None:
        row["online_trans_abs_mean_m"] = result.metrics["relations_trans_abs_mean_m"]
    row["total_s"] = result.timing["total_s"]
    row["cpu_s"] = result.timing.get("cpu_s", float("nan"))
    row["ms_per_step_median"] = result.timing["ms_per_step_median"]
    row["ms_per_step_p95"] = result.timing["ms_per_step_p95"]
    row["smoothing_s"] = result.timing["smoothing_s"]
    row["peak_rss_mb"] = result.peak_rss_mb
    row["settings"] = result.settings
    row["diagnostics"] = result.diagnostics
    return row


def table(summary: dict) -> str:
    """The Markdown table of a benchmark summary."""
    deg = 180.0 / np.pi
    lines = [
        f"Relations of `{summary['log']}` ({summary['n_steps']} scans, "
        f"{summary['n_relations']} relations); "
        + (
            "each method in its own process on one core"
            if summary.get("isolated", True)
            else "methods in one process"
        )
        + f", {summary['host_note']}.",
        "",
        "| method | trans. abs (m) | trans. sq (m²) | rot. abs (deg) | rot. sq (deg²) "
        "| total (s) | CPU (s) | ms/scan (median) | peak RSS (MB) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for method, r in summary["methods"].items():
        name = method + (" (smoothed)" if r["trajectory"] == "smoothed" else "")
        lines.append(
            f"| {name} | {r['trans_abs_mean_m']:.4f} ± {r['trans_abs_std_m']:.4f} "
            f"| {r['trans_sq_mean_m2']:.4f} ± {r['trans_sq_std_m2']:.4f} "
            f"| {r['rot_abs_mean_rad'] * deg:.3f} ± {r['rot_abs_std_rad'] * deg:.3f} "
            f"| {r['rot_sq_mean_rad2'] * deg**2:.3f} ± {r['rot_sq_std_rad2'] * deg**2:.3f} "
            f"| {r['total_s']:.1f} | {r['cpu_s']:.1f} | {r['ms_per_step_median']:.2f} "
            f"| {r['peak_rss_mb']:.0f} |"
        )
    for method, r in summary["methods"].items():
        if len(r.get("seeds", [])) > 1:
            each = ", ".join(
                f"seed {x['seed']}: {x['trans_abs_mean_m']:.4f} ± {x['trans_abs_std_m']:.4f} m "
                f"({x['total_s']:.0f} s, CPU {x['cpu_s']:.0f} s)"
                for x in r["seeds"]
            )
            lines += ["", f"{method} is stochastic; the row is its median run of: {each}."]
    refs = REFERENCES.get(summary["name"], [])
    if refs:
        lines += ["", "References (absolute translational error, m):", ""]
        for label, mean, std, secs in refs:
            extra = f", {secs:.0f} s" if secs else ""
            lines.append(f"- {label}: {mean:.3f} ± {std:.3f}{extra}")
    return "\n".join(lines) + "\n"


def point_map(scans, poses, cell: float = 0.05):
    """A histogram ``(ny, nx)`` of every scan's beam ends placed with ``poses``, and its extent
    ``(xmin, xmax, ymin, ymax)``; ``scans`` is the log's :class:`tslam.laser.Scans`."""
    from tslam import geometry

    pts = []
    for i in range(len(poses)):
        ok = scans.returned[i]
        if ok.any():
            ends = geometry.transform_points(scans.laser_in_robot[i], scans.ends[i][ok])
            pts.append(geometry.transform_points(poses[i], ends))
    pts = np.concatenate(pts)
    lo = np.percentile(pts, 0.2, axis=0) - 1.0
    hi = np.percentile(pts, 99.8, axis=0) + 1.0
    nx, ny = (int(v) for v in np.ceil((hi - lo) / cell))
    rng = [[lo[1], hi[1]], [lo[0], hi[0]]]
    h, _, _ = np.histogram2d(pts[:, 1], pts[:, 0], bins=(ny, nx), range=rng)
    return h, (lo[0], hi[0], lo[1], hi[1])


def figure(scans, results: dict, path: Path, title: str) -> Path:
    """One panel per method: beam ends placed with its poses (log density), its path on top."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tslam import geometry

    n = len(results)
    cols = min(n, 2)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(7.5 * cols, 7.0 * rows), squeeze=False)
    for ax, (method, res) in zip(axes.flat, results.items(), strict=False):
        poses = res.poses_smoothed if res.poses_smoothed is not None else res.poses
        # align on the first pose so panels share a frame
        poses = geometry.compose(geometry.inverse(poses[0]), poses)
        h, extent = point_map(scans, poses)
        ax.imshow(
            np.log1p(h), origin="lower", extent=extent, cmap="gray_r", vmax=np.log1p(h).max() * 0.6
        )
        ax.plot(poses[:, 0], poses[:, 1], lw=0.4, color="tab:red", alpha=0.6)
        row = _row(res)
        ax.set_title(
            f"{method}: {row['trans_abs_mean_m']:.3f} ± {row['trans_abs_std_m']:.3f} m, "
            f"{row['total_s']:.0f} s"
        )
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def backend_map_figure(results: dict, path: Path, title: str) -> Path | None:
    """One panel per method that has a map of its own (``pf``, ``graph``): the map's contact
    probability, white free to black occupied."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with_map = {m: r for m, r in results.items() if r.map is not None}
    if not with_map:
        return None
    fig, axes = plt.subplots(1, len(with_map), figsize=(7.5 * len(with_map), 7.0), squeeze=False)
    for ax, (method, res) in zip(axes.flat, with_map.items(), strict=True):
        grid = res.map
        p = np.asarray(grid.probability, float)
        seen = np.flatnonzero(np.abs(p - np.median(p)).sum(0) > 1e-6)
        rows = np.flatnonzero(np.abs(p - np.median(p)).sum(1) > 1e-6)
        ax.imshow(p, origin="lower", extent=grid.extent, cmap="gray_r", vmin=0, vmax=1)
        if len(seen) and len(rows):
            x0, _, y0, _ = grid.extent
            r = grid.resolution
            ax.set_xlim(x0 + r * (seen[0] - 20), x0 + r * (seen[-1] + 20))
            ax.set_ylim(y0 + r * (rows[0] - 20), y0 + r * (rows[-1] + 20))
        ax.set_title(f"{method}: its own map ({grid.resolution * 100:.0f} cm cells)")
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def bench(
    log="intel",
    relations=None,
    methods=METHODS,
    config=None,
    out_dir: Path = RESULTS,
    name: str | None = None,
    max_steps: int | None = None,
    seed: int = 0,
    progress: bool = True,
    isolate: bool = True,
    n_seeds: int = 1,
) -> dict:
    """Run every method, score, write JSON, table, figure. With ``isolate`` each method runs in
    its own process pinned to one core (its own peak memory and one core's time); without, in
    this process (quicker to start; memory is then the process's peak so far). Stochastic
    methods (``pf``) run with ``n_seeds`` seeds from ``seed``; their row is the median run."""
    from tslam.run import RunResult

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    name = name or Path(str(log)).name.split(".")[0]
    results = {}
    wall = {}
    # run folders (tens of MB) go beside the results, or to the ignored out/ for the defaults
    runs_root = (
        (REPO / "out" / f"bench_{name}_runs") if out_dir == RESULTS else out_dir / f"runs_{name}"
    )
    per_seed: dict[str, list] = {}
    for method in methods:
        seeds = list(range(seed, seed + n_seeds)) if method in STOCHASTIC else [seed]
        runs = []
        for sd in seeds:
            run_dir = runs_root / (method if sd == seed else f"{method}-seed{sd}")
            t0 = time.perf_counter()
            if isolate:
                cmd = [sys.executable, str(Path(__file__).resolve()), "--single", method]
                cmd += ["--log", str(log), "--out", str(run_dir), "--seed", str(sd)]
                for flag, value in (
                    ("--relations", relations),
                    ("--config", config),
                    ("--max-steps", max_steps),
                ):
                    if value is not None:
                        cmd += [flag, str(value)]
                if not progress:
                    cmd.append("--quiet")
                subprocess.run(cmd, check=True, env=dict(os.environ, **ONE_THREAD))
            else:
                run_one(log, method, run_dir, relations, config, max_steps, sd)
            res = RunResult.load(run_dir)
            runs.append((sd, res, time.perf_counter() - t0))
            if progress:
                r = _row(res)
                print(
                    f"{method:>15} seed {sd}: {r['trans_abs_mean_m']:.4f} ± "
                    f"{r['trans_abs_std_m']:.4f} m, {r['rot_abs_mean_rad']:.4f} rad, "
                    f"{r['total_s']:.1f} s, {r['peak_rss_mb']:.0f} MB"
                )
        # the method's row and figure: its median run over the seeds (the only run, mostly)
        order = sorted(runs, key=lambda r: _row(r[1])["trans_abs_mean_m"])
        _, results[method], wall[method] = order[(len(order) - 1) // 2]
        per_seed[method] = [
            {
                "seed": sd,
                **{k: v for k, v in _row(res).items() if k not in ("settings", "diagnostics")},
            }
            for sd, res, _ in runs
        ]
    from tslam import datasets, laser, sources
    from tslam.logs import carmen
    from tslam.logs import relations as relations_io
    from tslam.run import jsonable

    path, shipped = datasets.resolve(log)
    rel_path = relations if relations is not None else shipped
    clog = carmen.read_carmen(path)
    cfg = laser.load_config(config)
    rel = relations_io.read_relations(rel_path) if rel_path is not None else None
    src = sources.laser_source(clog, str(log), rel, max_steps, config=cfg)
    scans = laser.Scans(clog, cfg.front_end, src.n_steps)
    load = os.getloadavg()[0]
    summary = {
        "name": name,
        "log": str(log),
        "n_steps": src.n_steps,
        "n_relations": 0 if src.relations is None else len(src.relations),
        "seed": seed,
        "config": str(config) if config else "tslam/data/config/laser.yaml (packaged)",
        "host_note": f"{os.cpu_count()} cores shared with other jobs (load {load:.1f})",
        "isolated": isolate,
        "methods": {},
    }
    for method, res in results.items():
        summary["methods"][method] = _row(res) | {
            "wall_s_with_loading": wall[method],
            "seed": int(res.seed),
            "seeds": per_seed[method],
        }
    (out_dir / f"bench_{name}.json").write_text(
        json.dumps(jsonable(summary, nonfinite=None), indent=2) + "\n"
    )
    (out_dir / f"bench_{name}.md").write_text(table(summary))
    figure(
        scans,
        results,
        out_dir / f"bench_{name}_maps.png",
        f"{name}: beam ends placed by each method",
    )
    backend_map_figure(
        results, out_dir / f"bench_{name}_backend_maps.png", f"{name}: the back-ends' own maps"
    )
    return json.loads(json.dumps(jsonable(summary, nonfinite=None)))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--log", default="intel", help="a CARMEN log or a dataset name (default intel)")
    p.add_argument("--relations", help="its relations file (default: the one beside it)")
    p.add_argument("--config", help="a laser configuration (default: the packaged laser.yaml)")
    p.add_argument("--methods", default=",".join(METHODS))
    p.add_argument("--max-steps", type=int)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seeds", type=int, default=3, help="seeds of the particle filter")
    p.add_argument("--out", help="results folder (default benchmarks/results)")
    p.add_argument("--name", help="result name (default: the log's)")
    p.add_argument("--single", help=argparse.SUPPRESS)
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    if args.single:
        return _child(args)
    summary = bench(
        args.log,
        args.relations,
        tuple(args.methods.split(",")),
        args.config,
        Path(args.out) if args.out else RESULTS,
        args.name,
        args.max_steps,
        args.seed,
        progress=not args.quiet,
        n_seeds=args.seeds,
    )
    print(table(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
