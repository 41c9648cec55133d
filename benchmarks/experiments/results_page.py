"""The results page (``docs/results.md``): the paper's experiments and the tactile suite's
leaderboard, from stored sweep results.

This repository's tooling, not part of the installed package: it writes this repository's
``docs/``. Each experiment is a sweep file in ``benchmarks/experiments/`` (``NAME.yaml``); the
tactile suite is ``benchmarks/sweeps/tactile_suite*.yaml``, stored as ``suite`` and shown by
:mod:`tslam.report.leaderboard` (one row per world, behaviour and method over all its logs and
seeds). A tracking failure is :func:`tslam.metrics.tracking_failure` everywhere (the one
definition, docs/definitions.md section 7). Publishing has
two steps, both commands of ``benchmarks/experiments/publish.py``:

1. ``store SWEEP_DIR NAME``: copy a finished sweep into ``docs/results/data/NAME/``, small and
   compressed: ``spec.json``, ``results.jsonl.gz`` (the whole store: every run's metrics,
   settings, seed, timing and versions) and, for the figures, the run folders
   (``result.json``, ``trajectories.npz``, ``map.npz``) of the runs at the minimum, median and
   maximum Omega of each parameter point (:func:`kept_runs`; maps in float16), except for the
   sweeps in :data:`NO_FIGURES`;
2. ``page``: regenerate ``docs/results.md`` and its figures (``docs/results/img/``) from the
   stored data alone, with the toolkit's own tables and figures
   (:mod:`tslam.report.tables`, :mod:`tslam.report.figures`) and the page's own panels.

A stored sweep is unpacked per log into a temporary sweep folder (:func:`unpacked`), so every
figure and table of the page shows one log.
"""

from __future__ import annotations

import contextlib
import gzip
import json
import math
import re
import shutil
import statistics
import tempfile
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from tslam.errors import UsageError

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / "docs" / "results" / "data"
IMG = REPO / "docs" / "results" / "img"
PAGE = REPO / "docs" / "results.md"
RUN_FILES = ("result.json", "trajectories.npz", "map.npz")
#: Stored sweeps whose page section has no figure from run folders: those are not kept.
NO_FIGURES = ("params", "suite")


# ---------------------------------------------------------------- storing a sweep
def _point(row: dict) -> tuple:
    settings = tuple(sorted((k, json.dumps(v)) for k, v in row["settings"].items()))
    return (row["log"], row["method"], row["estimate"], row["noise_level"], settings)


