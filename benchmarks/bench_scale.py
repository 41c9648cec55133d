"""Scale: a 10-hour log in the building world, ``pf`` at N_P = 100 and ``graph`` on all of it.

    .venv/bin/python benchmarks/bench_scale.py                  # simulate (cached), pf, graph
    .venv/bin/python benchmarks/bench_scale.py --methods pf     # one back-end
    .venv/bin/python benchmarks/bench_scale.py --hours 1        # a quick look (hour marks <= 1)
    .venv/bin/python benchmarks/bench_scale.py --cpu-cap 330 --log FILE.npz  # as stored here
    .venv/bin/python benchmarks/bench_scale.py --report         # the report again, from the JSON

The stored figures were made by the fourth line on the log the first would simulate (made
beforehand: 370 CPU s before exploration remembered its exhausted searches), with ``graph``
stopped at 330 CPU s of steps (the target is the whole log in 300).

The log is ``sim:building:exploration:WHISKS@SEED``: the building world (9 m x 8 m, five rooms
and a corridor), the exploration behaviour, 2770 whisks an hour (the paper's 2857 whisks in 62
minutes), 27,700 for 10 hours; it is simulated once and cached like every simulated dataset.
Each stage runs in a fresh process (its peak RSS is its own), one after the other:

- ``simulate``: the log's simulation CPU time (0 where it was cached);
- ``pf``: full SLAM at lambda = 1, N_P = 100, a 10 m x 10 m map over the whole building (800 x
  800 cells of 12.5 mm: ``extent_m = 10``), one core (``NUMBA_NUM_THREADS=1``);
- ``graph``: the pose-graph back-end with its defaults, and its smoothing at the end.

Per whisk it records the CPU time of ``step()`` (``time.process_time``, all threads of the
process; wall-clock time on this shared machine is inflated by the other jobs), and reports
the mean and median CPU per whisk over the whisks of hour 1, hour 3 and hour 10 (the last
hour before each mark) with the ratio of hour 10 to hour 1 (the target: within 20 %), the whole
log's CPU, and for ``pf`` the map storage (live shared tiles, their counts and the tile tables,
:meth:`tslam.grid.SharedGrids.storage_bytes`) at each mark and at its peak (target: at most
50 MB) beside what 100 unshared maps would take. Metrics of the online estimate (E, Omega, the
largest unaligned error) say whether the run is one worth timing. Writes
``benchmarks/results/bench_scale.json`` and prints the figures.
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
WHISKS_PER_HOUR = 2770
MARKS_H = (1, 3, 10)
PF_SETTINGS = {"n_particles": 100, "extent_m": 10.0}
TARGETS = {"pf_storage_mb": 50.0, "flat_ratio": 1.2, "graph_cpu_s": 300.0}


def log_name(hours: float, seed: int) -> str:
    return f"sim:building:exploration:{round(hours * WHISKS_PER_HOUR)}@{seed}"


def simulate(name: str) -> dict:
    """Make (or read) the cached log; the simulation's CPU time if it had to be made."""
    from tslam import datasets

    t0, w0 = time.process_time(), time.perf_counter()
    path = datasets.simulated_path(name)
    cpu_s = time.process_time() - t0
    return {"log": name, "path": str(path), "cpu_s": cpu_s, "wall_s": time.perf_counter() - w0}


def hour_windows(n_steps: int) -> dict[int, tuple[int, int]]:
    """``{hour: (first, end)}``: the whisks of the hour before each mark that fits the log."""
    out = {}
    for h in MARKS_H:
        end = h * WHISKS_PER_HOUR
        if end <= n_steps:
            out[h] = (end - WHISKS_PER_HOUR, end)
    return out


def _hour_record(backend, cpu_ms, start) -> dict:
    import numpy as np

    out = {"cpu_ms_mean": float(np.mean(cpu_ms)), "cpu_s_so_far": time.process_time() - start}
    diagnostics = backend.diagnostics() if hasattr(backend, "diagnostics") else {}
    for key in (
        "n_keyframes",
        "n_candidates",
        "n_matches",
        "loops_added",
        "match_time_s",
        "isam_time_s",
        "map_storage_bytes",
    ):
        if key in diagnostics:
            out[key] = diagnostics[key]
    return out


