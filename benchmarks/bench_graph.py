"""Pose-graph back-end benchmark: accuracy (Omega, smoothed and online) and time per whisk.

    .venv/bin/python benchmarks/bench_graph.py              # 10 logs, writes results/bench_graph.json
    .venv/bin/python benchmarks/bench_graph.py --logs 2 --max-steps 600   # a quick look
    .venv/bin/python benchmarks/bench_graph.py --first-seed 7 --logs 4 --settings '{...}'  # tuning
    .venv/bin/python benchmarks/bench_graph.py --front-ends map     # one front-end only

Both front-ends of the back-end run side by side on the same logs (``front_end``: ``submaps``,
the keyframe-submap loop closures, and ``map``, scan-to-map matching with degeneracy-aware
information, ``tslam.backends.touch_map``); ``--settings`` apply to both.

Logs: ``--logs`` simulated logs of the default setting (arena ``shrewbot-arena``, array
``shrewbot``, tactile attention, 2857 whisks), simulator seeds 2013 (the default log, dataset
``shrewbot-arena``), 2014, ... Each is a different world trajectory *and* a different odometry
noise realisation: ``tslam.run.run(..., seed=s)`` only seeds the back-end's generator (the
input odometry at lambda = 1 is the log's own corrected raw odometry, whatever the seed), and the
``graph`` back-end draws no random numbers, so ten run seeds on one log would be one result ten
times. Non-default logs are cached beside the datasets (``$TSLAM_CACHE``).

Per log, at lambda = 1 with the back-end's default settings: Omega and E of the smoothed
estimate (batch after all whisks) and of the online one (iSAM2, what was known at each whisk),
zeta (30 min), the online estimate's NEES (its covariance against its error), loops
added/rejected, wall-clock per whisk (median, p95; ``tslam.run``'s
timing), total wall-clock and CPU time (``time.process_time``) of the run. Targets: smoothed
Omega median <= 0.3 and never > 1; median <= 5 ms per whisk; whole log <= 20 s on one core.
Timing on a shared machine is inflated by contention; the load average is recorded. The
figure of the default log goes to ``docs/img/graph_backend.png`` (only with the default
settings, so that a run with ``--settings`` leaves the documented figure alone).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "bench_graph.json"
FIGURE = ROOT / "docs" / "img" / "graph_backend.png"
FIGURE_MAP = ROOT / "docs" / "img" / "graph_backend_map.png"
FIGURE_OUTLINE = ROOT / "docs" / "img" / "graph_backend_map_outline.png"
FRONT_ENDS = ("submaps", "map")
DEFAULT_SEED = 2013


def log_path(seed: int, arena: str = "shrewbot-arena") -> str:
    """The dataset name of the default setting (or of ``arena``'s: ``square-arena``,
    ``cluttered-arena``) at simulator seed ``seed`` (made and cached on first use, named by the
    simulator's recipe like every simulated dataset)."""
    return arena if seed == DEFAULT_SEED else f"{arena}@{seed}"


def one(
    seed: int, settings: dict, max_steps: int | None, arena: str = "shrewbot-arena"
) -> tuple[dict, object]:
    from tslam import run

    log = log_path(seed, arena)
    c0, t0 = time.process_time(), time.perf_counter()
    r = run.run(log, "graph", settings, noise_level=1.0, seed=0, max_steps=max_steps)
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    d = r.diagnostics
    row = {
        "front_end": r.settings["front_end"],
        "log_seed": seed,
        "log": r.log,
        "n_steps": int(len(r.t)),
        "omega_smoothed": r.metrics_smoothed["omega"],
        "omega_online": r.metrics["omega"],
        "E_smoothed_m": r.metrics_smoothed["E_m"],
        "E_online_m": r.metrics["E_m"],
        "E_in_m": r.metrics["E_in_m"],
        "zeta_smoothed": r.metrics_smoothed.get("zeta_1800s"),
        "zeta_online": r.metrics.get("zeta_1800s"),
        # the online estimate's stated uncertainty against its error (tslam.metrics.consistency)
        "nees_online_median": r.metrics.get("nees_median"),
        "nees_online_outside_999": r.metrics.get("nees_outside_999"),
        "loops_added": d["loops_added"],
        "loops_rejected": d["loops_rejected"],
        "rejected_by": d["rejected_by"],
        "n_matches": d["n_matches"],
        "ms_per_step_median": r.timing["ms_per_step_median"],
        "ms_per_step_p95": r.timing["ms_per_step_p95"],
        "ms_per_step_mean": r.timing["ms_per_step_mean"],
        "smoothing_s": r.timing["smoothing_s"],
        "total_wall_s": wall,
        "total_cpu_s": cpu,
        "match_time_s": d["match_time_s"],
        "load_average_1min": os.getloadavg()[0],
    }
    return row, r


def _one_row(job) -> dict:
    seed, settings, max_steps, front_end, arena = job
    row, result = one(seed, {**settings, "front_end": front_end}, max_steps, arena)
    default = arena == "shrewbot-arena" and seed == DEFAULT_SEED
    if default and max_steps is None and not settings:  # the docs' figure: defaults
        from tslam.report.graph_plot import save_graph_figure

        save_graph_figure(result, FIGURE if front_end == "submaps" else FIGURE_MAP)
        if front_end == "map":
            save_outline_figure(result, "shrewbot-arena", FIGURE_OUTLINE)
    return row


def outline_points(arena, spacing: float = 0.005) -> list[np.ndarray]:
    """The wall and every obstacle of ``arena`` as closed point chains ``(n, 2)``."""
    from tslam.robot.arena import Circle

    chains = []
    for shape in (arena.wall, *arena.obstacles):
        if isinstance(shape, Circle):
            n = max(int(2 * np.pi * shape.radius / spacing), 16)
            a = np.linspace(0, 2 * np.pi, n + 1)
            chains.append(shape.center + shape.radius * np.c_[np.cos(a), np.sin(a)])
        else:
            chains.append(np.vstack([shape.vertices, shape.vertices[:1]]))
    return chains


def save_outline_figure(result, arena_name: str, path: Path) -> Path:
    """The map the back-end built (contact counts at the smoothed poses, the paper's grey
    occupancy style) with the true arena outline drawn over it in the estimate's frame (the
    rigid fit of the ground truth onto the smoothed trajectory): where the map's walls and
    objects leave the outline is the map's error. For the eye only; the back-end never reads
    the outline."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tslam import geometry
    from tslam.robot.arena import load_arena

    poses = result.poses_smoothed
    h = geometry.align_2d(result.ground_truth[:, :2], poses[:, :2])
    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    m = result.map
    ax.imshow(m.probability, origin="lower", extent=m.extent, cmap="gray_r", vmin=0, vmax=1,
              interpolation="nearest")  # fmt: skip
    for i, chain in enumerate(outline_points(load_arena(arena_name))):
        xy = geometry.apply_alignment(h, np.c_[chain, np.zeros(len(chain))])[:, :2]
        ax.plot(xy[:, 0], xy[:, 1], color="tab:orange", lw=0.8, ls="--",
                label="true outline (aligned)" if i == 0 else None)  # fmt: skip
    ax.plot(poses[:, 0], poses[:, 1], color="tab:blue", lw=0.3, alpha=0.5, label="smoothed")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    omega = result.metrics_smoothed["omega"]
    ax.set_title(f"front_end=map: the map at the smoothed poses (Omega {omega:.2f})", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def summarise(rows: list[dict]) -> dict:
    def col(name):
        return np.array([r[name] for r in rows], dtype=float)

    s = {}
    for name in (
        "omega_smoothed",
        "omega_online",
        "nees_online_median",
        "nees_online_outside_999",
        "E_smoothed_m",
        "E_online_m",
        "ms_per_step_median",
        "ms_per_step_p95",
        "ms_per_step_mean",
        "total_wall_s",
        "total_cpu_s",
    ):
        v = col(name)
        s[name] = {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max())}
    s["targets"] = {
        "omega_smoothed_median_le_0.3": bool(s["omega_smoothed"]["median"] <= 0.3),
        "omega_smoothed_never_above_1": bool(s["omega_smoothed"]["max"] <= 1.0),
        "median_ms_per_whisk_le_5": bool(s["ms_per_step_median"]["median"] <= 5.0),
        # the mean, not the median: the work comes in bursts at keyframes
        "mean_ms_per_whisk_le_5": bool(s["ms_per_step_mean"]["max"] <= 5.0),
        "whole_log_cpu_le_20s": bool(s["total_cpu_s"]["median"] <= 20.0),
    }
    return s


def main(argv=None) -> dict:
    from tqdm import tqdm

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--logs", type=int, default=10, help="simulated logs (seeds 2013, 2014, ...)")
    p.add_argument(
        "--first-seed", type=int, default=DEFAULT_SEED,
        help="simulator seed of the first log (other seeds: logs to choose settings on)",
    )  # fmt: skip
    p.add_argument("--max-steps", type=int, default=None)
    p.add_argument("--settings", default="{}", help="graph settings as JSON")
    p.add_argument(
        "--out", type=Path, default=None,
        help=f"the JSON to write (default: {OUT.name} for the evaluation run, i.e. the default "
        "logs, settings and steps; a tuning run writes nothing unless given --out)",
    )  # fmt: skip
    p.add_argument("--jobs", type=int, default=1, help="logs run in parallel processes")
    p.add_argument(
        "--front-ends", default=",".join(FRONT_ENDS),
        help="the graph's front-ends to run side by side, comma-separated",
    )  # fmt: skip
    p.add_argument(
        "--arena", default="shrewbot-arena",
        help="the simulated setting's arena (square-arena, cluttered-arena: the other worlds)",
    )  # fmt: skip
    args = p.parse_args(argv)
    front_ends = [f for f in args.front_ends.split(",") if f]
    settings = json.loads(args.settings)
    seeds = list(range(args.first_seed, args.first_seed + args.logs))
    from tslam import datasets

    for seed in seeds:  # simulate (and cache) first, so that workers only read
        datasets.resolve(log_path(seed, args.arena))
    rows = []
    jobs = [(seed, settings, args.max_steps, f, args.arena) for seed in seeds for f in front_ends]
    pool = None
    if args.jobs > 1:
        import multiprocessing

        pool = multiprocessing.get_context("spawn").Pool(args.jobs)
        done = pool.imap(_one_row, jobs)
    else:
        done = (_one_row(job) for job in jobs)
    for row in tqdm(done, total=len(jobs), desc="logs", unit="log"):
        seed = row["log_seed"]
        rows.append(row)
        print(
            f"{row['front_end']} seed {seed}: Omega smoothed {row['omega_smoothed']:.3f} online "
            f"{row['omega_online']:.3f}  E {row['E_smoothed_m']:.3f} m (input "
            f"{row['E_in_m']:.3f} m)  loops {row['loops_added']}  median "
            f"{row['ms_per_step_median']:.3f} ms  p95 {row['ms_per_step_p95']:.1f} ms  total "
            f"{row['total_wall_s']:.1f} s wall, {row['total_cpu_s']:.1f} s CPU",
            flush=True,
        )
    if pool is not None:
        pool.close()
        pool.join()
    out = {
        "what": "graph back-end, lambda = 1, default settings, simulated logs by seed, "
        "each front-end on the same logs",
        "arena": args.arena,
        "settings": settings,
        "front_ends": {
            f: {
                "logs": [r for r in rows if r["front_end"] == f],
                "summary": summarise([r for r in rows if r["front_end"] == f]),
            }
            for f in front_ends
        },
    }
    from tslam.report import write_json

    evaluation = (args.arena, args.first_seed, args.logs, settings, args.max_steps, front_ends) == (
        "shrewbot-arena",
        DEFAULT_SEED,
        10,
        {},
        None,
        list(FRONT_ENDS),
    )
    path = args.out or (OUT if evaluation else None)
    if path is not None:
        write_json(path, out)
    for f in front_ends:
        s = out["front_ends"][f]["summary"]
        print(
            f"{f}: Omega smoothed median {s['omega_smoothed']['median']:.3f} max "
            f"{s['omega_smoothed']['max']:.3f}; online median {s['omega_online']['median']:.3f} "
            f"max {s['omega_online']['max']:.3f}"
        )
        print(
            f"{f}: per whisk median {s['ms_per_step_median']['median']:.3f} ms, mean "
            f"{s['ms_per_step_mean']['median']:.2f} ms, p95 {s['ms_per_step_p95']['median']:.1f} "
            f"ms; whole log {s['total_wall_s']['median']:.1f} s wall, "
            f"{s['total_cpu_s']['median']:.1f} s CPU (medians over logs)"
        )
        print(f"{f}: targets:", s["targets"])
    print(
        f"wrote {path}" if path is not None else "a tuning run: nothing written (--out to keep it)"
    )
    return out


if __name__ == "__main__":
    main()
