"""The leaderboard of a benchmark suite: a table per world and one across worlds, from a store.

Rows are (world, behaviour, method, estimate) in the per-world table and (method, estimate)
across worlds; a suite's log ``sim:WORLD:BEHAVIOUR:WHISKS@SEED`` gives the world and the
behaviour (another log is its own world, behaviour ``-``). Over the runs of a row (logs x
seeds x realisations):

- ``Omega``, ``zeta`` (30 min) and the relation error (the mean translational error of the
  Kümmerle relations, metres): the median [inter-quartile range], and for ``Omega`` a bootstrap
  95 % interval of the median (2000 resamples of the runs, a fixed generator: the same store
  gives the same table);
- ``better``: the share of runs with ``Omega < 1`` (better than the odometry they were given);
- ``lost``: the share of tracking failures, :func:`tslam.metrics.tracking_failure` (the one
  definition, docs/definitions.md section 7), among the runs where it is defined;
- ``ms/whisk`` (the median over runs of each run's median wall-clock time per step) and ``peak
  MiB`` (the largest peak resident memory of a run), unless ``timing=False``: timings differ
  between two runs of the same suite, the other columns do not.

A run that failed counts in ``failed`` and nowhere else.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from tslam.errors import TslamError
from tslam.metrics import LOST_ERROR_M, tracking_failure

#: The one definition of a tracking failure, in words (:func:`tslam.metrics.tracking_failure`).
TRACKING_FAILURE = (
    f"the estimate more than {LOST_ERROR_M:g} m from the truth (unaligned) at some whisk"
)
#: Dead reckoning's Omega is 1 up to rounding (0.9999999999999992): not better.
ROUNDING = 1e-9
BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 0


def world_of(log: str) -> tuple[str, str]:
    """``(world, behaviour)`` of a log name."""
    base = str(log).partition("@")[0]
    if base.startswith("sim:") and base.count(":") == 3:
        _, world, behaviour, _ = base.split(":")
        return world, behaviour
    return Path(base).stem if "/" in base else base, "-"


def runs(records: list[dict]) -> list[dict]:
    """One flat row per run and estimate: world, behaviour, method, estimate, status, the
    metrics used here, ms per step and peak memory."""
    rows = []
    for rec in records:
        world, behaviour = world_of(rec.get("log", ""))
        res = rec.get("result") or {}
        base = {
            "world": world,
            "behaviour": behaviour,
            "method": str(rec.get("method")),
            "status": rec.get("status"),
            "ms_per_step": (res.get("timing") or {}).get("ms_per_step_median"),
            "peak_rss_mb": res.get("peak_rss_mb"),
        }
        if rec.get("status") != "ok":
            rows.append({**base, "estimate": "online", "metrics": {}})
            continue
        rows.append({**base, "estimate": "online", "metrics": res.get("metrics") or {}})
        if res.get("metrics_smoothed"):
            rows.append({**base, "estimate": "smoothed", "metrics": res["metrics_smoothed"]})
    return rows


def _finite(values) -> np.ndarray:
    a = np.array([v for v in values if v is not None], float)
    return a[np.isfinite(a)]


def bootstrap_median_interval(values, resamples=BOOTSTRAP_RESAMPLES, seed=BOOTSTRAP_SEED):
    """The 2.5 and 97.5 percentiles of the median over bootstrap resamples of ``values``."""
    a = _finite(values)
    if len(a) == 0:
        return (math.nan, math.nan)
    rng = np.random.default_rng(seed)
    medians = np.median(a[rng.integers(0, len(a), size=(resamples, len(a)))], axis=1)
    return tuple(float(v) for v in np.percentile(medians, [2.5, 97.5]))


def _median_iqr(values) -> str:
    a = _finite(values)
    if len(a) == 0:
        return "-"
    q1, q2, q3 = np.percentile(a, [25, 50, 75])
    return f"{q2:.3g} [{q1:.3g}, {q3:.3g}]"


def _share(flags) -> str:
    return "-" if not flags else f"{100 * np.mean(flags):.0f} %"


def summarise(group: list[dict], timing: bool) -> list[str]:
    """The cells of one leaderboard row (see the module docstring)."""
    ok = [r for r in group if r["status"] == "ok"]
    omega = _finite(r["metrics"].get("omega") for r in ok)
    low, high = bootstrap_median_interval(omega)
    lost = [tracking_failure(r["metrics"]) for r in ok]
    cells = [
        str(len(group)),
        str(len(group) - len(ok)),
        _median_iqr(omega),
        "-" if math.isnan(low) else f"[{low:.3g}, {high:.3g}]",
        _median_iqr(r["metrics"].get("zeta_1800s") for r in ok),
        _median_iqr(r["metrics"].get("relations_trans_abs_mean_m") for r in ok),
        _share(list(omega < 1 - ROUNDING)),
        _share([x for x in lost if x is not None]),
    ]
    if timing:
        ms = _finite(r["ms_per_step"] for r in ok if r["estimate"] == "online")
        rss = _finite(r["peak_rss_mb"] for r in ok)
        cells += [
            "-" if len(ms) == 0 else f"{np.median(ms):.3g}",
            "-" if len(rss) == 0 else f"{rss.max():.0f}",
        ]
    return cells


COLUMNS = [
    "n",
    "failed",
    "Omega median [IQR]",
    "Omega 95 % CI",
    "zeta median [IQR]",
    "relation error m [IQR]",
    "better",
    "lost",
]
TIMING_COLUMNS = ["ms/whisk", "peak MiB"]
NUMERIC = {"n", "failed", "better", "lost", "ms/whisk", "peak MiB"}


def leaderboard_tables(records: list[dict], timing: bool = True) -> dict[str, tuple]:
    """``{"per_world": (columns, rows), "across_worlds": (columns, rows)}``, rows sorted."""
    rows = runs(records)
    tail = COLUMNS + (TIMING_COLUMNS if timing else [])
    groups: dict[tuple, list] = {}
    for r in rows:
        groups.setdefault((r["world"], r["behaviour"], r["method"], r["estimate"]), []).append(r)
    per_world = [list(k) + summarise(g, timing) for k, g in sorted(groups.items())]
    across: dict[tuple, list] = {}
    for r in rows:
        across.setdefault((r["method"], r["estimate"]), []).append(r)
    across_rows = [list(k) + summarise(g, timing) for k, g in sorted(across.items())]
    return {
        "per_world": (["world", "behaviour", "method", "estimate", *tail], per_world),
        "across_worlds": (["method", "estimate", *tail], across_rows),
    }


def leaderboard_text(folder, fmt: str = "md", timing: bool = True) -> str:
    """Both tables of a sweep folder's store in ``md``, ``latex`` or ``csv``."""
    from tslam import sweep
    from tslam.report.tables import format_table

    records = sweep.read_store(folder)
    if not records:
        raise TslamError(f"{folder}: no stored runs (tslam bench SUITE.yaml --out {folder})")
    tables = leaderboard_tables(records, timing)
    parts = []
    for title, (columns, rows) in (
        ("Per world", tables["per_world"]),
        ("Across worlds", tables["across_worlds"]),
    ):
        text = format_table(columns, rows, fmt, NUMERIC)
        if fmt == "md":
            text = f"### {title}\n\n{text}"
        elif fmt == "latex":
            text = f"% {title}\n{text}"
        parts.append(text)
    note = (
        f"A tracking failure ('lost') is {TRACKING_FAILURE} (docs/definitions.md); "
        "'better' is Omega < 1."
    )
    if fmt == "md":
        parts.append(note)
    elif fmt == "latex":
        parts.append(f"% {note}")
    return "\n\n".join(parts) + "\n"


