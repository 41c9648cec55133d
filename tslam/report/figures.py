"""Figures from results alone: the paper's Fig. 2 (right), 4 and 5, for every method of a sweep.

Plot functions take a matplotlib ``ax`` and compose; :func:`plot_folder` draws a sweep folder (or
one run's folder) into PNG files. Figures are made with ``matplotlib.figure.Figure`` directly, so
nothing here touches pyplot's global state or the backend.

- :func:`plot_error_curves`: an error metric against a grid key (``n_particles``, ``noise_level``,
  ...): per parameter point the minimum (dash-dot), median (solid) and maximum (dashed) over
  realisations, then, as in the paper's Fig. 4, the mean of each over the other grid keys (the
  figure names the keys it averaged over); a row of panels per estimate (online, and smoothed
  where the methods smooth). Unity (no improvement on the input) is a thick grey line.
- :func:`plot_omega_histogram`: the distribution of ``omega`` at the last step (``omega_last``,
  the paper's ``omega_{N_W}``) over realisations, unity marked.
- :func:`plot_map` and :func:`plot_trajectories`: a run's final map (contact probability, white
  to dark grey, with a colour bar) with the ground truth (black), the method's online estimate
  (red; the smoothed one, where there is one, dark red dotted) and the input's dead reckoning
  (blue, dashed, drawn on top so that it shows where an estimate follows it), in the frame they
  were made in: all start at the same pose (square), the ends are triangles. The view is the
  part of the map that was observed, the trajectories and the arena, not the map's whole extent;
  where only the first and last steps are drawn, the title says so.
- Maps at the minimum, median and maximum Omega (Fig. 5) are drawn through the alignment
  ``H^X`` of the run's trajectory onto the ground truth, for comparison across runs.
"""

from __future__ import annotations

import logging
import math
import statistics
from pathlib import Path

import numpy as np

from tslam.errors import UsageError

log = logging.getLogger(__name__)

UNITY = dict(color="0.6", linewidth=3.0, zorder=0)
INPUT_LABEL = "input (dead reckoning)"
STYLES = {"min": "-.", "median": "-", "max": "--"}
COLOURS = (
    "tab:red",
    "tab:blue",
    "tab:green",
    "tab:purple",
    "tab:orange",
    "tab:brown",
    "tab:pink",
    "tab:olive",
    "tab:cyan",
    "tab:gray",
)
METRIC_LABELS = {
    "omega": r"$\Omega$",
    "zeta_1800s": r"$\zeta$ ($T_\zeta$ = 30 min)",
    "omega_last": r"$\omega_{N_W}$",
    "E_m": "E [m]",
}
#: Grid keys drawn on a logarithmic axis (as the paper draws N_P) when they span 4x or more.
LOG_KEYS = {"n_particles"}
KEY_LABELS = {
    "n_particles": r"$N_P$",
    "noise_level": r"noise level $\lambda$",
    "p_prior": r"$p_{prior}$",
}


