"""Localisation with the shaft model by particle count: is "never 0.3 m off" a matter of N_P?

    .venv/bin/python benchmarks/bench_pf_particles.py                       # ~30 min on 2 cores
    .venv/bin/python benchmarks/bench_pf_particles.py --particles 100 300 --seeds 0 1 2

The particle filter's localisation condition of ``bench_pf_accuracy.py`` (the shaft model,
``SELECTED["localisation_shaft"]``, default log, lambda = 1) with only ``n_particles`` changed,
over filter seeds 0-19. Per particle count it reports the median E, the runs whose largest
unaligned position error reaches 0.3 m (the brief's "loss of track" as the accuracy benchmark
reads it), the runs with omega_n > 1 at the last whisk (the paper's reading), and how often
the truth lies outside the filter's own 99.9 % region (``nees_outside_999``: 0.1 % for a
consistent filter). If the filter is consistent at a count and still goes over 0.3 m, the
excursions are in its posterior, not a shortage of particles.

Every finished run is appended to ``benchmarks/results/bench_pf_particles.runs.jsonl`` at
once, keyed by particle count, seed, settings and tslam's code version; a run that is
interrupted resumes without redoing them, and runs made by other code are redone. Writes the summary to ``benchmarks/results/bench_pf_particles.json`` and a figure
(each run's largest error and the filter's consistency by particle count) to
``benchmarks/results/bench_pf_particles.png``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
RESULTS = HERE / "results"
STORE = RESULTS / "bench_pf_particles.runs.jsonl"
OUT = RESULTS / "bench_pf_particles.json"
FIGURE = RESULTS / "bench_pf_particles.png"
PARTICLES = (100, 300, 1000, 3000)
LOST_M = 0.3


def key(n: int, seed: int, settings: dict) -> str:
    """A run's key in the store: its particle count, seed, settings and tslam's code version
    (``tslam.run.code_fingerprint``), so that runs of other code are never reused."""
    from tslam.run import code_fingerprint

    run_key = {"n_particles": n, "seed": seed, "settings": settings, "code": code_fingerprint()}
    return json.dumps(run_key, sort_keys=True)


def one(job) -> dict:
    """One localisation run: ``(n_particles, seed, settings)`` -> its row."""
    import warnings

    from bench_pf_accuracy import LOG, unaligned_error

    from tslam.run import run

    warnings.filterwarnings("ignore", category=RuntimeWarning)
    n, seed, settings = job
    res = run(LOG, "pf", {**settings, "mode": "localisation", "n_particles": n}, 1.0, seed=seed)
    err = unaligned_error(res)
    return {
        "key": key(n, seed, settings),
        "n_particles": n,
        "seed": seed,
        "E_m": res.metrics["E_m"],
        "omega_last": res.metrics["omega_last"],
        "max_unaligned_error_m": float(err.max()),
        "whisk_of_max": int(np.argmax(err)),
        "whisks_over_lost_m": int(np.sum(err >= LOST_M)),
        "nees_median": res.metrics["nees_median"],
        "nees_outside_999": res.metrics["nees_outside_999"],
        "ms_per_step_median": res.timing["ms_per_step_median"],
    }


def load_store(path: Path) -> dict[str, dict]:
    done = {}
    if path.exists():
        for i, line in enumerate(path.read_text().splitlines(), 1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
                done[row["key"]] = row
            except (json.JSONDecodeError, KeyError) as exc:  # a line cut by an interruption
                print(f"{path}:{i}: skipped ({exc}); that run will be redone", file=sys.stderr)
    return done


def summarise(rows: list[dict]) -> dict:
    e = [r["E_m"] for r in rows]
    return {
        "runs": len(rows),
        "E_m_median": float(np.median(e)),
        "seeds_over_lost_m": [r["seed"] for r in rows if r["max_unaligned_error_m"] >= LOST_M],
        "largest_errors_m": sorted(round(r["max_unaligned_error_m"], 4) for r in rows),
        "seeds_omega_last_above_1": [r["seed"] for r in rows if r["omega_last"] > 1],
        "nees_outside_999_median": float(np.median([r["nees_outside_999"] for r in rows])),
        "nees_median_median": float(np.median([r["nees_median"] for r in rows])),
        "ms_per_step_median": float(np.median([r["ms_per_step_median"] for r in rows])),
    }


def figure(out: dict, path: Path) -> Path:
    """Left: each run's largest unaligned error by particle count, against the 0.3 m line;
    right: the share of whisks with the truth outside the filter's own 99.9 % region."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    counts = sorted(int(n) for n in out["by_particles"])
    fig, (a, b) = plt.subplots(1, 2, figsize=(9.0, 3.6), constrained_layout=True)
    rng = np.random.default_rng(0)  # horizontal jitter of the dots only
    for n in counts:
        rows = out["by_particles"][str(n)]["rows"]
        big = np.array([r["max_unaligned_error_m"] for r in rows])
        x = n * np.exp(rng.uniform(-0.08, 0.08, len(big)))
        over = big >= LOST_M
        a.scatter(x[~over], big[~over], s=14, color="0.3")
        a.scatter(x[over], big[over], s=14, color="tab:red")
        outside = np.array([r["nees_outside_999"] for r in rows]) * 100
        b.scatter(x, outside, s=14, color="0.3")
    a.axhline(LOST_M, color="tab:red", lw=1, ls="--", label="0.3 m")
    a.set(xscale="log", xlabel="particles N_P", ylabel="largest unaligned error per run [m]")
    a.set_xticks(counts, [str(n) for n in counts])
    a.legend(loc="upper right", frameon=False)
    b.axhline(0.1, color="tab:green", lw=1, ls="--", label="0.1 % (consistent)")
    b.set(xscale="log", xlabel="particles N_P", ylabel="whisks outside its 99.9 % region [%]")
    b.set_xticks(counts, [str(n) for n in counts])
    b.legend(loc="upper right", frameon=False)
    fig.suptitle(f"localisation, shaft model, default log, {len(rows)} filter seeds per count")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv=None) -> dict:
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from bench_pf_accuracy import SELECTED
    from tqdm import tqdm

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--particles", type=int, nargs="*", default=list(PARTICLES))
    p.add_argument("--seeds", type=int, nargs="*", default=list(range(20)))
    p.add_argument("--jobs", type=int, default=2, help="runs in parallel processes")
    p.add_argument("--store", type=Path, default=STORE)
    p.add_argument("--out", type=Path, default=OUT)
    p.add_argument("--figure", type=Path, default=FIGURE, help="the figure's path")
    a = p.parse_args(argv)
    settings = SELECTED["localisation_shaft"]
    done = load_store(a.store)
    jobs = [(n, s, settings) for n in a.particles for s in a.seeds]
    todo = [j for j in jobs if key(*j) not in done]
    print(f"{len(jobs)} runs, {len(jobs) - len(todo)} already in {a.store}")
    a.store.parent.mkdir(parents=True, exist_ok=True)
    if a.store.exists() and a.store.stat().st_size and not a.store.read_bytes().endswith(b"\n"):
        with a.store.open("a") as store:  # a line cut by an interruption: start a fresh one
            store.write("\n")
    # the largest counts first, so the two processes finish together
    todo.sort(key=lambda j: -j[0])
    with ProcessPoolExecutor(max_workers=a.jobs) as pool, a.store.open("a") as store:
        futures = [pool.submit(one, j) for j in todo]
        for f in tqdm(as_completed(futures), total=len(futures), desc="runs", unit="run"):
            row = f.result()
            store.write(json.dumps(row) + "\n")
            store.flush()
            done[row["key"]] = row
    out = {
        "what": __doc__.split("\n")[0],
        "log": "shrewbot-arena",
        "settings": settings,
        "lost_m": LOST_M,
        "by_particles": {},
    }
    print(f"{'N_P':>6} {'E median':>9} {'over 0.3 m':>11} {'largest [m]':>24} "
          f"{'outside 99.9 %':>15} {'ms/whisk':>9}")  # fmt: skip
    for n in a.particles:
        rows = sorted((done[key(n, s, settings)] for s in a.seeds), key=lambda r: r["seed"])
        sm = summarise(rows)
        sm["rows"] = rows
        out["by_particles"][str(n)] = sm
        big = sm["largest_errors_m"]
        print(f"{n:>6} {sm['E_m_median'] * 1e3:>7.1f}mm "
              f"{len(sm['seeds_over_lost_m']):>4} of {len(rows):<4} "
              f"{big[0]:>8.3f} .. {big[-1]:.3f} (median {np.median(big):.3f}) "
              f"{sm['nees_outside_999_median'] * 100:>12.1f} % {sm['ms_per_step_median']:>9.2f}")  # fmt: skip
    from tslam.report import write_json

    write_json(a.out, out)
    print(f"wrote {a.out}")
    if a.figure is not None:
        print(f"wrote {figure(out, a.figure)}")
    return out


if __name__ == "__main__":
    main()
