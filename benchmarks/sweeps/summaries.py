"""Summary functions of the accuracy benchmarks: each reads one finished sweep folder.

A sweep file names one with ``summary: summaries.py:NAME``; ``tslam bench`` calls it once every
run is in the store and writes what it returns to the folder's ``summary.json``
(:func:`tslam.sweep.write_summary`). Each reads the store (:func:`tslam.sweep.read_store`) and,
where it needs the arrays, the runs' folders (:meth:`tslam.run.RunResult.load`); none runs
anything. Rows are sorted by seed, and every figure is computed from the stored runs alone.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from tslam import sweep
from tslam.run import RunResult

#: The largest unaligned position error that still counts as keeping track (the brief's "loss
#: of track" as the localisation benchmark reads it).
LOST_M = 0.3


def _runs(folder: Path) -> list[tuple[dict, RunResult]]:
    """The sweep's successful runs as (store record, loaded result), by seed."""
    records = [r for r in sweep.read_store(folder) if r.get("status") == "ok"]
    if not records:
        raise ValueError(f"{folder}: no successful run in the store")
    records.sort(key=lambda r: (sorted(r["params"].items()), r["seed"]))
    return [(r, RunResult.load(Path(folder) / r["folder"])) for r in records]


def unaligned_error(res: RunResult) -> np.ndarray:
    """Each whisk's position error against the truth without alignment (the filter starts at
    the true pose), metres, shape (N,)."""
    return np.hypot(*(res.poses[:, :2] - res.ground_truth[:, :2]).T)


def localisation_row(res: RunResult) -> dict:
    err = unaligned_error(res)
    m = res.metrics
    return {
        "seed": res.seed,
        "E_m": m["E_m"],
        "E_in_m": m["E_in_m"],
        "omega": m["omega"],
        "zeta_1800s": m["zeta_1800s"],
        "omega_last": m["omega_last"],
        "E_m_smoothed": res.metrics_smoothed["E_m"],
        "max_unaligned_error_m": float(err.max()),
        "median_unaligned_error_m": float(np.median(err)),
        "whisk_of_max": int(np.argmax(err)),
        "whisks_over_lost_m": int(np.sum(err >= LOST_M)),
        "ms_per_step_median": res.timing["ms_per_step_median"],
        # the filter's own uncertainty against its error (tslam.metrics.consistency)
        "nees_median": m["nees_median"],
        "nees_outside_999": m["nees_outside_999"],
    }


def localisation_figures(rows: list[dict]) -> dict:
    """Pass: no run over 0.3 m and median E < 40 mm (the brief, after the paper's 37 mm).
    Beside it the paper's weaker reading: runs with omega_n > 1 at the last whisk."""
    e = np.array([r["E_m"] for r in rows])
    lost = [r["seed"] for r in rows if r["max_unaligned_error_m"] >= LOST_M]
    return {
        "runs": len(rows),
        "E_m_median": float(np.median(e)),
        "E_m_max": float(e.max()),
        "E_in_m": rows[0]["E_in_m"],
        "seeds_lost_track": lost,
        "largest_errors_m": sorted(round(r["max_unaligned_error_m"], 4) for r in rows),
        "seeds_omega_last_above_1": [r["seed"] for r in rows if r["omega_last"] > 1],
        "nees_outside_999_median": float(np.median([r["nees_outside_999"] for r in rows])),
        "nees_median_median": float(np.median([r["nees_median"] for r in rows])),
        "ms_per_step_median": float(np.median([r["ms_per_step_median"] for r in rows])),
        "pass": bool(not lost and np.median(e) < 0.040),
    }


def localisation(folder: Path) -> dict:
    """One localisation condition (pf_localisation*.yaml): its rows and its pass."""
    runs = _runs(folder)
    rows = [localisation_row(res) for _, res in runs]
    return {"settings": runs[0][1].settings, **localisation_figures(rows), "rows": rows}


def pf_particles(folder: Path) -> dict:
    """pf_particles.yaml: the localisation figures per particle count, and a figure of each
    run's largest error and the filter's consistency by count (``pf_particles.png``)."""
    by_count: dict[int, list[dict]] = {}
    settings = None
    for record, res in _runs(folder):
        n = int(record["params"]["n_particles"])
        by_count.setdefault(n, []).append({"n_particles": n, **localisation_row(res)})
        settings = {k: v for k, v in res.settings.items() if k != "n_particles"}
    out = {
        "settings": settings,
        "lost_m": LOST_M,
        "by_particles": {
            str(n): {**localisation_figures(rows), "rows": rows}
            for n, rows in sorted(by_count.items())
        },
    }
    out["figure"] = str(_particles_figure(out, Path(folder) / "pf_particles.png"))
    return out