def _finite(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def mark_unity(ax, axis: str = "y") -> None:
    """The paper's thick grey line at 1 (``axis="y"``: horizontal; ``"x"``: vertical)."""
    (ax.axhline if axis == "y" else ax.axvline)(1.0, **UNITY)


def error_curves(rows: list[dict], x_key: str, metric: str) -> dict:
    """``{"x": [...], "min": [...], "median": [...], "max": [...]}`` for :func:`plot_error_curves`.

    ``rows`` are :func:`tslam.report.tables.run_rows` rows of one method and estimate. Each
    parameter point (``x_key`` and every other setting and the noise level) gives the min,
    median and max of ``metric`` over its realisations; for each ``x`` the curves are the means
    of those over the points with that ``x``.
    """
    from tslam.report.tables import row_value

    points: dict[tuple, list[float]] = {}
    for row in rows:
        value = row["metrics"].get(metric)
        x = row_value(row, x_key)
        if row["status"] != "ok" or not _finite(value) or not _finite(x):
            continue
        others = tuple(sorted((k, repr(v)) for k, v in row["settings"].items() if k != x_key))
        key = (
            float(x),
            row["log"],
            float(row["noise_level"]) if x_key != "noise_level" else 0,
            others,
        )
        points.setdefault(key, []).append(float(value))
    by_x: dict[float, list[tuple[float, float, float]]] = {}
    for key, values in points.items():
        by_x.setdefault(key[0], []).append((min(values), statistics.median(values), max(values)))
    xs = sorted(by_x)
    return {
        "x": xs,
        "min": [float(np.mean([s[0] for s in by_x[x]])) for x in xs],
        "median": [float(np.mean([s[1] for s in by_x[x]])) for x in xs],
        "max": [float(np.mean([s[2] for s in by_x[x]])) for x in xs],
        "averaged": averaged_keys(points, x_key),
    }


def averaged_keys(points, x_key: str) -> dict[str, list]:
    """The keys that take more than one value among the parameter points of one ``x``: what
    :func:`error_curves` averaged over, each with its values (as text, sorted)."""
    by_x: dict[float, dict[str, set]] = {}
    for x, log_name, noise, others in points:
        seen = by_x.setdefault(x, {})
        seen.setdefault("log", set()).add(str(log_name))
        if x_key != "noise_level":
            seen.setdefault("noise_level", set()).add(repr(noise))
        for key, value in others:
            seen.setdefault(key, set()).add(value)
    out: dict[str, set] = {}
    for seen in by_x.values():
        for key, values in seen.items():
            if len(values) > 1:
                out.setdefault(key, set()).update(values)
    return {k: sorted(v) for k, v in out.items()}


def describe_average(averaged: dict[str, list]) -> str:
    """``"mean over noise_level (0.5, 1.0) and log (2 values)"``, or "" when nothing was."""
    parts = []
    for key, values in averaged.items():
        shown = ", ".join(str(v).strip("'") for v in values) if len(values) <= 4 else None
        parts.append(f"{key} ({shown})" if shown else f"{key} ({len(values)} values)")
    if not parts:
        return ""
    return "each curve the mean over " + (
        parts[0] if len(parts) == 1 else ", ".join(parts[:-1]) + " and " + parts[-1]
    )


def plot_error_curves(
    ax, rows: list[dict], x_key: str, metric: str, label: str = "", color: str = "tab:red"
) -> bool:
    """Min (dash-dot), median (solid) and max (dashed) of ``metric`` against ``x_key``;
    returns False (drawing nothing) when no row has both values."""
    curves = error_curves(rows, x_key, metric)
    if not curves["x"]:
        return False
    for stat in ("min", "median", "max"):
        ax.plot(
            curves["x"],
            curves[stat],
            STYLES[stat],
            color=color,
            marker="o",
            markersize=3,
            label=label if stat == "median" else None,
        )
    return True


def plot_omega_histogram(
    ax, values, bins: int | np.ndarray = 20, color: str = "tab:red", label: str = ""
) -> None:
    """A histogram of ``omega`` values (e.g. ``omega_last`` of each realisation), unity marked."""
    values = np.asarray([v for v in values if _finite(v)], dtype=float)
    mark_unity(ax, axis="x")
    if len(values):
        ax.hist(values, bins=bins, color=color, alpha=0.8, label=label)
    ax.set_xlabel(METRIC_LABELS["omega_last"])
    ax.set_ylabel("realisations")
    from matplotlib.ticker import MaxNLocator

    ax.yaxis.set_major_locator(MaxNLocator(integer=True))


def plot_map(ax, grid, alignment=None, cmap: str = "Greys") -> None:
    """A :class:`~tslam.backends.base.GridMap` (probability 0 white to 1 dark), optionally drawn
    through a rigid transform ``alignment`` (a pose ``(x, y, theta)``, e.g. ``H^X``)."""
    kwargs = dict(
        origin="lower", extent=grid.extent, cmap=cmap, vmin=0.0, vmax=1.0, interpolation="nearest"
    )
    if alignment is not None:
        from matplotlib.transforms import Affine2D

        h = np.asarray(alignment, dtype=float)
        kwargs["transform"] = Affine2D().rotate(h[2]).translate(h[0], h[1]) + ax.transData
    prior, had_data = ax.dataLim.frozen(), ax.has_data()
    image = ax.imshow(grid.probability, **kwargs)
    image.set_in_layout(False)  # inside the axes anyway; measuring it costs a resampling
    # imshow counts its untransformed extent into the data limits: count the corners instead
    if had_data:
        ax.dataLim.set(prior)
    else:
        ax.ignore_existing_data_limits = True
    x0, x1, y0, y1 = grid.extent
    corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    if alignment is not None:
        c, s = math.cos(h[2]), math.sin(h[2])
        corners = corners @ np.array([[c, s], [-s, c]]) + h[:2]
    # the view takes in the map and whatever else is drawn on the axes
    ax.update_datalim(corners)
    ax.autoscale_view()
    ax.set_aspect("equal")
    return image


def plot_arena(ax, arena) -> None:
    """The true geometry (a :class:`tslam.robot.arena.Arena`) as dashed black lines."""
    from tslam.robot.arena import Circle

    shapes = [s for s in (arena.wall, *arena.obstacles) if s is not None]
    for i, shape in enumerate(shapes):
        if isinstance(shape, Circle):
            a = np.linspace(0, 2 * np.pi, 181)
            xy = shape.center + shape.radius * np.stack([np.cos(a), np.sin(a)], -1)
        else:
            xy = np.vstack([shape.vertices, shape.vertices[:1]])
        ax.plot(
            xy[:, 0],
            xy[:, 1],
            "--",
            color="black",
            linewidth=0.8,
            label="true arena" if i == 0 else None,
        )


def _pieces(n: int, n_show: int | None) -> list[slice]:
    if n_show is None or n <= 3 * n_show:
        return [slice(0, n)]
    return [slice(0, n_show), slice(n - n_show, n)]


def plot_trajectories(
    ax,
    ground_truth=None,
    estimate=None,
    odometry=None,
    smoothed=None,
    n_show: int | None = 100,
    label: str = "method",
) -> bool:
    """Positions of the trajectories ``(N, 3)``: ground truth black, estimate red, input blue.

    As in the paper's Fig. 2 only the first and last ``n_show`` samples are drawn when the run
    is long (more than ``3 n_show``; ``None``: all); returns True when it cut them so. The start
    is a square, the ends triangles. The input is dashed and drawn last: an estimate that
    follows it (dead reckoning is the input) shows between its dashes instead of hiding it.
    """
    series = [
        (ground_truth, "black", "-", "ground truth", 2),
        (estimate, "tab:red", "-", f"{label} (online)", 3),
        (smoothed, "darkred", ":", f"{label} (smoothed)", 3),
        (odometry, "tab:blue", "--", INPUT_LABEL, 4),
    ]
    cut = False
    for poses, color, style, name, order in series:
        if poses is None:
            continue
        poses = np.asarray(poses, dtype=float)
        pieces = _pieces(len(poses), n_show)
        cut = cut or len(pieces) > 1
        for i, part in enumerate(pieces):
            ax.plot(
                poses[part, 0],
                poses[part, 1],
                style,
                color=color,
                linewidth=1.0,
                label=name if i == 0 else None,
                zorder=order,
            )
        ax.plot(poses[0, 0], poses[0, 1], "s", color=color, markersize=6, fillstyle="none")
        ax.plot(poses[-1, 0], poses[-1, 1], "^", color=color, markersize=7, zorder=order)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    return cut


def observed_bounds(grid) -> tuple[float, float, float, float] | None:
    """``(x0, x1, y0, y1)`` of the cells of a map that differ from its commonest value (the
    prior: cells nothing was learnt about), or None if none does."""
    prob = np.asarray(grid.probability)
    values, counts = np.unique(prob, return_counts=True)
    rows, cols = np.nonzero(prob != values[np.argmax(counts)])
    if not len(rows):
        return None
    x0, _, y0, _ = grid.extent
    r = grid.resolution
    return (
        x0 + cols.min() * r,
        x0 + (cols.max() + 1) * r,
        y0 + rows.min() * r,
        y0 + (rows.max() + 1) * r,
    )


def view_content(ax, boxes, margin: float = 0.05) -> None:
    """Limit the view to the union of ``boxes`` (``(x0, x1, y0, y1)``; None ones skipped), with
    a ``margin`` fraction of its larger side around it."""
    boxes = [b for b in boxes if b is not None]
    if not boxes:
        return
    x0, y0 = min(b[0] for b in boxes), min(b[2] for b in boxes)
    x1, y1 = max(b[1] for b in boxes), max(b[3] for b in boxes)
    pad = margin * max(x1 - x0, y1 - y0, 1e-3)
    ax.set_xlim(x0 - pad, x1 + pad)
    ax.set_ylim(y0 - pad, y1 + pad)


def _inside(box, ax) -> bool:
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    return box is None or (box[0] >= x0 and box[1] <= x1 and box[2] >= y0 and box[3] <= y1)


def _poses_bounds(*trajectories) -> tuple[float, float, float, float] | None:
    points = [np.asarray(p, float)[:, :2] for p in trajectories if p is not None and len(p)]
    if not points:
        return None
    xy = np.vstack(points)
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    if not len(xy):
        return None
    return (xy[:, 0].min(), xy[:, 0].max(), xy[:, 1].min(), xy[:, 1].max())


def add_colour_bar(fig, image, ax) -> None:
    """The map's colour bar: contact probability, 0 (free) to 1 (a surface)."""
    bar = fig.colorbar(image, ax=ax, shrink=0.8, pad=0.02)
    bar.set_label("contact probability", fontsize=8)
    bar.ax.tick_params(labelsize=7)


# ---------------------------------------------------------------- whole figures
def _figure(n_rows: int, n_cols: int, size=(4.0, 3.2)):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(size[0] * n_cols, size[1] * n_rows), layout="constrained")
    axes = fig.subplots(n_rows, n_cols, squeeze=False)
    return fig, axes


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def _arena_of(log_name: str):
    """The true arena of a whisker log, where the log is at hand and carries it; else None."""
    try:
        from tslam import datasets
        from tslam.logs import whisker
        from tslam.robot.arena import Arena

        path, _ = datasets.resolve(log_name)
        if not datasets.is_whisker_log(path):
            return None
        meta = whisker.load(path).meta
        return Arena.from_dict(meta["arena"]) if "arena" in meta else None
    except Exception as exc:  # the figure is still useful without the true geometry
        log.info("no arena for %s: %s", log_name, exc)
        return None