def leaderboard_figure(folder, path) -> Path:
    """Omega per world (box per method and estimate, log scale, the odometry's 1 marked)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tslam import sweep

    rows = [r for r in runs(sweep.read_store(folder)) if r["status"] == "ok"]
    worlds = sorted({(r["world"], r["behaviour"]) for r in rows})
    entries = sorted({(r["method"], r["estimate"]) for r in rows})
    fig, ax = plt.subplots(figsize=(max(6.0, 1.3 * len(worlds)), 4.5))
    width = 0.8 / max(1, len(entries))
    for j, entry in enumerate(entries):
        data, where = [], []
        for i, world in enumerate(worlds):
            values = _finite(
                r["metrics"].get("omega")
                for r in rows
                if (r["world"], r["behaviour"]) == world and (r["method"], r["estimate"]) == entry
            )
            if len(values):
                data.append(np.clip(values, 1e-3, None))
                where.append(i + (j - (len(entries) - 1) / 2) * width)
        if data:
            box = ax.boxplot(
                data,
                positions=where,
                widths=width * 0.9,
                patch_artist=True,
                medianprops={"color": "k"},
            )
            colour = f"C{j}"
            for patch in box["boxes"]:
                patch.set_facecolor(colour)
                patch.set_alpha(0.6)
            ax.plot([], [], color=colour, lw=6, alpha=0.6, label=f"{entry[0]} ({entry[1]})")
    ax.axhline(1.0, color="k", lw=0.8, ls="--")
    ax.set_yscale("log")
    ax.set_xticks(range(len(worlds)))
    ax.set_xticklabels([f"{w}\n{b}" for w, b in worlds], fontsize=8)
    ax.set_ylabel("Omega (E / E_in; below 1: better than odometry)")
    ax.set_title("Omega per world, over logs, seeds and realisations")
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