def _particles_figure(out: dict, path: Path) -> Path:
    """Left: each run's largest unaligned error by particle count, against the 0.3 m line;
    right: the share of whisks with the truth outside the filter's own 99.9 % region."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    counts = [int(n) for n in out["by_particles"]]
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


def slam(folder: Path) -> dict:
    """One full-SLAM condition (pf_slam*.yaml). Pass: Omega < 1 and zeta(1800 s) < 1 in at
    least 9 of 10 runs (the brief), on the online output (the highest-posterior particle)."""
    runs = _runs(folder)
    rows = []
    for _, res in runs:
        m, sm = res.metrics, res.metrics_smoothed
        rows.append(
            {
                "seed": res.seed,
                "omega": m["omega"],
                "zeta_1800s": m["zeta_1800s"],
                "E_m": m["E_m"],
                "E_in_m": m["E_in_m"],
                "omega_last": m["omega_last"],
                "omega_smoothed": sm["omega"],
                "zeta_1800s_smoothed": sm["zeta_1800s"],
                "ms_per_step_median": res.timing["ms_per_step_median"],
                "total_s": res.timing["total_s"],
                "nees_median": m["nees_median"],
                "nees_outside_999": m["nees_outside_999"],
            }
        )
    om = np.array([r["omega"] for r in rows])
    ze = np.array([r["zeta_1800s"] for r in rows])
    both = int(np.sum((om < 1) & (ze < 1)))
    return {
        "settings": runs[0][1].settings,
        "n_particles": runs[0][1].settings["n_particles"],
        "runs": len(rows),
        "omega_median": float(np.median(om)),
        "omega_min": float(om.min()),
        "omega_max": float(om.max()),
        "zeta_median": float(np.median(ze)),
        "n_omega_below_1": int(np.sum(om < 1)),
        "n_zeta_below_1": int(np.sum(ze < 1)),
        "n_both_below_1": both,
        "omega_smoothed_median": float(np.median([r["omega_smoothed"] for r in rows])),
        "n_both_below_1_smoothed": int(
            sum(r["omega_smoothed"] < 1 and r["zeta_1800s_smoothed"] < 1 for r in rows)
        ),
        "pass": bool(both >= int(np.ceil(0.9 * len(rows)))),
        "rows": rows,
    }


def mapping(folder: Path) -> dict:
    """pf_mapping.yaml (lambda = 0, the true poses): the final map's cells within 20 mm of a
    true surface and within 0.15 m of the path, against the swept free cells over 60 mm from
    any surface. Pass: the surface cells darker than p_prior on average, the free ones lighter."""
    from tslam import grid, sources

    (record, res), *_ = _runs(folder)
    arena = sources.open_source(record["log"], 0.0).context.arena
    m = res.map
    ny, nx = m.probability.shape
    spec = grid.GridSpec(tuple(m.origin), m.resolution, nx, ny)
    clearance = grid.rasterise_clearance(arena, spec)
    centres = spec.cell_centres().reshape(-1, 2)
    path = res.ground_truth[::2, :2]
    dist = np.empty(len(centres))
    for chunk in np.array_split(np.arange(len(centres)), 64):
        dist[chunk] = np.min(np.linalg.norm(centres[chunk, None] - path[None], axis=2), axis=1)
    reach = dist.reshape(ny, nx) < 0.15
    surface = m.probability[reach & (np.abs(clearance) < 0.02)]
    free = m.probability[reach & (clearance > 0.06)]
    prior = res.settings["p_prior"]
    out = {
        "p_prior": prior,
        "surface_cells": int(surface.size),
        "surface_mean_p": float(surface.mean()),
        "surface_frac_darker": float(np.mean(surface > prior + 0.03)),
        "free_cells": int(free.size),
        "free_mean_p": float(free.mean()),
        "free_frac_lighter": float(np.mean(free < prior - 0.03)),
        "free_frac_darker": float(np.mean(free > prior + 0.03)),
    }
    out["pass"] = bool(out["surface_mean_p"] > prior and out["free_mean_p"] < prior)
    return out


def _similarity_scale(estimate: np.ndarray, truth: np.ndarray) -> float:
    """``s`` of the best ``truth ~ s R estimate + t`` (2-D Umeyama): above 1, the estimate is
    smaller than the truth."""
    a, b = estimate - estimate.mean(0), truth - truth.mean(0)
    u, sv, vt = np.linalg.svd(b.T @ a / len(a))
    d = np.array([1.0, np.sign(np.linalg.det(u @ vt))])
    return float(np.sum(sv * d) / np.mean(np.sum(a * a, axis=1)))


def added_loops(folder: Path) -> dict:
    """graph_loops.yaml: per log, the loops the ``graph`` back-end added (its diagnostics) against
    the truth: the error of the match (``z``) and of the estimate it started from (``guess``)
    along the line from ``j`` to ``k`` (negative: ``k`` put too close to ``j``), the median error
    and the median ratio of measured to true distance (loops over 5 cm long); and the scale
    ``s`` of ``truth ~ s x estimate`` of the smoothed and the online paths."""
    from tslam import geometry

    out = {}
    for record, res in _runs(folder):
        loops = [lp for lp in res.diagnostics["loops"] if lp["status"] == "added"]
        j = np.array([lp["j"] for lp in loops])
        k = np.array([lp["k"] for lp in loops])
        truth = geometry.ominus(res.ground_truth[k], res.ground_truth[j])
        dist = np.hypot(truth[:, 0], truth[:, 1])
        far = dist > 0.05
        row = {
            "log": record["log"],
            "loops_added": len(loops),
            "omega_smoothed": res.metrics_smoothed["omega"],
            "scale_smoothed": _similarity_scale(res.poses_smoothed[:, :2], res.ground_truth[:, :2]),
            "scale_online": _similarity_scale(res.poses[:, :2], res.ground_truth[:, :2]),
        }
        for name in ("z", "guess"):
            rel = np.array([lp[name] for lp in loops])
            along = np.sum((rel[:, :2] - truth[:, :2]) * truth[:, :2], axis=1) / np.maximum(
                dist, 1e-12
            )
            row["match" if name == "z" else "guess"] = {
                "n": int(far.sum()),
                "along_median_m": float(np.median(along[far])),
                "error_median_m": float(np.median(np.hypot(*(rel[:, :2] - truth[:, :2]).T))),
                "ratio_median": float(np.median(np.hypot(*rel[far, :2].T) / dist[far])),
            }
        out[record["log"]] = row
    return {"by_log": out}


# ---------------------------------------------------------------- the pose graph on touch
#: The graph's accuracy targets (docs/graph_backend.md): smoothed Omega median <= 0.3 and never
#: above 1, at most 5 ms per whisk, a whole log in at most 20 s of CPU.
GRAPH_TARGETS = {"omega_median": 0.3, "omega_max": 1.0, "ms_per_whisk": 5.0, "cpu_s": 20.0}


#: The graph's front-ends, in the order the summaries list them.
FRONT_ENDS = ("submaps", "map")


def _log_seed(log: str) -> int:
    """The simulator seed of a simulated dataset name (``shrewbot-arena`` is seed 2013)."""
    from tslam import datasets

    return int(datasets.recipe(log)["seed"])


def _graph_row(record: dict, res: RunResult) -> dict:
    d = res.diagnostics
    return {
        "front_end": res.settings["front_end"],
        "log_seed": _log_seed(record["log"]),
        "log": res.log,
        "n_steps": int(len(res.t)),
        "omega_smoothed": res.metrics_smoothed["omega"],
        "omega_online": res.metrics["omega"],
        "E_smoothed_m": res.metrics_smoothed["E_m"],
        "E_online_m": res.metrics["E_m"],
        "E_in_m": res.metrics["E_in_m"],
        "zeta_smoothed": res.metrics_smoothed.get("zeta_1800s"),
        "zeta_online": res.metrics.get("zeta_1800s"),
        # the online estimate's stated uncertainty against its error (tslam.metrics.consistency)
        "nees_online_median": res.metrics.get("nees_median"),
        "nees_online_outside_999": res.metrics.get("nees_outside_999"),
        "loops_added": d["loops_added"],
        "loops_rejected": d["loops_rejected"],
        "rejected_by": d["rejected_by"],
        "n_matches": d["n_matches"],
        "ms_per_step_median": res.timing["ms_per_step_median"],
        "ms_per_step_p95": res.timing["ms_per_step_p95"],
        "ms_per_step_mean": res.timing["ms_per_step_mean"],
        "smoothing_s": res.timing["smoothing_s"],
        "total_wall_s": res.timing["total_s"],
        # the worker's CPU over the steps and the smoothing (tslam.run's timing)
        "total_cpu_s": res.timing.get("cpu_s"),
        "cpu_ms_per_whisk": None
        if res.timing.get("cpu_s") is None
        else 1e3 * res.timing["cpu_s"] / len(res.t),
        "match_time_s": d["match_time_s"],
    }


def _graph_figures(rows: list[dict]) -> dict:
    def col(name):
        return np.array([np.nan if r[name] is None else r[name] for r in rows], dtype=float)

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
        "cpu_ms_per_whisk",
    ):
        v = col(name)
        s[name] = {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max())}
    t = GRAPH_TARGETS
    s["targets"] = {
        "omega_smoothed_median_le_0.3": bool(s["omega_smoothed"]["median"] <= t["omega_median"]),
        "omega_smoothed_never_above_1": bool(s["omega_smoothed"]["max"] <= t["omega_max"]),
        "median_ms_per_whisk_le_5": bool(s["ms_per_step_median"]["median"] <= t["ms_per_whisk"]),
        # the mean, not the median: the work comes in bursts at keyframes
        "mean_ms_per_whisk_le_5": bool(s["ms_per_step_mean"]["max"] <= t["ms_per_whisk"]),
        "whole_log_cpu_le_20s": bool(s["total_cpu_s"]["median"] <= t["cpu_s"]),
    }
    return s


def _by_front_end(folder: Path) -> dict[str, list[tuple[dict, RunResult]]]:
    """The sweep's graph runs by front-end, each list by log seed (then log name)."""
    out: dict[str, list] = {}
    for record, res in _runs(folder):
        out.setdefault(res.settings["front_end"], []).append((record, res))
    for runs in out.values():
        runs.sort(key=lambda item: (_log_seed(item[0]["log"]), item[0]["log"]))
    order = {name: i for i, name in enumerate(FRONT_ENDS)}
    return dict(sorted(out.items(), key=lambda item: (order.get(item[0], len(order)), item[0])))


