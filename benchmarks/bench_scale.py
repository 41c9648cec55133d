"""Scale: a 10-hour log in the building world, ``pf`` at N_P = 100 and ``graph`` on all of it.

    .venv/bin/python benchmarks/bench_scale.py                  # simulate (cached), pf, graph
    .venv/bin/python benchmarks/bench_scale.py --methods pf     # one back-end
    .venv/bin/python benchmarks/bench_scale.py --hours 1        # a quick look (hour marks <= 1)
    .venv/bin/python benchmarks/bench_scale.py --set front_end=submaps --methods graph \
        --out benchmarks/results/bench_scale_submaps.json       # a setting for the back-ends
    .venv/bin/python benchmarks/bench_scale.py --report         # the report again, from the JSON

The figures stored here were made by the commands of docs/simulator.md's scale section (with
``--log FILE.npz``, the cached 10-hour log, and ``--cpu-cap 330`` for ``graph``: the target is
the whole log in 300 CPU s, so a run stopped at the cap has missed it).

The log is ``sim:building:exploration:WHISKS@SEED``: the building world (9 m x 8 m, five rooms
and a corridor), the exploration behaviour, 2770 whisks an hour (the paper's 2857 whisks in 62
minutes), 27,700 for 10 hours; it is simulated once and cached like every simulated dataset.
Each run is a fresh process (its peak RSS is its own), one after the other:

- ``simulate``: the log's simulation CPU time (0 where it was cached);
- ``pf``: full SLAM at lambda = 1, N_P = 100, a 10 m x 10 m map over the whole building (800 x
  800 cells of 12.5 mm: ``extent_m = 10``), one core (``NUMBA_NUM_THREADS=1``); run 3 times
  (``--repeat pf=3``): the runs compute the same thing, and the medians of their CPU figures
  are reported (this machine's timing varies by tens of percent with the other jobs);
- ``graph``: the pose-graph back-end with its defaults (``--set KEY=VALUE`` changes one, for
  every back-end that has it), and its smoothing at the end; run once.

Per whisk it records the CPU time of ``step()`` (``time.process_time``, all threads of the
process; wall-clock time on this shared machine is inflated by the other jobs), and reports
the mean and median CPU per whisk over the whisks of hour 1, hour 3 and hour 10 (the last
hour before each mark) with the ratio of hour 10 to hour 1 (the target: within 20 %), the whole
log's CPU, and for ``pf`` the map storage (live shared tiles, their counts and the tile tables,
:meth:`tslam.grid.SharedGrids.storage_bytes`) at each mark and at its peak (target: at most
50 MB) beside what 100 unshared maps would take. For ``graph`` it reports the iSAM2 and the
matching time of each hour (the back-end's own timers).

That ratio mixes two things: the filter's cost for a given whisk, and the whisks themselves
(in this log hour 1 has 4.6 contacts a whisk, later hours 11-14, and a contact's blob costs
more than a free point). So at each mark ``pf`` is also **probed** at equal workload: the
same ``PROBE_WHISKS`` whisks (from the middle of the log) are replayed on copies of the filter
as it is at the mark (its cloud moved rigidly onto the truth at the window's start), and their
CPU per whisk compared across the marks (the median and the least of the replays). The probe
is a diagnosis printed beside the target's verdict, not a replacement for it: both are stated.
Metrics of the online estimate (E, Omega, the largest unaligned error) say whether the run is
one worth timing. Writes
``benchmarks/results/bench_scale.json`` (``--out``) and its ``.md`` and prints the figures.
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
PROBE_WHISKS = 500  # whisks each probe replays (pf)
PROBE_REPLAYS = 5  # replays per probe (one computation: they differ by the machine alone)
REPEATS = {"pf": 3, "graph": 1}  # runs per back-end, their medians reported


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


def method_settings(method: str, overrides: dict) -> dict:
    """The settings a back-end runs with here: ``PF_SETTINGS`` for ``pf``, then those of
    ``overrides`` (``--set``) that the back-end has."""
    from tslam.backends.base import resolve_backend, settings_model

    model = settings_model(resolve_backend(method))
    fields = set(model.model_fields) if model is not None else set()
    out = dict(PF_SETTINGS) if method == "pf" else {}
    out.update({k: v for k, v in overrides.items() if k in fields})
    return out


def probe_window(n_steps: int) -> tuple[int, int]:
    """The whisks every probe replays: ``PROBE_WHISKS`` from the middle of the log."""
    first = max(1, n_steps // 2)
    return first, min(n_steps, first + PROBE_WHISKS)


def probe(backend, probe_steps, start_pose, replays: int = PROBE_REPLAYS) -> dict:
    """CPU ms per whisk of the filter as it is now on the fixed ``probe_steps``: the same
    observations at every mark, so a difference is the filter's state (map size, tile
    sharing), not the workload. Each replay steps a copy, its cloud moved rigidly so that its
    output pose sits at ``start_pose`` (the truth at the window's start: the probe's points
    then fall where the log's did, inside the map). The replays are one computation (the copy
    holds the generator's state too), so they differ only by the machine's load: the median
    and the minimum (the least disturbed) of their means are kept."""
    import copy

    import numpy as np

    from tslam import geometry

    history, backend._history = backend._history, []  # the ancestry is not stepped: not copied
    try:
        means = []
        for _ in range(replays):
            twin = copy.deepcopy(backend)
            rel = geometry.ominus(twin.poses, twin.poses[twin.best])
            twin._set_poses(geometry.compose(np.asarray(start_pose, float), rel))
            cpu = []
            for step in probe_steps:
                t0 = time.process_time()
                twin.step(step)
                cpu.append(time.process_time() - t0)
            means.append(1e3 * float(np.mean(cpu)))
            del twin
    finally:
        backend._history = history
    return {
        "cpu_ms_mean": float(np.median(means)),
        "cpu_ms_min": float(np.min(means)),
        "cpu_ms_replays": means,
    }


def worker(method: str, name: str, cpu_cap_s: float | None = None, overrides=None) -> dict:
    """One back-end on the whole log (a name or a log file) in this process (called in a child
    by :func:`main`)."""
    import itertools
    import resource

    import numpy as np

    from tslam import metrics, sources
    from tslam.backends.base import make_backend

    src = sources.open_source(name, 1.0, None, None)
    settings = method_settings(method, overrides or {})
    backend, effective = make_backend(method, settings, src.context, np.random.default_rng(0))
    # only pf is probed: a copy of graph's iSAM2 cannot be made (and its growth is its own)
    probe_at, probe_steps = None, None
    if method == "pf":
        a, b = probe_window(src.n_steps)
        probe_steps = list(itertools.islice(src.steps(), a, b))
        probe_at = {"whisks": [a, b], "start_pose": src.ground_truth[a].tolist()}
    probes = {}
    n = src_steps = src.n_steps
    cpu_ms = np.empty(n)
    poses = np.empty((n, 3))
    storage = []
    grids = getattr(backend, "grids", None)
    marks = {h: end for h, (_, end) in hour_windows(n).items()}
    storage_at = {}
    by_hour = []  # per completed hour: mean CPU ms per whisk and the back-end's counters
    probe_cpu = [0.0]  # CPU of the probes, kept out of the run's own figures

    def clock():
        return time.process_time() - probe_cpu[0]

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
        if probe_steps is not None and done in marks.values():
            p0 = time.process_time()
            hour = next(h for h, end in marks.items() if end == done)
            probes[str(hour)] = probe(backend, probe_steps, probe_at["start_pose"])
            probe_cpu[0] += time.process_time() - p0
            print(f"{method}: probe at hour {hour}: {probes[str(hour)]}", file=sys.stderr)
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
        "front_end": effective.get("front_end"),
        "steps_cpu_s": steps_cpu_s,
        "smoothing_cpu_s": smoothing_cpu_s,
        "total_cpu_s": steps_cpu_s + smoothing_cpu_s,
        "first_step_cpu_ms": float(cpu_ms[0]),
        "per_hour": {},
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "metrics": {k: online.get(k) for k in ("E_m", "E_in_m", "omega", "error_max_m")},
        "load_average": os.getloadavg(),
    }
    if probe_at is not None:
        out["probe"] = {
            **probe_at,
            "contacts_per_whisk": float(np.mean([len(s.contacts) for s in probe_steps])),
            "free_per_whisk": float(np.mean([len(s.free) for s in probe_steps])),
            "replays": PROBE_REPLAYS,
            "at_hour": probes,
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
    diagnostics = backend.diagnostics() if hasattr(backend, "diagnostics") else {}
    if storage:
        spec = backend.model.spec
        # the filter's own peak is taken after every fusion; the samples here every 50 whisks
        # missed it (it comes in the first 100 whisks, while the particles still diverge)
        peak = max(max(storage), diagnostics.get("map_storage_bytes_peak", 0))
        out["map_storage_mb_peak"] = peak / 1e6
        out["map_storage_mb_peak_sampled"] = max(storage) / 1e6
        out["map_unshared_mb"] = backend.n * spec.nx * spec.ny * 2 / 1e6
        out["map_cells"] = [spec.ny, spec.nx]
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
    """``args`` in a fresh process (``--child KIND LOG [CAP [SETTINGS_JSON]]``): its JSON."""
    env = dict(os.environ, NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1")
    cmd = [sys.executable, __file__, "--child", *args]
    done = subprocess.run(cmd, env=env, stdout=subprocess.PIPE, text=True)  # progress: stderr
    if done.returncode != 0:
        raise SystemExit(f"bench_scale: {' '.join(args)} failed (exit {done.returncode})")
    return json.loads(done.stdout.strip().splitlines()[-1])


def verdicts(results: dict) -> list[str]:
    """The targets, each met or not, in words; for ``pf`` also the equal-workload figure (the
    probes), which is a diagnosis beside the target, not the target."""
    lines = []
    for method in ("pf", "graph"):
        r = results.get(method)
        if not r:
            continue
        label = f"{method} (front_end {r['front_end']})" if r.get("front_end") else method
        hours = r["per_hour"]
        h_last = max((int(h) for h in hours), default=None)
        first, last = hours.get("1"), hours.get(str(h_last))
        if first and last and h_last != 1:
            ratio = last["cpu_ms_mean"] / first["cpu_ms_mean"]
            r["flat_ratio_mean"] = ratio
            met = "met" if ratio <= TARGETS["flat_ratio"] else "NOT met"
            runs = f", median of {r['repeats']} runs" if r.get("repeats", 1) > 1 else ""
            lines.append(
                f"{label}: CPU per whisk, hour {h_last} / hour 1 = {ratio:.2f} (means{runs}), "
                f"target <= {TARGETS['flat_ratio']:.2f}: {met}"
            )
        at = (r.get("probe") or {}).get("at_hour", {})
        if "1" in at and str(h_last) in at and h_last != 1:
            ratio = at[str(h_last)]["cpu_ms_mean"] / at["1"]["cpu_ms_mean"]
            least = at[str(h_last)]["cpu_ms_min"] / at["1"]["cpu_ms_min"]
            r["probe_ratio"], r["probe_ratio_min"] = ratio, least
            within = "within" if max(ratio, least) <= TARGETS["flat_ratio"] else "NOT within"
            lines.append(
                f"{method}: at equal workload (the same {PROBE_WHISKS} whisks replayed on the "
                f"filter at each mark) hour {h_last} / hour 1 = {ratio:.2f} (medians), "
                f"{least:.2f} (minima): {within} 20 %"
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
                f"{label}: stopped at the CPU cap ({r['stopped_at_cpu_cap_s']:.0f} s) after "
                f"{r['n_whisks']} whisks ({r['n_whisks'] / WHISKS_PER_HOUR:.1f} h) of the log: "
                f"whole log within {TARGETS['graph_cpu_s']:.0f} CPU s: NOT met"
            )
        elif method == "graph":
            met = "met" if r["total_cpu_s"] <= TARGETS["graph_cpu_s"] else "NOT met"
            lines.append(
                f"{label}: whole log {r['total_cpu_s']:.0f} CPU s, target <= "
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


def _deltas(by_hour: list[dict], key: str) -> list[float]:
    """Per hour, the increase of a cumulative counter of :func:`_hour_record`."""
    values = [h.get(key, 0.0) for h in by_hour]
    return [b - a for a, b in zip([0.0, *values[:-1]], values, strict=True)]


def report(results: dict) -> str:
    contacts = results.get("contacts_per_whisk_by_hour", [])
    lines = [
        f"log {results['simulate']['log']}: simulated in {results['simulate']['cpu_s']:.0f} "
        "CPU s (0 when cached)",
        "contacts per whisk in each hour: " + ", ".join(f"{c:.1f}" for c in contacts),
    ]
    if results.get("overrides"):
        lines.append(f"settings given: {results['overrides']}")
    for method in ("pf", "graph"):
        r = results.get(method)
        if not r:
            continue
        front = f", front_end {r['front_end']}" if r.get("front_end") else ""
        if r.get("merged_from"):
            front += f" (an earlier run, from {Path(r['merged_from']).name})"
        runs = ""
        if r.get("repeats", 1) > 1:
            each = ", ".join(f"{v:.1f}" for v in r["total_cpu_s_runs"])
            runs = f" (median of {r['repeats']} runs: {each})"
        lines.append(
            f"{method}{front}: {r['n_whisks']} whisks, {r['total_cpu_s']:.1f} CPU s{runs} "
            f"(smoothing {r['smoothing_cpu_s']:.1f} s), peak RSS {r['peak_rss_mb']:.0f} MiB, "
            f"E {r['metrics']['E_m']:.3f} m, Omega {r['metrics']['omega']:.3f}, largest error "
            f"{r['metrics']['error_max_m']:.2f} m"
        )
        by_hour = r.get("by_hour", [])
        lines.append(
            "  mean CPU ms per whisk in each hour: "
            + ", ".join(f"{h['cpu_ms_mean']:.2f}" for h in by_hour)
        )
        if by_hour and "isam_time_s" in by_hour[0]:
            for key, label in (("isam_time_s", "iSAM2"), ("match_time_s", "matching")):
                lines.append(
                    f"  {label} s in each hour (the back-end's own wall-clock timers): "
                    + ", ".join(f"{v:.1f}" for v in _deltas(by_hour, key))
                )
        for h, w in sorted(r["per_hour"].items(), key=lambda kv: int(kv[0])):
            extra = f", map {w['map_storage_mb']:.1f} MB" if "map_storage_mb" in w else ""
            if len(contacts) >= int(h):
                extra += f", {contacts[int(h) - 1]:.1f} contacts a whisk"
            lines.append(
                f"  hour {h:>2}: CPU per whisk mean {w['cpu_ms_mean']:.3f} ms, median "
                f"{w['cpu_ms_median']:.3f} ms, p95 {w['cpu_ms_p95']:.3f} ms{extra}"
            )
        if r.get("probe"):
            pr = r["probe"]
            lines.append(
                f"  probe: whisks {pr['whisks'][0]}-{pr['whisks'][1]} ({pr['contacts_per_whisk']:.1f}"
                f" contacts, {pr['free_per_whisk']:.0f} free points a whisk) replayed "
                f"{pr['replays']} times on a copy of the filter at each mark: "
                + ", ".join(
                    f"hour {h} {p['cpu_ms_mean']:.3f} ms (least {p['cpu_ms_min']:.3f})"
                    for h, p in sorted(pr["at_hour"].items(), key=lambda kv: int(kv[0]))
                )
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
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="a setting for the back-ends that have it (e.g. front_end=submaps); repeatable",
    )
    p.add_argument(
        "--repeat",
        action="append",
        metavar="METHOD=COUNT",
        help=f"runs of a back-end, medians reported (default {REPEATS})",
    )
    p.add_argument(
        "--merge",
        metavar="FILE",
        help="take the back-ends not run now from this earlier results file (one report)",
    )
    p.add_argument("--out", default=str(RESULTS / "bench_scale.json"))
    p.add_argument(
        "--report", action="store_true", help="rewrite the report from the stored figures"
    )
    p.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        kind, name, *rest = args.child
        cap = float(rest[0]) if rest and rest[0] != "none" else None
        overrides = json.loads(rest[1]) if len(rest) > 1 else {}
        out = simulate(name) if kind == "simulate" else worker(kind, name, cap, overrides)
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
    overrides = dict(parse_setting(text) for text in args.set or [])
    results["overrides"] = overrides
    repeats = {**REPEATS, **dict(parse_repeat(text) for text in args.repeat or [])}
    for method in args.methods.split(","):
        # the cached file itself: a name would be re-simulated if tslam/robot changed meanwhile
        cap = "none" if args.cpu_cap is None else str(args.cpu_cap)
        runs = []
        for r in range(repeats.get(method, 1)):
            runs.append(_child([method, results["simulate"]["path"], cap, json.dumps(overrides)]))
            print(f"{method} run {r + 1}: {runs[-1]['total_cpu_s']:.0f} CPU s", flush=True)
        results[method] = combine_runs(runs)
        Path(args.out).with_suffix(".partial.json").write_text(json.dumps(results, indent=1))
    if args.merge:
        earlier = json.loads(Path(args.merge).read_text())
        for method in ("pf", "graph"):
            if method in earlier and method not in results:
                results[method] = {**earlier[method], "merged_from": args.merge}
                results.setdefault("overrides_merged", {})[method] = earlier.get("overrides")
    return _write(results, args.out)


def parse_setting(text: str) -> tuple[str, object]:
    """``KEY=VALUE`` (the value read as YAML: ``map``, ``0.1``, ``true``)."""
    import yaml

    key, sep, value = text.partition("=")
    if not sep or not key:
        raise SystemExit(f"bench_scale: --set {text!r}: expected KEY=VALUE")
    return key.strip(), yaml.safe_load(value)


def parse_repeat(text: str) -> tuple[str, int]:
    """``METHOD=COUNT``."""
    method, sep, count = text.partition("=")
    if not sep or not count.isdigit() or int(count) < 1:
        raise SystemExit(f"bench_scale: --repeat {text!r}: expected METHOD=COUNT (COUNT >= 1)")
    return method.strip(), int(count)


def combine_runs(runs: list[dict]) -> dict:
    """The first run's record with its CPU figures replaced by the medians over ``runs`` (the
    runs are one deterministic computation: only the machine's timing differs between them)."""
    import numpy as np

    out = dict(runs[0])
    out["repeats"] = len(runs)
    for key in ("steps_cpu_s", "smoothing_cpu_s", "total_cpu_s", "peak_rss_mb"):
        out[key + "_runs"] = [r[key] for r in runs]
        out[key] = float(np.median(out[key + "_runs"]))
    for h, window in out["per_hour"].items():
        for key in ("cpu_ms_mean", "cpu_ms_median", "cpu_ms_p95"):
            values = [r["per_hour"][h][key] for r in runs]
            window[key + "_runs"] = values
            window[key] = float(np.median(values))
    for i, hour in enumerate(out["by_hour"]):
        values = [r["by_hour"][i]["cpu_ms_mean"] for r in runs if len(r["by_hour"]) > i]
        hour["cpu_ms_mean"] = float(np.median(values))
    if "probe" in out:
        for h, p in out["probe"]["at_hour"].items():
            p["cpu_ms_mean_runs"] = [r["probe"]["at_hour"][h]["cpu_ms_mean"] for r in runs]
            p["cpu_ms_mean"] = float(np.median(p["cpu_ms_mean_runs"]))
            p["cpu_ms_min"] = float(min(r["probe"]["at_hour"][h]["cpu_ms_min"] for r in runs))
    return out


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
