"""The real-log benchmark's report: each method's figures on a CARMEN log, the tables and the
maps (``benchmarks/sweeps/laser.yaml``, summarised by :func:`summarise`).

Per log and method (:func:`method_row`): the relation errors where the log has Kümmerle relations
(mean and std, absolute and squared, translation and rotation), the graph's loops (tried,
added, rejected and why, their residuals after smoothing: :func:`loop_figures`), the
reference-free free-space contradiction of the poses (:func:`contradiction`), CPU seconds, ms
per scan and the run's peak memory. A stochastic method's row (``pf``) is its median run over
seeds: by relation error, else by contradiction. :func:`table` and :func:`overview` are the
Markdown tables, :func:`figure` every scan's beam ends placed with each method's poses and
:func:`backend_map_figure` the back-ends' own maps.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

#: The order of the methods in the tables: the simplest first.
ORDER = ("dead-reckoning", "scan-matching", "pf", "graph")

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


def method_row(result, scans=None) -> dict:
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
        + "; each run's own CPU seconds; peak RSS: its worker's during the run, which holds"
        " what earlier runs in that worker left resident (a run's own: `tslam run` on its own)"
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
        row = method_row(res)
        scored = np.isfinite(row["trans_abs_mean_m"])
        error = (
            f"{row['trans_abs_mean_m']:.3f} ± {row['trans_abs_std_m']:.3f} m, " if scored else ""
        )
        ax.set_title(f"{method}: {error}CPU {row['cpu_s']:.0f} s")
        _in_metres(ax)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    return _save(fig, title, path)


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
        _in_metres(ax)
    return _save(fig, title, path)


def _in_metres(ax) -> None:
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def _save(fig, title: str, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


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


def summarise(folder) -> dict:
    """A finished laser sweep ``folder`` (:mod:`tslam.sweep`): per log, its rows (a stochastic
    method's median run), ``bench_<log>.json``, ``.md``, ``_maps.png`` and
    ``_backend_maps.png``, and across the logs ``bench_laser.json`` and ``.md``, all written
    into ``folder``. Returns ``{"logs": [each log's summary]}``."""
    from tslam import datasets, laser, sweep
    from tslam.logs import carmen
    from tslam.run import RunResult, jsonable

    folder = Path(folder)
    records = [r for r in sweep.read_store(folder) if r.get("status") == "ok"]
    if not records:
        raise ValueError(f"{folder}: no successful run in the store")
    by_log: dict[str, dict[str, list]] = {}  # logs in the sweep's order, methods in ORDER's
    order = {m: i for i, m in enumerate(ORDER)}
    for r in records:
        by_log.setdefault(r["log"], {})
    for r in sorted(records, key=lambda r: (order.get(r["method"], len(order)), r["seed"])):
        by_log[r["log"]].setdefault(r["method"], []).append(r)
    summaries = []
    cfg = laser.load_config()
    for log, methods in by_log.items():
        name = log_name(log)
        path, _ = datasets.resolve(log)
        runs = {m: [RunResult.load(folder / r["folder"]) for r in rs] for m, rs in methods.items()}
        n_steps = max(len(res.poses) for rs in runs.values() for res in rs)
        scans = laser.Scans(carmen.read_carmen(path), cfg.front_end, n_steps)
        some = next(iter(runs.values()))[0]
        n_relations = int((some.metrics or {}).get("relations_n", 0) or 0)
        rank = "trans_abs_mean_m" if n_relations else "contradiction"
        results, summary = {}, {
            "name": name, "log": str(log), "n_steps": n_steps, "n_relations": n_relations,
            "config": "tslam/data/config/laser.yaml (packaged)",
            "host_note": f"{os.cpu_count()} cores shared with other jobs "
            f"(load {os.getloadavg()[0]:.1f} when summarised)",
            "methods": {},
        }  # fmt: skip
        for method, rs in runs.items():
            rows = sorted(((res, method_row(res, scans)) for res in rs), key=lambda x: x[1][rank])
            res, best = rows[(len(rows) - 1) // 2]
            results[method] = res
            seeds = [
                {"seed": int(r.seed), **{k: v for k, v in w.items() if k not in ("settings", "diagnostics")}}
                for r, w in sorted(rows, key=lambda x: x[0].seed)
            ]  # fmt: skip
            summary["methods"][method] = best | {"seed": int(res.seed), "seeds": seeds}
        summary = json.loads(json.dumps(jsonable(summary, nonfinite=None)))
        (folder / f"bench_{name}.json").write_text(json.dumps(summary, indent=2) + "\n")
        (folder / f"bench_{name}.md").write_text(table(summary))
        figure(
            scans, results, folder / f"bench_{name}_maps.png",
            f"{name}: every scan's beam ends placed by each method (the output poses: smoothed "
            "where the method smooths), zoomed to the map",
        )  # fmt: skip
        backend_map_figure(
            results, folder / f"bench_{name}_backend_maps.png", f"{name}: the back-ends' own maps"
        )
        summaries.append(summary)
    (folder / "bench_laser.json").write_text(json.dumps(summaries, indent=2) + "\n")
    text = "\n".join([overview(summaries), *(table(s) for s in summaries)])
    (folder / "bench_laser.md").write_text(text)
    return {"logs": summaries}