def graph_accuracy(folder: Path) -> dict:
    """graph_accuracy.yaml: per front-end, each log's row (Omega and E of the smoothed and the
    online estimate, zeta, the online NEES, loops, time and CPU per whisk) and their medians
    against the targets; figures of each setting's own log (``shrewbot-arena``,
    ``square-arena``, ..., if run) in the folder (:func:`_graph_figures_of`)."""
    from tslam import datasets

    out = {"front_ends": {}}
    for front_end, runs in _by_front_end(folder).items():
        rows = [_graph_row(record, res) for record, res in runs]
        out["front_ends"][front_end] = {"logs": rows, "summary": _graph_figures(rows)}
        figures = out["front_ends"][front_end]["figures"] = []
        for record, res in runs:
            if record["log"] in datasets.SIMULATED:  # a setting's own log (seed 2013)
                figures += _graph_figures_of(res, record["log"], front_end, Path(folder))
    return out


def _graph_figures_of(res: RunResult, log: str, front_end: str, folder: Path) -> list[str]:
    """``graph_backend_<front end>[_<log>].png`` (the default log's without the suffix) and,
    for ``map``, the same with the true outline drawn over the map."""
    from tslam import datasets
    from tslam.report.graph_plot import save_graph_figure

    suffix = "" if log == "shrewbot-arena" else f"_{log}"
    paths = [save_graph_figure(res, folder / f"graph_backend_{front_end}{suffix}.png")]
    if front_end == "map":
        outline = folder / f"graph_backend_map_outline{suffix}.png"
        paths.append(save_outline_figure(res, datasets.recipe(log)["arena"], outline))
    return [str(p) for p in paths]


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


