"""How much one log's pose-graph result depends on chance: the default log, perturbed far below
any physical meaning, run again.

    .venv/bin/python benchmarks/bench_graph_sensitivity.py              # 6 runs, ~2 min
    .venv/bin/python benchmarks/bench_graph_sensitivity.py --runs 3 --max-steps 1000
    .venv/bin/python benchmarks/bench_graph_sensitivity.py --front-ends map

Both front-ends of the graph (``front_end``: ``submaps`` and ``map``) run on the same
perturbed logs, side by side.

The ``graph`` back-end draws no random numbers, but it makes thousands of accept/reject
decisions (candidate gates, score, overlap, innovation and consistency tests), and each loop it
adds moves the estimate that the next candidates are gated and searched around. Run ``0`` is the
default log as it is; run ``r > 0`` multiplies the log's raw odometry by ``1 + eps z`` (``z``
standard normal per channel and whisk, generator seeded by ``r``; default ``eps = 1e-9``, a
picometre-scale change to a centimetre-scale step). Everything else is the same. The spread of
the runs is the spread a single log's figure carries; it is why the back-end is judged over many
logs (``bench_graph.py``) and never on one.

Writes ``benchmarks/results/bench_graph_sensitivity.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "bench_graph_sensitivity.json"
LOG = "shrewbot-arena"


def perturbed_log(folder: Path, run_index: int, eps: float) -> str:
    """The default log (run 0) or a copy with its raw odometry scaled by ``1 + eps z``."""
    if run_index == 0:
        return LOG
    from tslam import datasets
    from tslam.logs import whisker

    log = datasets.load_whisker_log(LOG)
    z = np.random.default_rng(run_index).standard_normal(log.odom_raw.shape)
    copy = dataclasses.replace(log, odom_raw=log.odom_raw * (1.0 + eps * z))
    return str(whisker.save(copy, folder / f"{LOG}-perturbed-{run_index}.npz"))


def one(job) -> dict:
    from tslam import run

    run_index, path, max_steps, front_end = job
    c0 = time.process_time()
    settings = {"front_end": front_end}
    r = run.run(path, "graph", settings, noise_level=1.0, seed=0, max_steps=max_steps)
    d = r.diagnostics
    return {
        "front_end": front_end,
        "run": run_index,
        "omega_smoothed": r.metrics_smoothed["omega"],
        "omega_online": r.metrics["omega"],
        "E_smoothed_m": r.metrics_smoothed["E_m"],
        "E_in_m": r.metrics["E_in_m"],
        "loops_added": d["loops_added"],
        "n_matches": d["n_matches"],
        "total_cpu_s": time.process_time() - c0,
    }


def main(argv=None) -> dict:
    from tqdm import tqdm

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=6, help="run 0 unperturbed, then perturbed")
    p.add_argument("--eps", type=float, default=1e-9, help="relative odometry perturbation")
    p.add_argument("--max-steps", type=int, default=None)
    p.add_argument("--jobs", type=int, default=1, help="runs in parallel processes")
    p.add_argument(
        "--front-ends", default="submaps,map", help="the graph's front-ends, comma-separated"
    )
    p.add_argument("--out", type=Path, default=OUT)
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        paths = [perturbed_log(Path(tmp), r, args.eps) for r in range(args.runs)]
        jobs = [
            (r, paths[r], args.max_steps, f)
            for f in args.front_ends.split(",")
            if f
            for r in range(args.runs)
        ]
        if args.jobs > 1:
            import multiprocessing

            with multiprocessing.get_context("spawn").Pool(args.jobs) as pool:
                rows = list(tqdm(pool.imap(one, jobs), total=len(jobs), desc="runs"))
        else:
            rows = [one(j) for j in tqdm(jobs, desc="runs")]
    for row in rows:
        print(
            f"{row['front_end']} run {row['run']}: Omega smoothed {row['omega_smoothed']:.3f} online "
            f"{row['omega_online']:.3f}  E {row['E_smoothed_m']:.3f} m  loops "
            f"{row['loops_added']}  matches {row['n_matches']}"
        )
    summary = {}
    for f in dict.fromkeys(r["front_end"] for r in rows):
        sm = np.array([r["omega_smoothed"] for r in rows if r["front_end"] == f])
        on = np.array([r["omega_online"] for r in rows if r["front_end"] == f])
        summary[f] = {
            "omega_smoothed": {"median": float(np.median(sm)), "min": float(sm.min()),
                               "max": float(sm.max()), "spread": float(np.ptp(sm))},
            "omega_online": {"median": float(np.median(on)), "min": float(on.min()),
                             "max": float(on.max()), "spread": float(np.ptp(on))},
            "spread_le_0.05": bool(np.ptp(sm) <= 0.05),
        }  # fmt: skip
        print(
            f"{f}: smoothed Omega over {len(sm)} runs: median {np.median(sm):.3f}, "
            f"{sm.min():.3f} to {sm.max():.3f} (spread {np.ptp(sm):.3f}); online "
            f"{on.min():.3f} to {on.max():.3f}"
        )
    out = {
        "what": "graph back-end on the default log, raw odometry scaled by 1 + eps z per run, "
        "each front-end on the same runs",
        "eps": args.eps,
        "max_steps": args.max_steps,
        "runs": rows,
        "summary": summary,
    }
    from tslam.report import write_json

    write_json(args.out, out)
    print(f"wrote {args.out}")
    return out


if __name__ == "__main__":
    main()