class _first:
    """The first ``n`` whisks of a source's arrays (t, ground truth, input) for scoring."""

    def __init__(self, src, n):
        self.t, self.ground_truth = src.t[:n], src.ground_truth[:n]
        self.input_poses = src.input_poses[:n]


def worker(method: str, name: str, cpu_cap_s: float | None = None) -> dict:
    """One back-end on the whole log (a name or a log file) in this process (called in a child
    by :func:`main`)."""
    import resource

    import numpy as np

    from tslam import metrics, sources
    from tslam.backends.base import make_backend

    src = sources.open_source(name, 1.0, None, None)
    settings = dict(PF_SETTINGS) if method == "pf" else {}
    backend, effective = make_backend(method, settings, src.context, np.random.default_rng(0))
    n = src_steps = src.n_steps
    cpu_ms = np.empty(n)
    poses = np.empty((n, 3))
    storage = []
    grids = getattr(backend, "grids", None)
    marks = {h: end for h, (_, end) in hour_windows(n).items()}
    storage_at = {}
    by_hour = []  # per completed hour: mean CPU ms per whisk and the back-end's counters
    clock = time.process_time
    start = clock()
    done = 0
    for step in src.steps():
        t0 = clock()
        poses[step.index] = backend.step(step)
        cpu_ms[step.index] = (clock() - t0) * 1e3
        done = step.index + 1
        if grids is not None and (step.index % 50 == 0 or done in marks.values()):
            storage.append(grids.storage_bytes())
            for h, end in marks.items():
                if done == end:
                    storage_at[h] = storage[-1]
        if done % WHISKS_PER_HOUR == 0:
            by_hour.append(_hour_record(backend, cpu_ms[done - WHISKS_PER_HOUR : done], start))
            print(f"{method}: hour {len(by_hour)}: {by_hour[-1]}", file=sys.stderr, flush=True)
        if cpu_cap_s is not None and clock() - start > cpu_cap_s:
            break
    steps_cpu_s = clock() - start
    if done < n:  # stopped at the CPU cap: score and smooth what was run
        src = _first(src, done)
        poses, cpu_ms, n = poses[:done], cpu_ms[:done], done
    finish = getattr(backend, "smoothed", None)
    t0 = clock()
    smoothed = finish() if finish is not None else None
    smoothing_cpu_s = clock() - t0
    ref, inp = (src.t, src.ground_truth), (src.t, src.input_poses)
    online = metrics.evaluate(src.t, poses, reference=ref, odometry=inp)
    out = {
        "method": method,
        "log": name,
        "n_whisks": n,
        "stopped_at_cpu_cap_s": cpu_cap_s if n < src_steps else None,
        "by_hour": by_hour,
        "settings": {k: effective.get(k) for k in settings},
        "steps_cpu_s": steps_cpu_s,
        "smoothing_cpu_s": smoothing_cpu_s,
        "total_cpu_s": steps_cpu_s + smoothing_cpu_s,
        "first_step_cpu_ms": float(cpu_ms[0]),
        "per_hour": {},
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "metrics": {k: online.get(k) for k in ("E_m", "E_in_m", "omega", "error_max_m")},
        "load_average": os.getloadavg(),
    }
    if smoothed is not None:
        s = metrics.evaluate(src.t, np.asarray(smoothed, float), reference=ref, odometry=inp)
        out["metrics_smoothed"] = {k: s.get(k) for k in ("E_m", "omega", "error_max_m")}
    for h, (a, b) in hour_windows(n).items():
        window = cpu_ms[max(a, 1) : b]  # the first step loads numba's cache: left out
        out["per_hour"][str(h)] = {
            "whisks": [a, b],
            "cpu_ms_mean": float(window.mean()),
            "cpu_ms_median": float(np.median(window)),
            "cpu_ms_p95": float(np.percentile(window, 95)),
        }
        if h in storage_at:
            out["per_hour"][str(h)]["map_storage_mb"] = storage_at[h] / 1e6
    if storage:
        spec = backend.model.spec
        out["map_storage_mb_peak"] = max(storage) / 1e6
        out["map_unshared_mb"] = backend.n * spec.nx * spec.ny * 2 / 1e6
        out["map_cells"] = [spec.ny, spec.nx]
    diagnostics = backend.diagnostics() if hasattr(backend, "diagnostics") else {}
    for key in (
        "map_pool_bytes",
        "n_keyframes",
        "n_candidates",
        "loops_added",
        "match_time_s",
        "isam_time_s",
    ):
        if key in diagnostics and not isinstance(diagnostics[key], list | dict):
            out[key] = diagnostics[key]
    return out