def save_outline_figure(result: RunResult, arena_name: str, path: Path) -> Path:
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


def _perturbation_seed(log: str) -> int:
    """The perturbation's seed of a ``NAME~odometry:EPS:SEED`` log (0: the log as it is)."""
    from tslam import datasets

    perturbation = datasets.recipe(log).get("odometry_perturbation")
    return 0 if perturbation is None else int(perturbation["seed"])


def graph_sensitivity(folder: Path) -> dict:
    """graph_sensitivity.yaml: one log run as it is and with its raw odometry perturbed far
    below any physical meaning (``NAME~odometry:1e-9:SEED``, :func:`tslam.datasets.
    odometry_perturbation`); per front-end each run's Omega, E and loops, and the spread of
    the smoothed Omega over the runs (target: at most 0.05)."""
    rows, summary = [], {}
    for front_end, runs in _by_front_end(folder).items():
        mine = []
        for record, res in runs:
            d = res.diagnostics
            mine.append(
                {
                    "front_end": front_end,
                    "run": _perturbation_seed(record["log"]),
                    "log": record["log"],
                    "omega_smoothed": res.metrics_smoothed["omega"],
                    "omega_online": res.metrics["omega"],
                    "E_smoothed_m": res.metrics_smoothed["E_m"],
                    "E_in_m": res.metrics["E_in_m"],
                    "loops_added": d["loops_added"],
                    "n_matches": d["n_matches"],
                    "total_cpu_s": res.timing.get("cpu_s"),
                }
            )
        mine.sort(key=lambda r: r["run"])
        rows += mine
        sm = np.array([r["omega_smoothed"] for r in mine])
        on = np.array([r["omega_online"] for r in mine])
        summary[front_end] = {
            "omega_smoothed": {"median": float(np.median(sm)), "min": float(sm.min()),
                               "max": float(sm.max()), "spread": float(np.ptp(sm))},
            "omega_online": {"median": float(np.median(on)), "min": float(on.min()),
                             "max": float(on.max()), "spread": float(np.ptp(on))},
            "spread_le_0.05": bool(np.ptp(sm) <= 0.05),
        }  # fmt: skip
    return {"runs": rows, "summary": summary}


