"""Summary functions of the accuracy benchmarks: each reads one finished sweep folder.

A sweep file names one with ``summary: summaries.py:NAME``; ``tslam bench`` calls it once every
run is in the store and writes what it returns to the folder's ``summary.json``
(:func:`tslam.sweep.write_summary`). Each reads the store (:func:`tslam.sweep.read_store`) and,
where it needs the arrays, the runs' folders (:meth:`tslam.run.RunResult.load`); none runs
anything. Rows are sorted by seed, and every figure is computed from the stored runs alone.
"""

from __future__ import annotations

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
