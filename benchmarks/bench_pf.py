"""Particle filter benchmark: time per whisk and map memory of the ``pf`` back-end.

    .venv/bin/python benchmarks/bench_pf.py                 # N_P = 100, 400, 468 + memory
    .venv/bin/python benchmarks/bench_pf.py --particles 100 # fewer

On the default log (dataset ``shrewbot-arena``, 2857 whisks), full SLAM at lambda = 1, one core
(``NUMBA_NUM_THREADS=1``), and localisation at N_P = 100 with the paper's feathered map and
with the shaft model (``localisation_model=clearance``; its swept-point term read from a table,
and computed exactly beside it for the ratio). Each configuration runs in a fresh
process, so its peak RSS is its own; an "empty" run (same imports, numba and the filter's
module included, same log, dead reckoning
instead of the filter) gives the baseline RSS that the imports and the log cost. Per whisk it records wall-clock and CPU time
(``time.process_time``) of ``step()``; the first step (numba cache load) is left out of the
medians but counted in the totals. Each N_P runs twice: with the defaults (a 4 m map) and with
an 8 m x 8 m map (640 x 640 cells of 12.5 mm; the memory case at N_P = 100): map storage bytes (live shared tiles, their counts and the tile tables,
:meth:`tslam.grid.SharedGrids.storage_bytes`, peak over the run) beside what N_P unshared int16
maps would take. The largest N_P runs again with other tile sides (``--tiles``; default tiles
are 64 cells): the same maths, so the same poses and maps, at another cost. Timings on a shared
machine are inflated by contention: the load average is recorded with each run. Writes
``benchmarks/results/bench_pf.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parents[1] / "benchmarks" / "results"
PAPER_MS = {100: 40.0, 400: 160.0}  # the paper's section IV, 2.4 GHz core (14 / 55 ms resampler)
TARGET_MS = {100: 1.0, 468: 3.0}


def worker(config: dict) -> dict:
    """One configuration in this process (called in a child by :func:`main`)."""
    import numpy as np

    import tslam.backends.particle_filter  # noqa: F401  (numba and the kernels' module, always)
    from tslam import run as run_mod
    from tslam import sources
    from tslam.backends.base import make_backend

    src = sources.open_source(config["log"], 1.0)
    method = config["method"]
    settings = dict(config.get("settings", {}))
    backend, _ = make_backend(method, settings, src.context, np.random.default_rng(0))
    wall, cpu = [], []
    start = time.perf_counter()
    for step in src.steps():
        t0, c0 = time.perf_counter(), time.process_time()
        backend.step(step)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    total = time.perf_counter() - start
    wall_ms, cpu_ms = np.array(wall[1:]) * 1e3, np.array(cpu[1:]) * 1e3
    out = {
        **config,
        "n_steps": src.n_steps,
        "wall_ms_median": float(np.median(wall_ms)),
        "wall_ms_p95": float(np.percentile(wall_ms, 95)),
        "cpu_ms_median": float(np.median(cpu_ms)),
        "cpu_ms_p95": float(np.percentile(cpu_ms, 95)),
        "first_step_ms": wall[0] * 1e3,
        "total_s": total,
        "cpu_total_s": float(np.sum(cpu)),
        "peak_rss_mb": run_mod.peak_rss_mb(),
        "load_average_1min": os.getloadavg()[0],
    }
    if hasattr(backend, "diagnostics"):
        d = backend.diagnostics()
        for key in (
            "map_cells", "map_storage_bytes", "map_storage_bytes_peak", "map_unshared_bytes",
            "map_pool_bytes", "fused_parents_median", "neff_median",
        ):  # fmt: skip
            if key in d:
                out[key] = d[key]
    return out


def run_child(config: dict) -> dict:
    env = dict(os.environ, NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1")
    proc = subprocess.run(
        [sys.executable, __file__, "--worker", json.dumps(config)],
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    if proc.returncode != 0:
        raise SystemExit(f"benchmark worker failed for {config}:\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--particles", type=int, nargs="*", default=[100, 400, 468])
    parser.add_argument("--log", default="shrewbot-arena")
    parser.add_argument(
        "--tiles", type=int, nargs="*", default=[16, 32], help="other tile sides (default 64)"
    )
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(json.loads(args.worker))))
        return 0

    from tqdm import tqdm

    configs = [{"case": "empty", "log": args.log, "method": "dead-reckoning"}]
    for n in args.particles:
        configs.append(
            {
                "case": f"slam N_P={n}",
                "log": args.log,
                "method": "pf",
                "settings": {"n_particles": n},
            }
        )
    for n in args.particles:
        # the 8 m x 8 m map: the brief's memory case at N_P = 100
        configs.append({
            "case": f"slam N_P={n}, 8 m map", "log": args.log, "method": "pf",
            "settings": {"n_particles": n, "extent_m": 8.0},
        })  # fmt: skip
    n_top = max(args.particles)
    for tile in args.tiles:
        # the same run with other tile sides (the maths is the same: the same poses and maps)
        configs.append({
            "case": f"slam N_P={n_top}, tiles {tile}", "log": args.log, "method": "pf",
            "settings": {"n_particles": n_top, "tile_cells": tile},
        })  # fmt: skip
    for model in ("feathered", "clearance"):
        # localisation at the brief's N_P = 100: the paper's map, and the shaft model (option)
        configs.append({
            "case": f"localisation {model}", "log": args.log, "method": "pf",
            "settings": {"n_particles": 100, "mode": "localisation", "localisation_model": model},
        })  # fmt: skip
    # the shaft model's swept-point term computed exactly (an erfc and a log per point) instead
    # of read from its table: the same run otherwise, beside it for the ratio
    configs.append({
        "case": "localisation clearance, exact swept term", "log": args.log, "method": "pf",
        "settings": {"n_particles": 100, "mode": "localisation",
                     "localisation_model": "clearance", "tabulate_free_term": False},
    })  # fmt: skip
    rows = [run_child(c) for c in tqdm(configs, desc="bench_pf", unit="run")]
    baseline = rows[0]["peak_rss_mb"]
    print(f"log {args.log}: {rows[0]['n_steps']} whisks, one core; baseline RSS {baseline:.0f} MiB")
    print("case                       wall ms/whisk med (p95)  cpu ms med  total s  peak RSS  "
          "(over baseline)  map storage peak")  # fmt: skip
    for r in rows[1:]:
        n = r["settings"]["n_particles"]
        r["rss_over_baseline_mb"] = r["peak_rss_mb"] - baseline
        slam = r["case"].startswith("slam")  # the paper's and the brief's figures are SLAM's
        r["paper_ms"] = PAPER_MS.get(n) if slam else None
        r["target_ms"] = TARGET_MS.get(n) if slam else None
        print(
            f"{r['case']:26s} {r['wall_ms_median']:8.3f} ({r['wall_ms_p95']:7.3f})  "
            f"{r['cpu_ms_median']:9.3f}  {r['total_s']:7.2f}  {r['peak_rss_mb']:6.0f} MiB "
            f"({r['rss_over_baseline_mb']:+5.0f} MiB)  {r['map_storage_bytes_peak'] / 2**20:6.2f} MiB"
            f" of {r['map_unshared_bytes'] / 2**20:.0f} MiB unshared; cpu total "
            f"{r['cpu_total_s']:.1f} s, median N_eff {r['neff_median']:.0f}"
        )
    by_case = {r["case"]: r for r in rows}
    table, exact = (by_case.get(c) for c in ("localisation clearance",
                                             "localisation clearance, exact swept term"))  # fmt: skip
    ratio = None
    if table and exact:
        ratio = exact["wall_ms_median"] / table["wall_ms_median"]
        print(f"shaft model: the exact swept term takes {ratio:.2f}x the tabulated one's time "
              "per whisk (same run)")  # fmt: skip
    summary = {
        "log": args.log,
        "baseline_rss_mb": baseline,
        "shaft_model_exact_over_tabulated": ratio,
        "paper_ms_per_whisk": PAPER_MS,
        "targets_ms_per_whisk": TARGET_MS,
        "runs": rows,
        "note": "wall and CPU time per whisk on a machine shared with other jobs: see "
        "load_average_1min; the first step (numba cache load) is excluded from medians",
    }
    from tslam.report import write_json

    write_json(RESULTS / "bench_pf.json", summary)
    print(f"wrote {RESULTS / 'bench_pf.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