# ---------------------------------------------------------------- the loop oracle
#: What the smoother is solved again with, per log (:func:`loop_oracle`; the list is in
#: graph_loop_oracle.yaml's comment).
VARIANTS = (
    "measured",
    "no_loops",
    "true",
    "true_plus_noise",
    "true_translation",
    "true_heading",
    "along_removed",
    "along_dropped",
    "along_dropped_true_heading",
    "along_dropped_true_heading_across",
    "turn_dropped",
    "good_only",
    "far_dropped",
    "obstacle_far_true",
    "obstacle_far_true_polygons",
    "obstacle_far_true_circles",
    "measured_plus_obstacle_far_true",
)
OBSTACLE_SIGMAS = np.array([0.02, 0.02, 0.03])


def turn_direction(lp, truth, centre) -> np.ndarray:
    """The turn of pose ``k`` about the world point ``centre``, as a direction of ``z`` (in
    ``j``'s frame: ``d z / d alpha``, the heading in radians)."""
    from tslam import geometry

    t = geometry.ominus(truth[lp.k], truth[lp.j])
    c_j = geometry.transform_points(geometry.ominus(np.zeros(3), truth[lp.j]), centre[None])[0]
    r = t[:2] - c_j
    return np.array([-r[1], r[0], 1.0])


def turn_share(loops, truth, centre, radius: float) -> float:
    """Share of the loops' squared error (heading scaled by ``radius``) along the turn."""
    from tslam import geometry

    w = np.diag([1.0, 1.0, radius**2])
    total = along = 0.0
    for lp in loops:
        t = geometry.ominus(truth[lp.k], truth[lp.j])
        e = np.r_[lp.z[:2] - t[:2], geometry.wrap_angle(lp.z[2] - t[2])]
        v = turn_direction(lp, truth, centre)
        total += e @ w @ e
        along += (e @ w @ v) ** 2 / (v @ w @ v)
    return along / total if total > 0 else float("nan")


