"""Simulator benchmark: speed and statistics of every simulated dataset recipe, and of the
default recipe over other seeds (the measured values of ``docs/simulator.md``).

    .venv/bin/python benchmarks/bench_simulator.py               # all recipes, seeds 0-4
    .venv/bin/python benchmarks/bench_simulator.py --seeds 0 1   # fewer seeds

Each simulation runs in this process, one after the other; times are wall-clock seconds on
whatever else the machine is doing. Writes ``benchmarks/results/bench_simulator.json``: per run
the recipe, the seed, the time, whisks per second, :func:`tslam.robot.stats.log_statistics`
and the statistics outside the documented ranges (for the default recipe only).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from tslam import datasets
from tslam.robot import simulator, stats

RESULTS = Path(__file__).resolve().parents[1] / "benchmarks" / "results"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2, 3, 4])
    args = parser.parse_args(argv)
    runs = [(name, recipe) for name, recipe in datasets.SIMULATED.items()]
    default = datasets.SIMULATED["shrewbot-arena"]
    runs += [(f"shrewbot-arena@seed{s}", {**default, "seed": s}) for s in args.seeds]
    rows = []
    for name, recipe in runs:
        start = time.perf_counter()
        log = simulator.simulate(**recipe)
        seconds = time.perf_counter() - start
        s = stats.log_statistics(log)
        is_default = {k: v for k, v in recipe.items() if k != "seed"} == {
            k: v for k, v in default.items() if k != "seed"
        }
        outside = stats.check_ranges(s) if is_default else None
        rows.append(
            {
                "name": name,
                "recipe": recipe,
                "seconds": seconds,
                "whisks_per_s": recipe["n_whisks"] / seconds,
                "stats": s,
                "outside_ranges": outside,
            }
        )
        print(
            f"{name:28s} {seconds:6.1f} s  contact {s['contact_fraction']:.3f}  "
            f"whisks w/ contact {s['whisks_with_contact_fraction']:.3f}  "
            f"visited {s['arena_visited_fraction']:.2f}  "
            f"E_IN* {s['odometry_aligned_error_m']:.2f} m  "
            f"outside ranges: {outside if outside is not None else '-'}",
            flush=True,
        )
    secs = [r["seconds"] for r in rows]
    summary = {"median_seconds": float(np.median(secs)), "runs": rows}
    from tslam.report import write_json

    out = write_json(RESULTS / "bench_simulator.json", summary)
    print(f"median {summary['median_seconds']:.1f} s per 2857-whisk run; wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
