"""Real-log benchmark: dead reckoning, scan matching, ``pf`` and ``graph`` on CARMEN logs, each
scored on its reference relations (Kümmerle et al. 2009) where it has them, and on every log by
what needs no reference: the loop closures found, accepted and rejected (and why), their
residuals after smoothing, and the map's free-space contradiction (``tslam.scan_consistency``).

    .venv/bin/python benchmarks/bench_laser.py                       # intel, mit-csail, fr-clinic
    .venv/bin/python benchmarks/bench_laser.py --log my.clf other.clf.bz2
    .venv/bin/python benchmarks/bench_laser.py --summarise          # the tables, from the stored logs

A log is a path or a shipped name; its relations are the file beside it (``my.relations`` for
``my.clf.bz2``) or the shipped ones. Each method runs in its own process pinned to one core (so
``peak_rss_mb`` is that method's own and the time is one core's), with the settings of
``tslam/data/config/laser.yaml`` (or ``--config``). Writes into ``benchmarks/results`` (or
``--out``): ``bench_<name>.json`` (per log and method: the relation errors, mean and std,
absolute and squared; the loops; the contradiction; CPU and wall time; ms per step; peak
memory; the effective settings), ``bench_<name>.md`` (the tables) and, per log,
``bench_<name>_<log>_maps.png`` (every scan's beam ends placed with each method's poses, zoomed
to the map) and ``bench_<name>_<log>_backend_maps.png`` (the back-ends' own maps); ``<name>``
is ``laser`` for several logs, else the log's. The run folders go to ``out/bench_<log>_runs/``.
Tuning and evaluation: every laser setting was chosen on Intel; the other logs only check them
(``docs/real_data.md``).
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
#: The logs of the default run: Intel (the tuning log, with relations) and two check logs.
DEFAULT_LOGS = ("intel", "mit-csail", "fr-clinic")
#: Methods whose result depends on the seed.
STOCHASTIC = ("pf",)
ONE_THREAD = dict(
    OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1", NUMBA_NUM_THREADS="1"
)
#: Methods of this benchmark that are not built-in names.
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
    result = run.run(src, method, settings, seed=seed, progress=progress)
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


def _row(result, scans=None) -> dict:
    """A method's figures: relation errors (NaN without relations), loops, timing, memory and,
    given the log's ``scans``, the free-space contradiction of its poses."""
    m = result.metrics_smoothed if result.metrics_smoothed is not None else result.metrics
    row = {
        "trajectory": "smoothed" if result.metrics_smoothed is not None else "online",
        "relations_n": m.get("relations_n", 0),
        "relations_skipped": m.get("relations_skipped", 0),
    }
    for part, unit in (("trans", "m"), ("rot", "rad")):
        for stat in ("mean", "std", "max"):
            row[f"{part}_abs_{stat}_{unit}"] = _number(m.get(f"relations_{part}_abs_{stat}_{unit}"))
        for stat in ("mean", "std"):
            row[f"{part}_sq_{stat}_{unit}2"] = _number(m.get(f"relations_{part}_sq_{stat}_{unit}2"))
    if result.metrics_smoothed is not None:
        row["online_trans_abs_mean_m"] = _number(result.metrics.get("relations_trans_abs_mean_m"))
    row["total_s"] = result.timing["total_s"]
    row["cpu_s"] = result.timing.get("cpu_s", float("nan"))
    row["ms_per_step_median"] = result.timing["ms_per_step_median"]
    row["ms_per_step_p95"] = result.timing["ms_per_step_p95"]
    row["smoothing_s"] = result.timing["smoothing_s"]
    row["peak_rss_mb"] = result.peak_rss_mb
    row |= loop_figures(result)
    if scans is not None:
        row["contradiction"] = contradiction(scans, _poses(result))
    row["settings"] = result.settings
    row["diagnostics"] = result.diagnostics
    return row