def variants(loops, truth, far_gap: int, rng, centre=None) -> dict[str, list]:
    """The loop lists to re-solve with, by variant name (module doc)."""
    from tslam import geometry

    def true_z(lp):
        return geometry.ominus(truth[lp.k], truth[lp.j])

    def with_z(fn):
        return [dataclasses.replace(lp, z=fn(lp)) for lp in loops]

    def noisy(lp):
        e = rng.multivariate_normal(np.zeros(3), np.linalg.inv(lp.information))
        return geometry.compose(true_z(lp), e)  # the factor's residual is in k's frame

    def unit_along(lp):
        t = true_z(lp)
        return t[:2] / max(np.hypot(*t[:2]), 1e-12)

    def along_removed(lp):
        t, u = true_z(lp), unit_along(lp)
        d = lp.z[:2] - t[:2]
        d = d - (d @ u) * u
        return np.array([t[0] + d[0], t[1] + d[1], lp.z[2]])

    def without(lp, v, z):
        """``lp`` with ``z`` and no information along ``v`` (a direction of ``z`` in j's frame,
        ``(x, y, theta)``): 1 added to the variance along it. The factor's residual is in k's
        frame, so the translation part is turned by ``-z_theta`` first."""
        c, s = np.cos(z[2]), np.sin(z[2])
        v_k = np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]])
        cov = np.linalg.inv(lp.information) + np.outer(v_k, v_k)
        return dataclasses.replace(lp, z=z, information=np.linalg.inv(cov))

    def drop_along(lp, z):
        """``lp`` with ``z`` and no information along ``j -> k``."""
        return without(lp, np.r_[unit_along(lp), 0.0], z)

    def drop_turn(lp):
        """``lp`` without information along the turn about ``centre``."""
        return without(lp, turn_direction(lp, truth, centre), lp.z)

    def true_across(lp):
        t, u = true_z(lp), unit_along(lp)
        return np.r_[t[:2] + ((lp.z[:2] - t[:2]) @ u) * u, t[2]]

    def error_m(lp):
        return float(np.hypot(*(lp.z[:2] - true_z(lp)[:2])))

    return {
        "measured": list(loops),
        "no_loops": [],
        "true": with_z(true_z),
        "true_plus_noise": with_z(noisy),
        "true_translation": with_z(lambda lp: np.r_[true_z(lp)[:2], lp.z[2]]),
        "true_heading": with_z(lambda lp: np.r_[lp.z[:2], true_z(lp)[2]]),
        "along_removed": with_z(along_removed),
        "along_dropped": [drop_along(lp, lp.z) for lp in loops],
        "along_dropped_true_heading": [
            drop_along(lp, np.r_[lp.z[:2], true_z(lp)[2]]) for lp in loops
        ],
        "along_dropped_true_heading_across": [drop_along(lp, true_across(lp)) for lp in loops],
        "turn_dropped": [drop_turn(lp) for lp in loops] if centre is not None else [],
        "good_only": [lp for lp in loops if error_m(lp) < 0.1],
        "far_dropped": [lp for lp in loops if lp.k - lp.j < far_gap],
    }


def obstacle_loops(
    steps, truth, arena, interval: int, window: int, far_gap: int, kind: str = "any"
) -> list:
    """True far loops between keyframes that touched an obstacle (module doc); ``kind``
    ``"polygons"`` or ``"circles"``: only contacts nearer an obstacle of that kind count."""
    from tslam import geometry
    from tslam.backends.pose_graph import Loop

    wall_only = arena.part("wall")
    if kind != "any":
        other = "circles" if kind == "polygons" else "polygons"
        mine, theirs = arena.part(kind), arena.part(other)
    touched = np.zeros(len(steps), bool)
    for i, st in enumerate(steps):
        if len(st.contacts):
            world = geometry.transform_points(truth[i], st.contacts)
            at_obstacle = wall_only.clearance(world) > 0.05
            if kind != "any":
                at_obstacle &= np.abs(mine.clearance(world)) < np.abs(theirs.clearance(world))
            touched[i] = bool(np.any(at_obstacle))
    kfs = [
        k
        for k in range(interval, len(steps), interval)
        if touched[k - window + 1 : k + 1].sum() >= 2
    ]
    information = np.diag(1.0 / OBSTACLE_SIGMAS**2)
    loops = []
    for k in kfs:
        older = [j for j in kfs if k - j >= far_gap]
        if not older:
            continue
        d = np.hypot(*(truth[older, :2] - truth[k, :2]).T)
        if d.min() < 0.15:
            j = older[int(np.argmin(d))]
            z = geometry.ominus(truth[k], truth[j])
            loops.append(Loop(j, k, z, information, 1.0, 1.0, 0.0, status="added"))
    return loops