def figure_error_curves(
    rows: list[dict], methods: list[str], x_key: str, metrics=("omega", "zeta_1800s")
):
    """Fig. 4 (left): one panel per metric, every method with ``x_key`` in its colour."""
    from matplotlib.lines import Line2D

    from tslam.report.tables import row_value

    online = [r for r in rows if r["estimate"] == "online"]
    drawn = [m for m in metrics if any(_finite(r["metrics"].get(m)) for r in online)]
    if not drawn:
        return None
    estimates = [
        e
        for e in ("online", "smoothed")
        if any(r["estimate"] == e and _finite(r["metrics"].get(drawn[0])) for r in rows)
    ]
    fig, axes = _figure(len(estimates), len(drawn), size=(6.4, 3.6))
    averaged: dict[str, set] = {}
    for panels, estimate in zip(axes, estimates, strict=True):
        mine_rows = [r for r in rows if r["estimate"] == estimate]
        for ax, metric in zip(panels, drawn, strict=True):
            mark_unity(ax)
            for i, method in enumerate(methods):
                mine = [r for r in mine_rows if r["method"] == method]
                plot_error_curves(
                    ax, mine, x_key, metric, label=method, color=COLOURS[i % len(COLOURS)]
                )
                for key, values in error_curves(mine, x_key, metric)["averaged"].items():
                    averaged.setdefault(key, set()).update(values)
            xs = [row_value(r, x_key) for r in mine_rows if _finite(row_value(r, x_key))]
            if x_key in LOG_KEYS and xs and min(xs) > 0 and max(xs) >= 4 * min(xs):
                ax.set_xscale("log")
            ax.set_xlabel(KEY_LABELS.get(x_key, x_key))
            ax.set_ylabel(METRIC_LABELS.get(metric, metric))
            ax.set_title(f"{estimate} estimate", fontsize=9)
            handles, _ = ax.get_legend_handles_labels()
            handles += [
                Line2D(
                    [], [], color="black", linestyle=STYLES[stat], label=f"{stat} over realisations"
                )
                for stat in ("max", "median", "min")
            ]
            handles.append(Line2D([], [], label="unity (the input)", **UNITY))
            ax.legend(handles=handles, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    note = describe_average({k: sorted(v) for k, v in averaged.items()})
    if note:
        fig.suptitle(note, fontsize=9)
    return fig


def _largest(rows: list[dict], key: str) -> list[dict]:
    """The rows at the largest value of ``key`` (rows without the key are kept)."""
    from tslam.report.tables import row_value

    values = [row_value(r, key) for r in rows if _finite(row_value(r, key))]
    if not values:
        return rows
    top = max(values)
    return [r for r in rows if row_value(r, key) in (None, top)]


def figure_omega_histograms(rows: list[dict], methods: list[str]):
    """Fig. 4 (right): ``omega_last`` over realisations; a row per method, a column per noise
    level, at the largest ``n_particles`` of the sweep."""
    online = [
        r
        for r in rows
        if r["estimate"] == "online"
        and r["status"] == "ok"
        and _finite(r["metrics"].get("omega_last"))
    ]
    methods = [m for m in methods if any(r["method"] == m for r in online)]
    if not methods:
        return None
    levels = sorted({r["noise_level"] for r in online})
    fig, axes = _figure(len(methods), len(levels), size=(3.0, 2.4))
    for i, method in enumerate(methods):
        mine = _largest([r for r in online if r["method"] == method], "n_particles")
        values = [r["metrics"]["omega_last"] for r in mine]
        bins = np.linspace(0.0, max(2.0, max(values) * 1.05), 21)
        for j, level in enumerate(levels):
            ax = axes[i][j]
            plot_omega_histogram(
                ax,
                [r["metrics"]["omega_last"] for r in mine if r["noise_level"] == level],
                bins=bins,
                color=COLOURS[i % len(COLOURS)],
            )
            n_p = {r["settings"].get("n_particles") for r in mine} - {None}
            extra = f", $N_P$ = {max(n_p)}" if n_p else ""
            ax.set_title(f"{method} (online): $\\lambda$ = {level:g}{extra}", fontsize=9)
    return fig


def _median_run(rows: list[dict], metric: str = "omega") -> dict | None:
    ranked = sorted(
        (r for r in rows if _finite(r["metrics"].get(metric))),
        key=lambda r: (r["metrics"][metric], r["run_id"]),
    )
    return ranked[(len(ranked) - 1) // 2] if ranked else None


def figure_run(result, arena=None, n_show: int | None = 100):
    """Fig. 2 (right): a run's map with its trajectories, in the frame they were made in."""
    fig, axes = _figure(1, 1, size=(7.5, 5.6))
    ax = axes[0][0]
    image = None
    if result.map is not None:
        image = plot_map(ax, result.map)
    if arena is not None:
        plot_arena(ax, arena)
    cut = plot_trajectories(
        ax,
        result.ground_truth,
        result.poses,
        result.odometry,
        result.poses_smoothed,
        n_show=n_show,
        label=result.method,
    )
    # the view: what was mapped, estimated and true; the input's drift may run off it
    shown = [
        _poses_bounds(result.ground_truth, result.poses, result.poses_smoothed),
        None if result.map is None else observed_bounds(result.map),
        None if arena is None else tuple(arena.bounds),
    ]
    view_content(ax, shown)
    drawn_input = (
        None
        if result.odometry is None
        else [result.odometry[part] for part in _pieces(len(result.odometry), n_show)]
    )
    if drawn_input is not None and not _inside(_poses_bounds(*drawn_input), ax):
        for line in ax.get_lines():
            if line.get_label() == INPUT_LABEL:
                line.set_label(f"{INPUT_LABEL}, runs off the view")
    omega = (result.metrics or {}).get("omega")
    title = f"{result.method} on {Path(result.log).name}, $\\lambda$ = {result.noise_level:g}"
    if _finite(omega):
        title += f", $\\Omega$ = {omega:.3f} (online)"
    if cut:
        title += f"\nthe first and last {n_show} of {len(result.poses)} steps drawn (as in the paper's Fig. 2)"
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    if image is not None:
        add_colour_bar(fig, image, ax)
    return fig


def _view_arena(ax, arena, margin: float = 0.1) -> None:
    """Draw the true arena and limit the view to it (with a ``margin`` fraction around it)."""
    plot_arena(ax, arena)
    x0, x1, y0, y1 = arena.bounds
    dx, dy = margin * (x1 - x0), margin * (y1 - y0)
    ax.set_xlim(x0 - dx, x1 + dx)
    ax.set_ylim(y0 - dy, y1 + dy)


def figure_maps(rows: list[dict], folder: Path, method: str, max_levels: int = 3):
    """Fig. 5: the maps of the runs at the minimum, median and maximum Omega, a row per noise
    level (at most ``max_levels``, spread over those present), at the largest ``n_particles``,
    each drawn through its alignment ``H^X`` onto the ground truth."""
    from tslam import geometry
    from tslam.run import RunResult

    mine = [
        r
        for r in rows
        if r["method"] == method
        and r["estimate"] == "online"
        and r["status"] == "ok"
        and _finite(r["metrics"].get("omega"))
    ]
    mine = _largest(mine, "n_particles")
    levels = sorted({r["noise_level"] for r in mine})
    if len(levels) > max_levels:
        pick = np.linspace(0, len(levels) - 1, max_levels).round().astype(int)
        levels = [levels[i] for i in sorted(set(pick))]
    panels = []
    for level in levels:
        ranked = sorted(
            (r for r in mine if r["noise_level"] == level),
            key=lambda r: (r["metrics"]["omega"], r["run_id"]),
        )
        if ranked:
            panels.append(
                (
                    level,
                    [
                        ("min", ranked[0]),
                        ("median", ranked[(len(ranked) - 1) // 2]),
                        ("max", ranked[-1]),
                    ],
                )
            )
    if not panels or not (folder / panels[0][1][0][1]["folder"] / "map.npz").exists():
        return None
    fig, axes = _figure(len(panels), 3, size=(3.2, 3.2))
    arenas: dict[str, object] = {}
    image = None
    for i, (level, picks) in enumerate(panels):
        for j, (name, row) in enumerate(picks):
            ax = axes[i][j]
            result = RunResult.load(folder / row["folder"])
            if result.map is None:
                ax.set_axis_off()
                continue
            h = None
            if result.ground_truth is not None:
                h = geometry.align_2d(result.poses[:, :2], result.ground_truth[:, :2])
            image = plot_map(ax, result.map, alignment=h)
            if h is not None:
                if result.log not in arenas:
                    arenas[result.log] = _arena_of(result.log)
                if arenas[result.log] is not None:
                    _view_arena(ax, arenas[result.log])
            ax.set_title(
                f"$\\lambda$ = {level:g}, {name} $\\Omega$ = {row['metrics']['omega']:.3f}",
                fontsize=8,
            )
            ax.tick_params(labelsize=6)
    fig.suptitle(
        f"{method}: maps at min, median and max $\\Omega$ (online estimate), aligned onto the "
        "truth by $H^X$ (true arena dashed)",
        fontsize=10,
    )
    if image is not None:
        add_colour_bar(fig, image, list(axes.ravel()))
    return fig


def plot_folder(folder: str | Path, out: str | Path | None = None) -> list[Path]:
    """Draw every figure a sweep folder (``results.jsonl``) or a run folder (``result.json``)
    allows into ``out`` (default ``FOLDER/figures``); returns the paths written.

    Sweep: ``error_vs_<key>.png`` for each numeric grid key with two values or more (Fig. 4
    left), ``omega_last_hist.png`` (Fig. 4 right), and per method ``trajectories_<method>.png``
    (the median-Omega run at the highest noise level, Fig. 2 right) and ``maps_<method>.png``
    (Fig. 5) where its runs have maps. Run: ``trajectories.png``.
    """
    from tslam import sweep
    from tslam.report import tables
    from tslam.run import RunResult

    folder = Path(folder)
    out = folder / "figures" if out is None else Path(out)
    written: list[Path] = []
    if (folder / "result.json").exists() and not (folder / sweep.SPEC_FILE).exists():
        result = RunResult.load(folder)
        written.append(_save(figure_run(result, _arena_of(result.log)), out / "trajectories.png"))
        return written
    if not (folder / sweep.SPEC_FILE).exists():
        raise UsageError(f"{folder} is neither a sweep folder nor a run folder")
    spec = sweep.load_spec(folder)
    rows = tables.run_rows(folder)
    if not rows:
        raise UsageError(f"{folder}: the sweep has no finished runs yet")
    methods = [m for m in spec["methods"] if any(r["method"] == m for r in rows)]
    slug = {m: "".join(c if c.isalnum() or c in "-_" else "-" for c in m) for m in methods}
    for key, values in spec.get("grid", {}).items():
        key = sweep.ALIASES.get(key, key)
        if len(values) >= 2 and all(_finite(v) for v in values):
            fig = figure_error_curves(rows, methods, key)
            if fig is not None:
                written.append(_save(fig, out / f"error_vs_{key}.png"))
    fig = figure_omega_histograms(rows, methods)
    if fig is not None:
        written.append(_save(fig, out / "omega_last_hist.png"))
    arenas: dict[str, object] = {}
    for method in methods:
        mine = [
            r
            for r in rows
            if r["method"] == method and r["estimate"] == "online" and r["status"] == "ok"
        ]
        if not mine:
            continue
        top = max(r["noise_level"] for r in mine)
        pick = _median_run(_largest([r for r in mine if r["noise_level"] == top], "n_particles"))
        pick = pick or mine[0]
        result = RunResult.load(folder / pick["folder"])
        if result.log not in arenas:
            arenas[result.log] = _arena_of(result.log)
        written.append(
            _save(figure_run(result, arenas[result.log]), out / f"trajectories_{slug[method]}.png")
        )
        fig = figure_maps(rows, folder, method)
        if fig is not None:
            written.append(_save(fig, out / f"maps_{slug[method]}.png"))
    return written


def figure_pose_errors(t, ref, est, ape_errors, t_rpe, rpe_errors, relation="translation"):
    """``tslam metrics --plot``: the reference (black) and the aligned estimate coloured by its
    APE, with a colour bar; beside it the APE and the RPE (at each pair's end) against time."""
    fig, axes = _figure(1, 2, size=(5.6, 4.4))
    left, right = axes[0]
    unit = "m" if relation == "translation" else "rad"
    left.plot(ref[:, 0], ref[:, 1], "-", color="black", linewidth=0.8, label="reference")
    if ape_errors is not None:
        dots = left.scatter(
            est[:, 0], est[:, 1], c=ape_errors, s=2, cmap="viridis", label="estimate"
        )
        bar = fig.colorbar(dots, ax=left, shrink=0.8)
        bar.set_label(f"APE [{unit}]", fontsize=8)
        right.plot(t, ape_errors, "-", color="tab:red", linewidth=0.8, label="APE")
    if rpe_errors is not None:
        right.plot(
            t_rpe, rpe_errors, ".", color="tab:blue", markersize=2, label="RPE (at the pair's end)"
        )
    left.set_aspect("equal")
    left.set_xlabel("x [m]")
    left.set_ylabel("y [m]")
    left.set_title("the estimate aligned onto the reference", fontsize=9)
    left.legend(fontsize=7)
    right.set_xlabel("t [s]")
    right.set_ylabel(f"{relation} error [{unit}]")
    right.set_title(f"{relation} errors along the run", fontsize=9)
    right.legend(fontsize=7)
    return fig