def _number(value) -> float:
    return float("nan") if value is None else float(value)


def _poses(result):
    return result.poses_smoothed if result.poses_smoothed is not None else result.poses


def loop_figures(result) -> dict:
    """The graph's loops: tried, added, rejected (by reason), and the added loops' residuals
    at the output poses (translation m, rotation rad: how far the map bent them)."""
    d = result.diagnostics or {}
    if "loops" not in d:
        return {}
    from tslam import geometry

    poses = _poses(result)
    res_t, res_r = [], []
    for lp in d["loops"]:
        if lp["status"] == "added":
            e = geometry.ominus(
                geometry.ominus(poses[lp["k"]], poses[lp["j"]]), np.asarray(lp["z"])
            )
            res_t.append(float(np.hypot(e[0], e[1])))
            res_r.append(abs(float(e[2])))
    return {
        "loops_tried": d.get("n_matches", len(d["loops"])),
        "loops_added": d.get("loops_added", 0),
        # ambiguous matches added because another keyframe's loop singled out their best peak
        "loops_agreed": sum(lp["reason"] == "agreed" for lp in d["loops"]),
        "loops_rejected": d.get("loops_rejected", 0),
        "loops_rejected_by": d.get("rejected_by", {}),
        "loop_residual_median_m": float(np.median(res_t)) if res_t else float("nan"),
        "loop_residual_max_m": float(np.max(res_t)) if res_t else float("nan"),
        "loop_residual_max_rad": float(np.max(res_r)) if res_r else float("nan"),
    }


def contradiction(scans, poses) -> float:
    """``tslam.scan_consistency.free_space_contradiction`` of the log's scans at ``poses``."""
    from tslam import scan_consistency

    laser_poses = scan_consistency.laser_world_poses(poses, scans.laser_in_robot[: len(poses)])
    n = len(poses)
    return scan_consistency.free_space_contradiction(
        scans.ends[:n], scans.returned[:n], laser_poses
    )


def _cell(value, fmt: str, scale: float = 1.0) -> str:
    return "–" if value is None or not np.isfinite(value) else format(value * scale, fmt)