def loop_errors(loops, truth) -> dict:
    """Median error along ``j -> k`` and distance ratio of the loops, by gap."""
    from tslam import geometry

    out = {}
    for name, lo, hi in (("12-39", 0, 40), ("40-199", 40, 200), ("200+", 200, None)):
        sel = [lp for lp in loops if lp.k - lp.j >= lo and (hi is None or lp.k - lp.j < hi)]
        if not sel:
            out[name] = {"n": 0}
            continue
        z = np.array([lp.z for lp in sel])
        t = np.array([geometry.ominus(truth[lp.k], truth[lp.j]) for lp in sel])
        dist = np.maximum(np.hypot(t[:, 0], t[:, 1]), 1e-12)
        along = np.sum((z[:, :2] - t[:, :2]) * t[:, :2], axis=1) / dist
        out[name] = {
            "n": len(sel),
            "distance_median_m": float(np.median(dist)),
            "along_median_m": float(np.median(along)),
            "ratio_median": float(np.median(np.hypot(z[:, 0], z[:, 1]) / dist)),
            # least-squares slope of the along error on the true distance, and their correlation
            "along_slope": float(np.polyfit(dist, along, 1)[0]) if len(sel) > 2 else None,
            "along_distance_correlation": (
                float(np.corrcoef(dist, along)[0, 1]) if len(sel) > 2 else None
            ),
            "heading_error_median_rad": float(
                np.median(np.abs(geometry.wrap_angle(z[:, 2] - t[:, 2])))
            ),
        }
    return out


def loop_oracle(folder: Path) -> dict:
    """graph_loop_oracle.yaml: what limits the pose graph on touch, which loops it finds or how
    well they are measured? Per log, the back-end's batch smoother is solved again from the run's
    folder (``record_smoother_inputs``: :class:`tslam.backends.pose_graph.SmootherInputs`) over
    the same added loops with parts of each loop's measurement replaced by the truth, or over
    true obstacle loops; each variant's smoothed Omega (:data:`VARIANTS`), the loops' error along
    ``j -> k`` by gap, and the share of their squared error along the turn about the wall's
    centre. Medians and maxima of every variant over the logs."""
    from tslam import metrics, sources
    from tslam.backends import pose_graph
    from tslam.robot.arena import Circle

    rows = []
    for record, res in sorted(_runs(folder), key=lambda item: _log_seed(item[0]["log"])):
        seed = _log_seed(record["log"])
        d = res.diagnostics
        if "smoother_inputs" not in d:
            raise ValueError(f"{record['run_id']}: run without record_smoother_inputs")
        s = pose_graph.Settings(**res.settings)
        inputs = pose_graph.SmootherInputs.from_dict(d["smoother_inputs"])
        added = pose_graph.loops_from_diagnostics(d)
        truth = res.ground_truth
        src = sources.open_source(record["log"], res.noise_level, max_steps=len(res.t))
        steps = list(src.steps())
        arena = src.context.arena

        wall = arena.wall if isinstance(arena.wall, Circle) else None  # polygon: no turn
        centre = None if wall is None else np.asarray(wall.center, float)
        lists = variants(added, truth, s.far_gap, np.random.default_rng(seed), centre)
        for kind in ("any", "polygons", "circles"):
            name = "obstacle_far_true" + ("" if kind == "any" else f"_{kind}")
            lists[name] = obstacle_loops(
                steps, truth, arena, s.keyframe_interval, s.submap_steps, s.far_gap, kind
            )
        lists["measured_plus_obstacle_far_true"] = added + lists["obstacle_far_true"]
        row = {"log_seed": seed, "loops_added": len(added), "omega": {}, "loops_used": {}}
        for name in VARIANTS:
            if name == "measured":
                poses = res.poses_smoothed
            else:
                poses = pose_graph.batch_smooth(s, inputs, lists[name])[1]
            m = metrics.evaluate(res.t, poses, (res.t, truth), (res.t, res.odometry))
            row["omega"][name] = float(m["omega"])
            row["loops_used"][name] = len(lists[name])
        row["loop_errors"] = loop_errors(added, truth)
        row["turn_share"] = (
            float("nan") if wall is None else turn_share(added, truth, centre, float(wall.radius))
        )
        rows.append(row)
    summary = {
        name: {
            "median": float(np.median([r["omega"][name] for r in rows])),
            "max": float(np.max([r["omega"][name] for r in rows])),
        }
        for name in VARIANTS
    }
    shares = [r["turn_share"] for r in rows]
    return {
        "logs": rows,
        "summary": summary,
        "turn_share": {"median": float(np.median(shares)), "min": float(np.min(shares)),
                       "max": float(np.max(shares))},
    }  # fmt: skip