def kept_runs(rows: list[dict]) -> set[str]:
    """The run folders the page's figures may need: per parameter point and estimate at the
    largest ``n_particles`` of each log and method (the figures' choice), the runs at the
    minimum, median and maximum Omega (all of them where Omega is undefined)."""
    top: dict[tuple, float] = {}
    for r in rows:
        n_p = r["settings"].get("n_particles") or 0
        top[r["log"], r["method"]] = max(top.get((r["log"], r["method"]), 0), n_p)
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in rows:
        n_p = r["settings"].get("n_particles") or 0
        if r["status"] == "ok" and n_p == top[r["log"], r["method"]]:
            groups[_point(r)].append(r)
    keep = set()
    for members in groups.values():
        ranked = sorted(
            (r for r in members if _finite(r["metrics"].get("omega"))),
            key=lambda r: (r["metrics"]["omega"], r["run_id"]),
        )
        if not ranked:
            keep.update(r["folder"] for r in members)
            continue
        for i in (0, (len(ranked) - 1) // 2, len(ranked) - 1):
            keep.add(ranked[i]["folder"])
    return keep


def store(sweep_dir: str | Path, name: str, data_root: Path = DATA) -> Path:
    """Copy a sweep folder's results into ``data_root/name`` (see the module docstring)."""
    from tslam import sweep
    from tslam.report import tables

    sweep_dir = Path(sweep_dir)
    if not (sweep_dir / sweep.SPEC_FILE).exists():
        raise UsageError(f"{sweep_dir} is not a sweep folder (no {sweep.SPEC_FILE})")
    dest = data_root / name
    if dest.exists():
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    shutil.copy(sweep_dir / sweep.SPEC_FILE, dest / sweep.SPEC_FILE)
    records = sweep.read_store(sweep_dir)
    lines = "".join(json.dumps(r, sort_keys=True) + "\n" for r in records)
    with open(dest / "results.jsonl.gz", "wb") as raw:
        with gzip.GzipFile(fileobj=raw, mode="wb", mtime=0) as fh:
            fh.write(lines.encode())
    if name in NO_FIGURES:
        return dest
    for folder in sorted(kept_runs(tables.run_rows(sweep_dir))):
        (dest / folder).mkdir(parents=True, exist_ok=True)
        for f in RUN_FILES:
            if f.endswith(".npz") and (sweep_dir / folder / f).exists():
                _store_arrays(sweep_dir / folder / f, dest / folder / f)
            elif f == "result.json" and (sweep_dir / folder / f).exists():
                result = json.loads((sweep_dir / folder / f).read_text())
                # the diagnostics (a graph's every loop closure) are in the store already
                result["diagnostics"] = {"omitted": f"see {name}'s results.jsonl.gz"}
                (dest / folder / f).write_text(json.dumps(result, indent=1, sort_keys=True))
            elif (sweep_dir / folder / f).exists():
                shutil.copy(sweep_dir / folder / f, dest / folder / f)
    return dest


def _store_arrays(src: Path, dest: Path) -> None:
    """A run's arrays for the figures, smaller: map probabilities as float16 (1e-3 near 1, more
    than a grey level shows), poses as float32 (sub-micrometre), per-step times dropped."""
    with np.load(src) as m:
        arrays = {k: m[k] for k in m.files if k != "step_times_ms"}
    for k, v in arrays.items():
        if k == "probability":
            arrays[k] = v.astype(np.float16)
        elif k != "t" and v.dtype == np.float64 and v.ndim == 2:
            arrays[k] = v.astype(np.float32)
    np.savez_compressed(dest, **arrays)


def stored(name: str, data_root: Path = DATA) -> list[dict]:
    """The records of a stored sweep."""
    path = data_root / name / "results.jsonl.gz"
    if not path.exists():
        return []
    with gzip.open(path, "rt") as fh:
        return [json.loads(line) for line in fh if line.strip()]


@contextlib.contextmanager
def unpacked(
    names: str | list[str], log: str | None = None, data_root: Path = DATA
) -> Iterator[Path]:
    """A temporary sweep folder holding the runs of one or more stored sweeps (of one ``log``,
    if given). Several sweeps are merged: their methods and grid values are united."""
    from tslam import sweep

    names = [names] if isinstance(names, str) else list(names)
    spec: dict = {}
    records: list[dict] = []
    for name in names:
        src = data_root / name
        if not (src / sweep.SPEC_FILE).exists():
            continue
        one = json.loads((src / sweep.SPEC_FILE).read_text())
        if not spec:
            spec = one
        else:
            spec["methods"] += [m for m in one["methods"] if m not in spec["methods"]]
            for key, vals in one.get("grid", {}).items():
                mine = spec.setdefault("grid", {}).setdefault(key, [])
                mine += [v for v in vals if v not in mine]
        for r in stored(name, data_root):
            if log is None or r["log"] == log:
                records.append(dict(r, _source=name))
    if not spec:
        raise UsageError(f"no stored sweep {', '.join(names)} in {data_root}")
    if log is not None:
        spec["logs"] = [log]
    for values_ in spec.get("grid", {}).values():
        with contextlib.suppress(TypeError):
            values_.sort()
    with tempfile.TemporaryDirectory(prefix="tslam-results-") as tmp:
        tmp = Path(tmp)
        (tmp / sweep.SPEC_FILE).write_text(json.dumps(spec, sort_keys=True))
        (tmp / sweep.RUNS_DIR).mkdir()
        with open(tmp / sweep.STORE_FILE, "w") as fh:
            for i, r in enumerate(records):
                source = r.pop("_source")
                r["index"] = i
                fh.write(json.dumps(r) + "\n")
                run = data_root / source / (r.get("folder") or "-")
                if r.get("folder") and run.is_dir():
                    (tmp / r["folder"]).symlink_to(run.resolve())
        yield tmp


# ---------------------------------------------------------------- numbers
def _finite(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def ok_rows(names, data_root: Path = DATA, estimate: str = "online") -> list[dict]:
    """Flat rows (:func:`tslam.report.tables.run_rows`) of the finished runs of stored sweeps."""
    from tslam.report import tables

    names = [names] if isinstance(names, str) else list(names)
    if not any((data_root / n).exists() for n in names):
        return []
    with unpacked(names, data_root=data_root) as folder:
        rows = tables.run_rows(folder)
    return [r for r in rows if r["status"] == "ok" and r["estimate"] == estimate]


def values(rows, metric: str, **where) -> list[float]:
    from tslam.report.tables import row_value

    out = []
    for r in rows:
        if all(row_value(r, k) == v for k, v in where.items()):
            v = r["metrics"].get(metric)
            if _finite(v):
                out.append(float(v))
    return out


def fmt(v, digits: int = 3) -> str:
    """A number to ``digits`` significant digits (``-`` where undefined)."""
    if v is None or not _finite(v):
        return "-"
    return f"{v:.{digits}g}"


def spread(vs: list[float], digits: int = 3) -> str:
    """``median [min, max] (n)`` of a list."""
    if not vs:
        return "-"
    return (
        f"{fmt(statistics.median(vs), digits)} [{fmt(min(vs), digits)}, "
        f"{fmt(max(vs), digits)}] ({len(vs)})"
    )


def _range(vs: list[float]) -> str:
    return f"{fmt(min(vs))} to {fmt(max(vs))}" if vs else "- (undefined)"


def _lost(rows, **where) -> str:
    """``k / n``: runs lost by the one definition among the ``n`` where it is defined."""
    from tslam.metrics import tracking_failure
    from tslam.report.tables import row_value

    flags = [
        tracking_failure(r["metrics"])
        for r in rows
        if all(row_value(r, k) == v for k, v in where.items())
    ]
    flags = [f for f in flags if f is not None]
    return f"{sum(flags)} / {len(flags)}" if flags else "-"


def md_table(columns: list[str], rows: list[list[str]]) -> str:
    from tslam.report.tables import format_table

    return format_table(columns, rows, "md", set(columns[1:]))


def run_time_s(rows: list[dict]) -> list[float]:
    return [r["timing"]["total_s"] for r in rows if _finite((r.get("timing") or {}).get("total_s"))]


# ---------------------------------------------------------------- the page's own panels
def figure_localisation(rows: list[dict], log: str, path: Path) -> Path | None:
    """The paper's Fig. 2 (left and middle): E of the input and the filter against lambda,
    zeta(T) against T per lambda, and Omega against lambda (mean and minimum)."""
    from matplotlib.figure import Figure

    from tslam.report.figures import mark_unity

    mine = [r for r in rows if r["log"] == log]
    levels = sorted({r["noise_level"] for r in mine})
    if not levels:
        return None
    fig = Figure(figsize=(13, 3.6), layout="constrained")
    ax_e, ax_z, ax_o = fig.subplots(1, 3)
    e_in = [statistics.mean(values(mine, "E_in_m", noise_level=v)) for v in levels]
    e_pf = [statistics.mean(values(mine, "E_m", noise_level=v)) for v in levels]
    ax_e.plot(levels, np.array(e_in) * 1e3, "b--", marker="o", label="$E^{IN}$ (input)")
    ax_e.plot(levels, np.array(e_pf) * 1e3, "r-", marker="o", label="$E^{PF}$ (filter)")
    ax_e.set_yscale("log")
    ax_e.set_xlabel("noise level $\\lambda$")
    ax_e.set_ylabel("median position error [mm], mean over realisations")
    ax_e.legend(fontsize=8)
    keys = sorted(
        {k for r in mine for k in r["metrics"] if re.fullmatch(r"zeta_\d+(\.\d+)?s", k)},
        key=lambda k: float(k[5:-1]),
    )
    for i, v in enumerate(levels):
        ts, zs = [], []
        for k in keys:
            vs = values(mine, k, noise_level=v)
            if vs:
                ts.append(float(k[5:-1]) / 60.0)
                zs.append(statistics.mean(vs))
        colour = (0.2 + 0.8 * i / max(1, len(levels) - 1), 0.1, 0.1)
        ax_z.plot(ts, zs, "-", marker=".", color=colour, label=f"$\\lambda$ = {v:g}")
    mark_unity(ax_z)
    ax_z.set_xlabel("$T_\\zeta$ [min]")
    ax_z.set_ylabel("$\\zeta$, mean over realisations")
    ax_z.legend(fontsize=7)
    om = [values(mine, "omega", noise_level=v) for v in levels]
    ax_o.plot(levels, [statistics.mean(o) for o in om], "r-", marker="o", label="mean")
    ax_o.plot(levels, [min(o) for o in om], "r--", marker="v", label="minimum")
    ax_o.plot(levels, [max(o) for o in om], "r:", marker="^", label="maximum")
    mark_unity(ax_o)
    ax_o.set_xlabel("noise level $\\lambda$")
    ax_o.set_ylabel("$\\Omega$")
    ax_o.legend(fontsize=8)
    fig.suptitle(f"Localisation only on {log} (pf, given the true map)", fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def map_contrast(grid_map, arena, prior: float, ground_truth=None, alignment=None) -> dict:
    """How a final map reads against the truth: the mean probability of the cells within 20 mm
    of a true surface and of the free cells more than 60 mm from any surface, among the cells
    within 150 mm of the true path (where the whiskers could reach), beside the prior.

    ``alignment`` (a pose ``H`` from :func:`tslam.geometry.align_2d` of the estimate onto the
    truth) places a map made in the estimate's frame in the truth's, as the figures draw it."""
    p = grid_map.probability
    ny, nx = p.shape
    x0, y0 = np.asarray(grid_map.origin, float)
    xs = x0 + (np.arange(nx) + 0.5) * grid_map.resolution
    ys = y0 + (np.arange(ny) + 0.5) * grid_map.resolution
    centres = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    if alignment is not None:
        from tslam import geometry

        centres = geometry.transform_points(np.asarray(alignment, float), centres)
    clearance = np.asarray(arena.clearance(centres), float).reshape(ny, nx)
    reach = np.ones_like(p, bool)
    if ground_truth is not None:
        from scipy.spatial import cKDTree

        d, _ = cKDTree(ground_truth[:, :2]).query(centres)
        reach = d.reshape(ny, nx) < 0.15
    surface = p[reach & (np.abs(clearance) < 0.02)]
    free = p[reach & (clearance > 0.06)]
    return {
        "prior": prior,
        "surface_mean_p": float(surface.mean()) if surface.size else math.nan,
        "free_mean_p": float(free.mean()) if free.size else math.nan,
        "surface_cells": int(surface.size),
        "free_cells": int(free.size),
    }


# ---------------------------------------------------------------- the page
def _sweep_figures(names, log: str, data_root: Path, img: Path) -> dict[str, str]:
    """The toolkit's own figures of one log of stored sweeps: ``{file stem: page path}``."""
    from tslam.report import figures

    names = [names] if isinstance(names, str) else list(names)
    out = img / f"{names[0]}-{log}"
    if out.exists():
        shutil.rmtree(out)
    with unpacked(names, log, data_root) as folder:
        written = figures.plot_folder(folder, out)
    return {p.stem: p.relative_to(PAGE.parent).as_posix() for p in written}


def _logs(rows) -> list[str]:
    return sorted({r["log"] for r in rows}, key=lambda s: (s != "shrewbot-arena", s))


#: Sweep files outside benchmarks/experiments/.
SPECS = {"suite": "benchmarks/sweeps/tactile_suite_short.yaml"}


def spec_path(name: str) -> Path:
    return REPO / SPECS.get(name, f"benchmarks/experiments/{name}.yaml")


def _command(name: str) -> str:
    spec = spec_path(name).relative_to(REPO).as_posix()
    return (
        f"`tslam bench {spec} --out out/exp/{name}` then "
        f"`python benchmarks/experiments/publish.py store out/exp/{name} {name}`"
    )


def _provenance(name: str, data_root: Path) -> str:
    records = stored(name, data_root)
    if not records:
        return ""
    ok = [r for r in records if r.get("status") == "ok"]
    failed = len(records) - len(ok)
    versions = (ok[0].get("result") or {}).get("versions", {}) if ok else {}
    total = sum((r.get("result") or {}).get("timing", {}).get("total_s", 0.0) or 0.0 for r in ok)
    text = (
        f"*Sweep `{name}`: {len(ok)} runs stored in `docs/results/data/{name}/`"
        + (f", {failed} failed (recorded with their errors)" if failed else "")
        + f"; {total / 60:.1f} min of run time in all"
    )
    if versions:
        text += "; " + ", ".join(f"{k} {v}" for k, v in sorted(versions.items()))
    return text + f". Made by {_command(name)}.*"


def section_localisation(data_root: Path, img: Path) -> str:
    rows = [r for r in ok_rows("localisation", data_root) if r["method"] == "pf"]
    if not rows:
        return ""
    parts = [
        "## Localisation only (the paper's Fig. 2)",
        "",
        "The filter (`pf`, `mode=localisation`, N_P = 100) is given the true map (the arena "
        "rasterised, feathered +-50 mm); the input's noise is mixed by lambda (eq. 1). A "
        "realisation is a seed of the filter on the same simulated log (the input of eq. 1 is "
        "deterministic). "
        "A run is lost (a tracking failure) when its estimate is more than 0.3 m from the "
        "truth at some whisk (docs/definitions.md; `-` where the stored runs predate the "
        "metric: re-run the sweep to fill it).",
        "",
    ]
    for log in _logs(rows):
        mine = [r for r in rows if r["log"] == log]
        levels = sorted({r["noise_level"] for r in mine})
        table = []
        for v in levels:
            e_in = values(mine, "E_in_m", noise_level=v)
            e = values(mine, "E_m", noise_level=v)
            table.append(
                [
                    f"{v:g}",
                    fmt(1e3 * statistics.mean(e_in)),
                    fmt(1e3 * statistics.mean(e)),
                    _lost(mine, noise_level=v),
                    spread(values(mine, "omega", noise_level=v)),
                    spread(values(mine, "zeta_1800s", noise_level=v)),
                ]
            )
        cols = ["lambda", "E_in [mm]", "E_pf [mm]", "lost", "Omega", "zeta (30 min)"]
        path = figure_localisation(mine, log, img / f"localisation-{log}.png")
        figs = _sweep_figures("localisation", log, data_root, img)
        parts += [f"### {log}", "", md_table(cols, table), ""]
        parts.append(
            "Means over realisations for E; Omega and zeta as median [min, max] (n). "
            "Command: `python benchmarks/experiments/publish.py page` (from the stored sweep)."
        )
        parts.append("")
        if path is not None:
            parts += [f"![localisation on {log}]({path.relative_to(PAGE.parent).as_posix()})", ""]
        if "trajectories_pf" in figs:
            parts += [f"![median-Omega run on {log}]({figs['trajectories_pf']})", ""]
        lo, hi = levels[0], levels[-1]
        e_lo = statistics.mean(values(mine, "E_m", noise_level=lo))
        e_hi = statistics.mean(values(mine, "E_m", noise_level=hi))
        i_lo = statistics.mean(values(mine, "E_in_m", noise_level=lo))
        i_hi = statistics.mean(values(mine, "E_in_m", noise_level=hi))
        parts.append(
            f"**Against the paper.** The paper's filter error rose from 15 mm to 37 mm while its "
            f"input's rose from 170 mm to 1260 mm (lambda 0.1 to 1), tracking held in 100 of "
            f"100 trials. Here on {log}: {1e3 * e_lo:.0f} mm to {1e3 * e_hi:.0f} mm against "
            f"{1e3 * i_lo:.0f} mm to {1e3 * i_hi:.0f} mm; "
            + (
                f"lost in {_lost(mine)} runs."
                if _lost(mine) != "-"
                else "losses not counted (the stored runs predate the metric)."
            )
        )
        parts.append("")
    parts += [_provenance("localisation", data_root), ""]
    return "\n".join(parts)


def section_mapping(data_root: Path, img: Path) -> str:
    from tslam.report.figures import _arena_of
    from tslam.run import RunResult

    names = ["mapping", "graph"]
    rows = [r for r in ok_rows(names, data_root) if r["noise_level"] == 0.0]
    if not rows:
        return ""
    parts = [
        "## Mapping only (the paper's Fig. 3)",
        "",
        "lambda = 0: the input is the ground truth, so the map shows the mapping model alone "
        "(`pf`, `mode=mapping`; `graph` given the same input). Measured: the mean contact "
        "probability of the cells within 20 mm of a true surface and of free cells more than "
        "60 mm from one, among cells within 150 mm of the path, beside the prior.",
        "",
    ]
    table = []
    figs_all = {}
    for log in _logs(rows):
        figs_all[log] = _sweep_figures(names, log, data_root, img)
        arena = _arena_of(log)
        for r in [r for r in rows if r["log"] == log]:
            with unpacked(names, log, data_root) as tmp:
                result = RunResult.load(tmp / r["folder"])
            if result.map is None or arena is None:
                continue
            prior = r["settings"].get("p_prior", math.nan)
            c = map_contrast(result.map, arena, prior, result.ground_truth)
            table.append(
                [
                    log,
                    r["method"],
                    fmt(c["surface_mean_p"]),
                    fmt(c["free_mean_p"]),
                    fmt(prior) if _finite(prior) else "-",
                ]
            )
    cols = ["log", "method", "p near surfaces", "p in free space", "prior"]
    parts += [md_table(cols, table), ""]
    for log, figs in figs_all.items():
        for method in ("pf", "graph"):
            key = f"trajectories_{method}"
            if key in figs:
                parts += [f"![{method} map on {log}]({figs[key]})", ""]
    parts.append(
        "**Against the paper.** Its Fig. 3 shows surfaces dark and the swept interior light, "
        "with the arena's outline recognisable; the table measures the same contrast."
    )
    parts += ["", _provenance("mapping", data_root), ""]
    parts += [_provenance("graph", data_root), ""]
    return "\n".join(parts)


def section_params(data_root: Path, img: Path) -> str:
    rows = ok_rows("params", data_root)
    if not rows:
        return ""
    levels = sorted({r["noise_level"] for r in rows})
    nps = sorted({r["settings"]["n_particles"] for r in rows})
    priors = sorted({r["settings"]["p_prior"] for r in rows})
    table, picks = [], []
    for n in nps:
        for p in priors:
            line = [str(n), f"{p:g}"]
            for v in levels:
                om = values(rows, "omega", n_particles=n, p_prior=p, noise_level=v)
                line.append(f"{fmt(statistics.mean(om))} ({fmt(max(om))})" if om else "-")
            table.append(line)
    for v in levels:
        scored = []
        for n in nps:
            for p in priors:
                om = values(rows, "omega", n_particles=n, p_prior=p, noise_level=v)
                if om:
                    scored.append((statistics.mean(om), max(om), n, p))
        if scored:
            best_mean = min(scored)
            best_max = min(scored, key=lambda s: (s[1], s[0]))
            picks += [("min-mean", v, best_mean), ("min-max", v, best_max)]
    pick_rows = [
        [kind, f"{v:g}", str(s[2]), f"{s[3]:g}", fmt(s[0]), fmt(s[1])] for kind, v, s in picks
    ]
    n_01 = sum(1 for _, _, s in picks if s[3] == 0.1)
    n_top = sum(1 for _, _, s in picks if s[2] == max(nps))
    cols = ["N_P", "p_prior"] + [f"lambda {v:g}" for v in levels]
    parts = [
        "## Parameter search (the paper's section III-C)",
        "",
        "Full tSLAM (`pf`), N_P x p_prior at five noise levels, five realisations each. Cells: "
        "mean Omega over realisations (maximum in brackets).",
        "",
        md_table(cols, table),
        "",
        "The best point at each noise level, by minimum mean and by minimum maximum Omega "
        "(the paper's ten picks):",
        "",
        md_table(["criterion", "lambda", "N_P", "p_prior", "mean Omega", "max Omega"], pick_rows),
        "",
        f"**Against the paper.** The paper found p_prior = 0.1 in 7 of its 10 picks and more "
        f"particles helping up to about 300. Here p_prior = 0.1 is the pick in {n_01} of "
        f"{len(picks)}, and the largest N_P tried ({max(nps)}) in {n_top} of {len(picks)}.",
        "",
        _provenance("params", data_root),
        "",
    ]
    return "\n".join(parts)


def _slam_table(rows: list[dict], log: str) -> tuple[list[str], list[list[str]]]:
    mine = [r for r in rows if r["log"] == log]
    table = []
    keyset = sorted(
        {
            (r["method"], r["estimate"], r["settings"].get("n_particles") or 0, r["noise_level"])
            for r in mine
        },
        key=lambda k: (k[0] != "dead-reckoning", k[0], k[1], k[2], k[3]),
    )
    for method, estimate, n_p, v in keyset:
        sel = [
            r
            for r in mine
            if r["method"] == method
            and r["estimate"] == estimate
            and (r["settings"].get("n_particles") or 0) == n_p
            and r["noise_level"] == v
        ]
        table.append(
            [
                method if estimate == "online" else f"{method} (smoothed)",
                str(n_p) if n_p else "-",
                f"{v:g}",
                spread(values(sel, "omega")),
                spread(values(sel, "zeta_1800s")),
                fmt(statistics.median(values(sel, "E_m") or [math.nan]) * 1e3),
                fmt(
                    statistics.median(values(sel, "relations_trans_abs_mean_m") or [math.nan]) * 1e3
                ),
                fmt(statistics.median(run_time_s(sel) or [math.nan])),
            ]
        )
    cols = [
        "method",
        "N_P",
        "lambda",
        "Omega",
        "zeta (30 min)",
        "E [mm]",
        "rel. trans. [mm]",
        "run [s]",
    ]
    return cols, table


def section_slam(data_root: Path, img: Path) -> str:
    names = ["slam", "graph"]
    logs = set(_logs(ok_rows("slam", data_root)))
    rows = [
        r
        for r in ok_rows(names, data_root) + ok_rows(names, data_root, estimate="smoothed")
        if r["log"] in logs and r["noise_level"] > 0
    ]
    if not rows:
        return ""
    online = [r for r in rows if r["estimate"] == "online"]
    n_real = max((len([r for r in online if _point(r) == _point(x)]) for x in online), default=0)
    parts = [
        "## Full tSLAM (the paper's Figs. 4 and 5), `pf` beside `graph`",
        "",
        f"Omega and zeta as median [min, max] (n) over realisations ({n_real} per point here; "
        "the paper ran 100). E is the median position error after alignment, median over "
        "realisations; rel. trans. the Kümmerle relation error (mean absolute translational "
        "error over relations made from the ground truth, 10 s and 1 m apart plus random pairs), "
        "median over realisations; run the median run time on one worker.",
        "",
    ]
    for log in _logs(online):
        cols, table = _slam_table(rows, log)
        figs = _sweep_figures(names, log, data_root, img)
        parts += [f"### {log}", "", md_table(cols, table), ""]
        for key in ("error_vs_n_particles", "error_vs_noise_level", "omega_last_hist"):
            if key in figs:
                parts += [f"![{key} on {log}]({figs[key]})", ""]
        for method in ("pf", "graph"):
            if f"maps_{method}" in figs:
                parts += [f"![{method} maps on {log}]({figs[f'maps_{method}']})", ""]
        mine = [r for r in online if r["log"] == log and r["method"] == "pf"]
        if mine:
            top_n = max(r["settings"]["n_particles"] for r in mine)
            top_v = max(r["noise_level"] for r in mine)
            z = values(mine, "zeta_1800s", n_particles=top_n, noise_level=top_v)
            o = values(online, "omega", log=log, method="pf")
            zz = values(online, "zeta_1800s", log=log, method="pf")
            parts.append(
                f"**Against the paper** (its min Omega and zeta about 0.2 across N_P and lambda, "
                f"max above 1 in some realisations, 98 of 100 trials with zeta < 1 at lambda = 1): "
                f"here pf's Omega over all points ranges {_range(o)} and "
                f"zeta {_range(zz)}; at N_P = {top_n}, lambda = {top_v:g}, "
                f"{sum(x < 1 for x in z)} of {len(z)} realisations have zeta < 1."
            )
            parts.append("")
    times = run_time_s(online)
    if times:
        total = sum(times)
        per_real = total / max(1, n_real)
        parts.append(
            f"**Time.** These {len(online)} runs took {total / 60:.1f} min of run time. The "
            f"paper's 100 realisations per point would take about {per_real * 100 / 3600:.1f} h "
            f"on one core of this machine, {per_real * 100 / 3600 / 2:.1f} h on its two, and "
            f"about {per_real * 100 / 60 / 32:.0f} min on a 32-worker Dask cluster "
            "(`tslam bench ... --scheduler tcp://host:8786`; the harness's scaling is measured in "
            "`benchmarks/results/bench_sweep.json`)."
        )
        parts.append("")
    parts += [_provenance("slam", data_root), "", _provenance("graph", data_root), ""]
    return "\n".join(parts)


def section_behaviour(data_root: Path, img: Path) -> str:
    from tslam.report.figures import _arena_of
    from tslam.run import RunResult

    names = ["behaviour", "graph"]
    logs = set(_logs(ok_rows("behaviour", data_root)))
    rows = [
        r
        for r in ok_rows(names, data_root) + ok_rows(names, data_root, "smoothed")
        if r["log"] in logs and (r["method"] != "graph" or r["noise_level"] == 1.0)
    ]
    if not rows:
        return ""
    parts = [
        "## Beyond the paper: tactile attention against wall following",
        "",
        "The same arena, simulated with each behaviour (`shrewbot-arena`: attention; "
        "`shrewbot-arena-wall`: wall following), full tSLAM at lambda = 1. The map columns "
        "measure the median-Omega run's final map, aligned onto the truth by H^X as the "
        "figures draw it, as in the mapping section.",
        "",
    ]
    table = []
    for log in _logs(rows):
        cols, t = _slam_table(rows, log)
        arena = _arena_of(log)
        for line in t:
            method = line[0].split(" ")[0]
            sel = [
                r
                for r in rows
                if r["log"] == log and r["method"] == method and r["estimate"] == "online"
            ]
            ranked = sorted(
                (r for r in sel if _finite(r["metrics"].get("omega"))),
                key=lambda r: (r["metrics"]["omega"], r["run_id"]),
            )
            contrast = ["-", "-"]
            if ranked and arena is not None and "smoothed" not in line[0]:
                med = ranked[(len(ranked) - 1) // 2]
                with unpacked(names, log, data_root) as tmp:
                    folder = tmp / med["folder"]
                    res = RunResult.load(folder) if (folder / "map.npz").exists() else None
                if res is not None:
                    from tslam import geometry

                    h = geometry.align_2d(res.poses[:, :2], res.ground_truth[:, :2])
                    c = map_contrast(res.map, arena, math.nan, res.ground_truth, h)
                    contrast = [fmt(c["surface_mean_p"]), fmt(c["free_mean_p"])]
            table.append([log, *line[:1], *line[3:7], *contrast])
    cols = [
        "log",
        "method",
        "Omega",
        "zeta (30 min)",
        "E [mm]",
        "rel. trans. [mm]",
        "map: p near surfaces",
        "map: p in free space",
    ]
    parts += [md_table(cols, table), "", _provenance("behaviour", data_root), ""]
    parts += [_provenance("graph", data_root), ""]
    return "\n".join(parts)


def _page_path(path: Path) -> str:
    """``path`` as the page links it: relative to the page where it lies beside it."""
    try:
        return path.resolve().relative_to(PAGE.parent).as_posix()
    except ValueError:
        return path.as_posix()


SWEEP_SCALING = REPO / "benchmarks" / "results" / "bench_sweep.json"


def suite_time(records: list[dict], workers: int = 32) -> str:
    """How long the stored runs took here and would take on ``workers`` workers: the sum of the
    runs' own times over ``workers`` at the per-worker efficiency measured by
    ``benchmarks/bench_sweep.py`` (1 vs 2 workers), never less than the longest run."""
    own = [r["wall_s"] for r in records if _finite(r.get("wall_s"))]
    if not own:
        return ""
    spans = [
        (r["started"], r["finished"]) for r in records if r.get("started") and r.get("finished")
    ]
    span = max(f for _, f in spans) - min(s for s, _ in spans) if spans else math.nan
    efficiency = 1.0
    if SWEEP_SCALING.exists():
        efficiency = json.loads(SWEEP_SCALING.read_text())["speedup"] / 2.0
    projected = max(sum(own) / (workers * efficiency), max(own))
    return (
        f"**Time.** {len(own)} runs, {sum(own) / 60:.1f} min of run time in all (the longest "
        f"{max(own):.0f} s), {span / 60:.1f} min from the first start to the last finish here. On a "
        f"{workers}-worker Dask cluster at the per-worker efficiency measured on this machine "
        f"({efficiency:.2f}, `benchmarks/results/bench_sweep.json`) the runs would take about "
        f"{projected / 60:.1f} min, after the logs are simulated (the sweep makes them first, "
        "one after the other, in the client)."
    )


def section_suite(data_root: Path, img: Path) -> str:
    """The tactile rows over many logs: the stored suite's leaderboard and its figure."""
    from tslam.report import leaderboard
    from tslam.report.tables import format_table

    records = stored("suite", data_root)
    if not records:
        return ""
    spec = json.loads((data_root / "suite" / "spec.json").read_text())
    logs = sorted({r["log"] for r in records})
    worlds = sorted({leaderboard.world_of(log) for log in logs})
    methods = sorted({r["method"] for r in records})
    tables = leaderboard.leaderboard_tables(records, timing=True)
    figure = img / "suite-omega.png"
    img.mkdir(parents=True, exist_ok=True)
    with unpacked("suite", data_root=data_root) as folder:
        leaderboard.leaderboard_figure(folder, figure)
    parts = [
        "## The tactile benchmark: every world, behaviour and log (the leaderboard)",
        "",
        f"{len(logs)} simulated logs ({len({w for w, _ in worlds})} worlds x "
        f"{len({b for _, b in worlds})} behaviours, "
        f"{len({log.partition('@')[2] for log in logs})} evaluation seeds each), "
        f"{', '.join(methods)} on every log at lambda = "
        f"{', '.join(f'{v:g}' for v in spec.get('grid', {}).get('noise_level', [1.0]))}. "
        "Over the runs of a row: Omega, zeta and the relation error as median [inter-quartile "
        "range], a bootstrap 95 % interval of the median Omega, the share of runs better than "
        f"their odometry (Omega < 1) and the share lost ({leaderboard.TRACKING_FAILURE}; "
        "docs/definitions.md), the median ms per whisk and the largest peak memory. "
        "`tslam leaderboard out/exp/suite` prints the same tables from the sweep folder.",
        "",
        "### Across worlds",
        "",
        format_table(*tables["across_worlds"], "md", leaderboard.NUMERIC),
        "",
        f"![Omega per world]({_page_path(figure)})",
        "",
        "### Per world",
        "",
        format_table(*tables["per_world"], "md", leaderboard.NUMERIC),
        "",
        suite_time(records),
        "",
        _provenance("suite", data_root),
        "",
    ]
    return "\n".join(parts)


SCALE = REPO / "benchmarks" / "results" / "bench_scale.json"


def section_scale(path: Path = SCALE) -> str:
    """The 10-hour building log (``benchmarks/bench_scale.py``'s stored figures)."""
    if not path.exists():
        return ""
    r = json.loads(path.read_text())
    rows = []
    for method in ("pf", "graph"):
        m = r.get(method)
        if not m:
            continue
        for hour, w in sorted(m["per_hour"].items(), key=lambda kv: int(kv[0])):
            rows.append(
                [
                    method,
                    hour,
                    f"{w['cpu_ms_mean']:.3g}",
                    f"{w['cpu_ms_median']:.3g}",
                    f"{w['map_storage_mb']:.3g}" if "map_storage_mb" in w else "-",
                ]
            )
    whole = [
        f"`{k}`: {r[k]['total_cpu_s']:.0f} CPU s for {r[k]['n_whisks']} whisks, peak RSS "
        f"{r[k]['peak_rss_mb']:.0f} MiB, Omega {fmt(r[k]['metrics']['omega'])}, largest error "
        f"{fmt(r[k]['metrics']['error_max_m'])} m"
        for k in ("pf", "graph")
        if k in r
    ]
    parts = [
        "## Scale: a 10-hour log in the building",
        "",
        f"`{r['log']}` ({r['whisks_per_hour']} whisks an hour"
        + (
            ", simulated beforehand and given as a file"
            if r["simulate"].get("given")
            else f", simulated in {r['simulate']['cpu_s']:.0f} CPU s"
        )
        + "). CPU time per whisk of `step()` over the hour "
        "before each mark (one core, on a machine shared with other jobs), and for `pf` "
        "(N_P = 100, a 10 m x 10 m map) its map storage at the mark.",
        "",
        md_table(["method", "hour", "CPU ms/whisk, mean", "median", "map MB"], rows),
        "",
        "; ".join(whole) + ".",
        "",
        *[f"- {v}" for v in r.get("verdicts", [])],
        "",
        "*Made by `python benchmarks/bench_scale.py` (`benchmarks/results/bench_scale.json`).*",
        "",
    ]
    return "\n".join(parts)


HEADER = """# Results: the paper's experiments, reproduced and extended

Pearson et al. (ICRA 2013) evaluated their tactile SLAM filter on 2857 whisks (62 minutes) of
Shrewbot in a circular arena; that data is not public. Every number here comes from tslam's
simulator instead: first the tactile suite's leaderboard over many worlds and logs, then the
paper's experiments on single logs (`shrewbot-arena`, seed 2013, and a second arena,
`square-arena`), so the comparison with the paper is of behaviour and trends, not of the same
log. Metrics as in docs/definitions.md (zeta is a ratio of sums; Omega = E / E_in after a
reflection-free alignment; a run is lost when its estimate is more than 0.3 m from the truth,
unaligned, at some whisk).

Everything on this page is regenerated from the results stored in `docs/results/data/` by one
command:

```bash
python benchmarks/experiments/publish.py page
```

and each sweep is re-run by the command named under its section (or all of them:
`python benchmarks/experiments/publish.py run-all`).
"""


def build_page(data_root: Path = DATA, page: Path = PAGE, img: Path = IMG) -> Path:
    """Write ``page`` and its figures in ``img`` from the sweeps stored in ``data_root``."""
    import matplotlib

    matplotlib.use("Agg")
    img.mkdir(parents=True, exist_ok=True)
    sections = [
        section_suite(data_root, img),
        section_scale(),
        section_localisation(data_root, img),
        section_mapping(data_root, img),
        section_params(data_root, img),
        section_slam(data_root, img),
        section_behaviour(data_root, img),
    ]
    notes = REPO / "benchmarks" / "experiments" / "notes.md"
    text = HEADER + "\n" + "\n".join(s for s in sections if s)
    if notes.exists():
        text += "\n" + notes.read_text()
    page.write_text(text)
    return page
