"""Sweep harness benchmark: scaling from 1 to 2 Dask workers, and the harness's own overhead.

One command: ``.venv/bin/python benchmarks/bench_sweep.py`` (``--help`` for options). The same
sweep of ``--runs`` short runs (the ICP example back-end on the first ``--steps`` whisks of
``shrewbot-arena``, noise levels spread over (0, 1], one realisation each) runs on a local
process cluster of 1 worker and of 2 workers, alternately, ``--repeats`` times each, each time
into a fresh folder. Every worker first runs one warm-up run (imports), outside the timing.

Reported (medians over the repeats):

- ``wall_s``: from the sweep's start (expansion, store) to its last record;
- ``speedup``: wall with 1 worker / wall with 2 (the target is >= 1.8);
- ``overhead_per_worker``: for each worker, (last finish - first start - sum of its runs' own
  times) / sum of its runs' own times, where a run's own time is ``wall_s`` of its record
  (everything inside ``tslam.run.run``: opening the log, the steps, the metrics); the harness's
  share is what remains (scheduling, transfers, the gap between runs). Target < 2 %;
- ``overhead_total``: (wall * workers - sum of own times) / sum of own times, which adds the
  start-up of the sweep and the idle tail of the last runs.

The machine's load average is recorded before and after: on a shared machine the scaling is
depressed by other work, and the figures say so. ``--sleep-ms S`` replaces the ICP runs by runs
of :class:`Sleepy`, a back-end that waits ``S`` ms per step instead of computing: it measures
what the harness itself scales to when the runs do not compete for the cores (the ICP figure is
what a user sees on this machine).
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pydantic

from tslam.geometry import compose

HERE = Path(__file__).resolve().parent
METHOD = "baselines.icp_odometry:Backend"


class Sleepy:
    """Dead reckoning that waits ``sleep_ms`` per step: a run that takes time but no CPU."""

    class Settings(pydantic.BaseModel):
        sleep_ms: float = 2.0

    def __init__(self, context, rng, sleep_ms):
        self.pose, self.sleep_s = np.array(context.initial_pose, float), sleep_ms / 1e3

    def step(self, step):
        time.sleep(self.sleep_s)
        self.pose = compose(self.pose, step.odometry)
        return self.pose


def spec_for(out: Path, n_runs: int, steps: int, method: str, settings: dict):
    from tslam import sweep

    levels = [round(float(x), 6) for x in np.linspace(1.0 / n_runs, 1.0, n_runs)]
    return sweep.SweepSpec(
        logs=["shrewbot-arena"],
        methods=[method],
        grid={"noise_level": levels},
        settings={method: settings},
        realisations=1,
        max_steps=steps,
        out=str(out),
    )


def warm_up(client, steps: int, method: str) -> None:
    """One short run on every worker: imports and first-touch costs, outside the timing."""
    from tslam import run as run_mod

    def one():
        logging.getLogger("tslam").setLevel(logging.ERROR)
        run_mod.run("shrewbot-arena", method, max_steps=min(steps, 50))
        return os.getpid()

    workers = list(client.scheduler_info()["workers"])
    futures = [client.submit(one, workers=[w], pure=False) for w in workers]
    client.gather(futures)


def measure(
    n_workers: int, n_runs: int, steps: int, root: Path, method: str, settings: dict
) -> dict:
    from distributed import Client, LocalCluster

    from tslam import sweep

    out = root / f"w{n_workers}-{time.monotonic_ns()}"
    with (
        LocalCluster(
            n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        Client(cluster) as client,
    ):
        warm_up(client, steps, method)
        start = time.perf_counter()
        outcome = sweep.run_sweep(spec_for(out, n_runs, steps, method, settings), client=client)
        wall = time.perf_counter() - start
    records = sweep.read_store(out)
    assert outcome.n_ok == n_runs == len(records), outcome
    by_worker: dict[str, list[dict]] = {}
    for r in records:
        by_worker.setdefault(r["worker"], []).append(r)
    per_worker = {}
    for worker, recs in by_worker.items():
        own = sum(r["wall_s"] for r in recs)
        span = max(r["finished"] for r in recs) - min(r["started"] for r in recs)
        per_worker[worker] = {
            "runs": len(recs),
            "own_s": own,
            "span_s": span,
            "overhead": (span - own) / own,
        }
    own_total = sum(r["wall_s"] for r in records)
    shutil.rmtree(out)
    return {
        "workers": n_workers,
        "wall_s": wall,
        "own_s_total": own_total,
        "run_own_s_median": statistics.median(r["wall_s"] for r in records),
        "overhead_total": (wall * n_workers - own_total) / own_total,
        "overhead_per_worker_max": max(w["overhead"] for w in per_worker.values()),
        "per_worker": per_worker,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=40)
    parser.add_argument("--steps", type=int, default=400, help="whisks per run")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--sleep-ms", type=float, default=None, help="Sleepy runs (see above)")
    parser.add_argument("--out", default=str(HERE / "results" / "bench_sweep.json"))
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    import distributed  # noqa: F401  (sets its loggers' levels on import)

    logging.getLogger("distributed").setLevel(logging.ERROR)
    logging.getLogger("tslam").setLevel(logging.ERROR)

    from tslam import datasets

    if args.sleep_ms is None:
        method, settings = METHOD, {"window": 30}
    else:  # the workers import this file as the module bench_sweep
        method, settings = "bench_sweep:Sleepy", {"sleep_ms": args.sleep_ms}
        os.environ["PYTHONPATH"] = os.pathsep.join(
            p for p in (str(HERE), os.environ.get("PYTHONPATH")) if p
        )
        sys.path.insert(0, str(HERE))

    datasets.resolve("shrewbot-arena")  # simulate (once) before any timing
    load_before = os.getloadavg()
    trials = {1: [], 2: []}
    with tempfile.TemporaryDirectory(prefix="bench_sweep-") as tmp:
        for rep in range(args.repeats):
            for n in (1, 2):
                m = measure(n, args.runs, args.steps, Path(tmp), method, settings)
                trials[n].append(m)
                print(
                    f"repeat {rep + 1}, {n} worker(s): wall {m['wall_s']:.1f} s, "
                    f"runs' own time {m['own_s_total']:.1f} s (median run "
                    f"{m['run_own_s_median']:.2f} s), overhead per worker max "
                    f"{100 * m['overhead_per_worker_max']:.2f} %, total "
                    f"{100 * m['overhead_total']:.2f} %",
                    flush=True,
                )
    load_after = os.getloadavg()

    def med(n, key):
        return statistics.median(t[key] for t in trials[n])

    speedups = [a["wall_s"] / b["wall_s"] for a, b in zip(trials[1], trials[2], strict=True)]
    summary = {
        "runs": args.runs,
        "steps_per_run": args.steps,
        "method": method,
        "settings": settings,
        "repeats": args.repeats,
        "cpu_count": os.cpu_count(),
        "load_average_before": load_before,
        "load_average_after": load_after,
        "wall_s_1_worker": med(1, "wall_s"),
        "wall_s_2_workers": med(2, "wall_s"),
        "speedup_each_repeat": speedups,
        "speedup": med(1, "wall_s") / med(2, "wall_s"),
        "speedup_target": 1.8,
        "overhead_per_worker_max_1": med(1, "overhead_per_worker_max"),
        "overhead_per_worker_max_2": med(2, "overhead_per_worker_max"),
        "overhead_total_1": med(1, "overhead_total"),
        "overhead_total_2": med(2, "overhead_total"),
        "overhead_target": 0.02,
        "run_own_s_median_1": med(1, "run_own_s_median"),
        "run_own_s_median_2": med(2, "run_own_s_median"),
        "trials": trials,
        "python": sys.version.split()[0],
    }
    from tslam.report import write_json

    out = write_json(args.out, summary, sort_keys=True)
    print(
        f"speedup 1 -> 2 workers: {summary['speedup']:.2f}x (target >= 1.8; each repeat "
        f"{', '.join(f'{s:.2f}' for s in speedups)}); harness overhead per worker (max over "
        f"workers): {100 * summary['overhead_per_worker_max_1']:.2f} % with 1, "
        f"{100 * summary['overhead_per_worker_max_2']:.2f} % with 2 (target < 2 %); "
        f"load average {load_before[0]:.1f} before, {load_after[0]:.1f} after on "
        f"{os.cpu_count()} cores"
    )
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