def _child(args: list[str]) -> dict:
    env = dict(os.environ, NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1")
    cmd = [sys.executable, __file__, "--child", *args]
    done = subprocess.run(cmd, env=env, stdout=subprocess.PIPE, text=True)  # progress: stderr
    if done.returncode != 0:
        raise SystemExit(f"bench_scale: {' '.join(args)} failed (exit {done.returncode})")
    return json.loads(done.stdout.strip().splitlines()[-1])


def verdicts(results: dict) -> list[str]:
    """The targets, each met or not, in words."""
    lines = []
    for method in ("pf", "graph"):
        r = results.get(method)
        if not r:
            continue
        hours = r["per_hour"]
        first, last = hours.get("1"), hours.get(str(max(int(h) for h in hours)))
        if first and last and last is not first:
            ratio = last["cpu_ms_mean"] / first["cpu_ms_mean"]
            r["flat_ratio_mean"] = ratio
            met = "met" if ratio <= TARGETS["flat_ratio"] else "NOT met"
            lines.append(
                f"{method}: CPU per whisk, last hour / hour 1 = {ratio:.2f} (mean), "
                f"target <= {TARGETS['flat_ratio']:.2f}: {met}"
            )
            contacts = results.get("contacts_per_whisk_by_hour") or []
            h_last = max(int(h) for h in hours)
            if len(contacts) >= h_last:
                per_contact = ratio * contacts[0] / contacts[h_last - 1]
                lines.append(
                    f"{method}: the same per contact (hour 1 has {contacts[0]:.1f} contacts a "
                    f"whisk, hour {h_last} {contacts[h_last - 1]:.1f}): {per_contact:.2f}"
                )
        if method == "pf" and "map_storage_mb_peak" in r:
            met = "met" if r["map_storage_mb_peak"] <= TARGETS["pf_storage_mb"] else "NOT met"
            lines.append(
                f"pf: map storage peak {r['map_storage_mb_peak']:.1f} MB "
                f"(unshared {r['map_unshared_mb']:.0f} MB), target <= "
                f"{TARGETS['pf_storage_mb']:.0f} MB: {met}"
            )
        if method == "graph" and r.get("stopped_at_cpu_cap_s"):
            lines.append(
                f"graph: stopped at the CPU cap ({r['stopped_at_cpu_cap_s']:.0f} s) after "
                f"{r['n_whisks']} whisks ({r['n_whisks'] / WHISKS_PER_HOUR:.1f} h) of the log: "
                f"whole log within {TARGETS['graph_cpu_s']:.0f} CPU s: NOT met"
            )
        elif method == "graph":
            met = "met" if r["total_cpu_s"] <= TARGETS["graph_cpu_s"] else "NOT met"
            lines.append(
                f"graph: whole log {r['total_cpu_s']:.0f} CPU s, target <= "
                f"{TARGETS['graph_cpu_s']:.0f} s: {met}"
            )
    return lines


def contacts_by_hour(path: str) -> list[float]:
    """Mean contacts per whisk in each hour of a log file: the work a whisk brings the back-ends
    (a filter's step costs about in proportion)."""
    import numpy as np

    with np.load(path, allow_pickle=True) as log:
        contact = log["contact"]
    hours = len(contact) // WHISKS_PER_HOUR
    return [
        float(contact[h * WHISKS_PER_HOUR : (h + 1) * WHISKS_PER_HOUR].sum(axis=1).mean())
        for h in range(hours)
    ]


def report(results: dict) -> str:
    contacts = ", ".join(f"{c:.1f}" for c in results.get("contacts_per_whisk_by_hour", []))
    lines = [
        f"log {results['simulate']['log']}: simulated in {results['simulate']['cpu_s']:.0f} "
        "CPU s (0 when cached)",
        f"contacts per whisk in each hour: {contacts}",
    ]
    for method in ("pf", "graph"):
        r = results.get(method)
        if not r:
            continue
        lines.append(
            f"{method}: {r['n_whisks']} whisks, {r['total_cpu_s']:.1f} CPU s "
            f"(smoothing {r['smoothing_cpu_s']:.1f} s), peak RSS {r['peak_rss_mb']:.0f} MiB, "
            f"E {r['metrics']['E_m']:.3f} m, Omega {r['metrics']['omega']:.3f}, largest error "
            f"{r['metrics']['error_max_m']:.2f} m"
        )
        hourly = ", ".join(f"{h['cpu_ms_mean']:.2f}" for h in r.get("by_hour", []))
        lines.append(f"  mean CPU ms per whisk in each hour: {hourly}")
        for h, w in r["per_hour"].items():
            extra = f", map {w['map_storage_mb']:.1f} MB" if "map_storage_mb" in w else ""
            lines.append(
                f"  hour {h:>2}: CPU per whisk mean {w['cpu_ms_mean']:.3f} ms, median "
                f"{w['cpu_ms_median']:.3f} ms, p95 {w['cpu_ms_p95']:.3f} ms{extra}"
            )
    return "\n".join(lines + verdicts(results))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--hours", type=float, default=10.0, help="log length (2770 whisks an hour)")
    p.add_argument("--seed", type=int, default=101, help="the simulator seed")
    p.add_argument("--methods", default="pf,graph")
    p.add_argument("--log", help="a log file made before (skips the simulation stage)")
    p.add_argument(
        "--cpu-cap",
        type=float,
        default=None,
        help="stop a back-end after this many CPU s of steps (it then scores what it ran)",
    )
    p.add_argument("--out", default=str(RESULTS / "bench_scale.json"))
    p.add_argument(
        "--report", action="store_true", help="rewrite the report from the stored figures"
    )
    p.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        kind, name, *cap = args.child
        cap = float(cap[0]) if cap else None
        out = simulate(name) if kind == "simulate" else worker(kind, name, cap)
        print(json.dumps(out))
        return 0
    if args.report:
        results = json.loads(Path(args.out).read_text())
        return _write(results, args.out)
    name = log_name(args.hours, args.seed)
    results = {"log": name, "whisks_per_hour": WHISKS_PER_HOUR, "targets": TARGETS}
    if args.log:
        results["simulate"] = {"log": name, "path": args.log, "cpu_s": 0.0, "given": True}
    else:
        results["simulate"] = _child(["simulate", name])
    print(f"log ready: {name} ({results['simulate']['cpu_s']:.0f} CPU s)", flush=True)
    for method in args.methods.split(","):
        # the cached file itself: a name would be re-simulated if tslam/robot changed meanwhile
        cap = [] if args.cpu_cap is None else [str(args.cpu_cap)]
        results[method] = _child([method, results["simulate"]["path"], *cap])
        print(f"{method} done: {results[method]['total_cpu_s']:.0f} CPU s", flush=True)
        Path(args.out).with_suffix(".partial.json").write_text(json.dumps(results, indent=1))
    return _write(results, args.out)


def _write(results: dict, out: str) -> int:
    results["contacts_per_whisk_by_hour"] = contacts_by_hour(results["simulate"]["path"])
    text = report(results)
    results["verdicts"] = verdicts(results)
    Path(out).write_text(json.dumps(results, indent=1, sort_keys=True) + "\n")
    Path(out).with_suffix(".md").write_text("```\n" + text + "\n```\n")
    print(text)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