def table(summary: dict) -> str:
    """The Markdown table of one log's summary."""
    deg = 180.0 / np.pi
    scored = summary["n_relations"] > 0
    lines = [
        f"`{summary['log']}`: {summary['n_steps']} scans, "
        + (f"{summary['n_relations']} relations" if scored else "no relations")
        + "; "
        + (
            "each method in its own process on one core"
            if summary.get("isolated", True)
            else "methods in one process"
        )
        + f", {summary['host_note']}. Contradiction: the share of beam ends where as many "
        "beams passed (tslam.scan_consistency; lower is more consistent).",
        "",
        "| method | trans. abs (m) | trans. max (m) | trans. sq (m²) | rot. abs (deg) "
        "| contradiction | loops added / tried | loop residual median / max (m) "
        "| CPU (s) | ms/scan (median) | peak RSS (MB) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for method, r in summary["methods"].items():
        name = method + (" (smoothed)" if r["trajectory"] == "smoothed" else "")
        loops = f"{r['loops_added']} / {r['loops_tried']}" if "loops_added" in r else "–"
        resid = (
            f"{_cell(r['loop_residual_median_m'], '.3f')} / {_cell(r['loop_residual_max_m'], '.3f')}"
            if "loops_added" in r
            else "–"
        )
        lines.append(
            f"| {name} | {_cell(r['trans_abs_mean_m'], '.4f')} ± {_cell(r['trans_abs_std_m'], '.4f')} "
            f"| {_cell(r['trans_abs_max_m'], '.3f')} "
            f"| {_cell(r['trans_sq_mean_m2'], '.4f')} ± {_cell(r['trans_sq_std_m2'], '.4f')} "
            f"| {_cell(r['rot_abs_mean_rad'], '.3f', deg)} ± {_cell(r['rot_abs_std_rad'], '.3f', deg)} "
            f"| {_cell(r.get('contradiction'), '.3f')} | {loops} | {resid} "
            f"| {r['cpu_s']:.1f} | {r['ms_per_step_median']:.2f} | {r['peak_rss_mb']:.0f} |"
        )
    for method, r in summary["methods"].items():
        if "loops_rejected_by" in r and r["loops_rejected_by"]:
            why = ", ".join(f"{k} {v}" for k, v in sorted(r["loops_rejected_by"].items()))
            agreed = r.get("loops_agreed", 0)
            held = f" ({agreed} of the added were ambiguous and agreed)" if agreed else ""
            lines += ["", f"{method}: loops rejected by {why}{held}."]
    for method, r in summary["methods"].items():
        if len(r.get("seeds", [])) > 1:
            each = ", ".join(
                f"seed {x['seed']}: {_cell(x['trans_abs_mean_m'], '.4f')} m, "
                f"contradiction {_cell(x.get('contradiction'), '.3f')} (CPU {x['cpu_s']:.0f} s)"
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
        scored = np.isfinite(row["trans_abs_mean_m"])
        error = (
            f"{row['trans_abs_mean_m']:.3f} ± {row['trans_abs_std_m']:.3f} m, " if scored else ""
        )
        ax.set_title(f"{method}: {error}CPU {row['cpu_s']:.0f} s")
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
    from tslam import datasets, laser, sources
    from tslam.logs import carmen
    from tslam.logs import relations as relations_io
    from tslam.run import RunResult, jsonable

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    name = name or log_name(log)
    results = {}
    wall = {}
    # run folders (tens of MB) go beside the results, or to the ignored out/ for the defaults
    runs_root = (
        (REPO / "out" / f"bench_{name}_runs") if out_dir == RESULTS else out_dir / f"runs_{name}"
    )
    per_seed: dict[str, list] = {}
    all_runs: dict[str, list] = {}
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
                row = _row(res)
                print(
                    f"{name}: {method:>15} seed {sd}: {_cell(row['trans_abs_mean_m'], '.4f')} m, "
                    f"CPU {row['cpu_s']:.1f} s, {row['peak_rss_mb']:.0f} MB"
                )
        all_runs[method] = runs
    # The log's scans only now: a child started later would inherit this process's peak RSS
    # (Linux keeps ru_maxrss across exec), and the scans of a long log take a gigabyte.
    path, shipped = datasets.resolve(log)
    rel_path = relations if relations is not None else shipped
    clog = carmen.read_carmen(path)
    cfg = laser.load_config(config)
    rel = relations_io.read_relations(rel_path) if rel_path is not None else None
    src = sources.laser_source(clog, str(log), rel, max_steps, config=cfg)
    scans = laser.Scans(clog, cfg.front_end, src.n_steps)
    # a stochastic method's row is its median run: by relation error, else by contradiction
    rank = "trans_abs_mean_m" if rel is not None else "contradiction"
    for method, runs in all_runs.items():
        rows = [(sd, res, wall_s, _row(res, scans)) for sd, res, wall_s in runs]
        order = sorted(rows, key=lambda r: r[3][rank])
        _, results[method], wall[method], _ = order[(len(order) - 1) // 2]
        per_seed[method] = [
            {"seed": sd, **{k: v for k, v in row.items() if k not in ("settings", "diagnostics")}}
            for sd, _, _, row in rows
        ]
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
        summary["methods"][method] = _row(res, scans) | {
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
        f"{name}: every scan's beam ends placed by each method (the output poses: smoothed "
        "where the method smooths), zoomed to the map",
    )
    backend_map_figure(
        results, out_dir / f"bench_{name}_backend_maps.png", f"{name}: the back-ends' own maps"
    )
    return json.loads(json.dumps(jsonable(summary, nonfinite=None)))


def log_name(log) -> str:
    """A short name for a log: ``fr-clinic_robotlaser`` for ``.../fr-clinic_robotlaser.clf.bz2``."""
    return Path(str(log)).name.split(".")[0]


def overview(summaries: list[dict]) -> str:
    """One row per log and method: the figures that compare across buildings."""
    lines = [
        "| log | method | trans. abs (m) | trans. max (m) | contradiction | loops added / tried "
        "| CPU (s) | peak RSS (MB) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for summary in summaries:
        for method, r in summary["methods"].items():
            loops = f"{r['loops_added']} / {r['loops_tried']}" if "loops_added" in r else "–"
            lines.append(
                f"| {summary['name']} | {method} | {_cell(r['trans_abs_mean_m'], '.4f')} "
                f"| {_cell(r['trans_abs_max_m'], '.3f')} | {_cell(r.get('contradiction'), '.3f')} "
                f"| {loops} | {r['cpu_s']:.1f} | {r['peak_rss_mb']:.0f} |"
            )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--log", nargs="+", default=list(DEFAULT_LOGS),
        help="CARMEN logs or dataset names (default: %(default)s)",
    )  # fmt: skip
    p.add_argument("--relations", help="one log's relations file (default: the one beside it)")
    p.add_argument("--config", help="a laser configuration (default: the packaged laser.yaml)")
    p.add_argument("--methods", default=",".join(METHODS), help="(default: %(default)s)")
    p.add_argument("--max-steps", type=int, help="only the first scans of each log")
    p.add_argument("--seed", type=int, default=0, help="(default: %(default)s)")
    p.add_argument(
        "--seeds", type=int, default=3, help="seeds of the particle filter (default: %(default)s)"
    )
    p.add_argument("--out", help="results folder (default benchmarks/results)")
    p.add_argument("--name", help="result name (default: laser for several logs, else the log's)")
    p.add_argument(
        "--summarise",
        action="store_true",
        help="only write the tables across the logs from their stored bench_<log>.json",
    )
    p.add_argument("--single", help=argparse.SUPPRESS)
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    if args.single:
        args.log = args.log[0]
        return _child(args)
    if args.relations is not None and len(args.log) > 1:
        p.error("--relations names one log's relations: give one --log")
    out = Path(args.out) if args.out else RESULTS
    if len(args.log) == 1 and not args.summarise:
        summary = bench(
            args.log[0],
            args.relations,
            tuple(args.methods.split(",")),
            args.config,
            out,
            args.name,
            args.max_steps,
            args.seed,
            progress=not args.quiet,
            n_seeds=args.seeds,
        )
        print(table(summary))
        return 0
    if not args.summarise:
        # one process per log: a child inherits its parent's resident memory as its peak, and
        # a log's scans stay resident in the process that read them
        for log in args.log:
            cmd = [sys.executable, str(Path(__file__).resolve()), "--log", str(log)]
            cmd += ["--methods", args.methods, "--seed", str(args.seed), "--seeds", str(args.seeds)]
            for flag, value in (
                ("--config", args.config), ("--max-steps", args.max_steps), ("--out", args.out),
            ):  # fmt: skip
                if value is not None:
                    cmd += [flag, str(value)]
            if args.quiet:
                cmd.append("--quiet")
            subprocess.run(cmd, check=True)
    summaries = []
    for log in args.log:
        path = out / f"bench_{log_name(log)}.json"
        if not path.exists():
            p.error(f"{path} is missing: run the benchmark on {log} first")
        summaries.append(json.loads(path.read_text()))
    name = args.name or "laser"
    (out / f"bench_{name}.json").write_text(json.dumps(summaries, indent=2) + "\n")
    text = "\n".join([overview(summaries), *(table(sm) for sm in summaries)])
    (out / f"bench_{name}.md").write_text(text)
    print(overview(summaries))
    return 0


if __name__ == "__main__":
    sys.exit(main())
