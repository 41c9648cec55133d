"""Result tables: one run's metrics, and sweep tables (Markdown, LaTeX, CSV).

A sweep table is made from a sweep folder's store (``results.jsonl``) alone. By default it is
"wide": one row per parameter point, one column per metric holding one statistic over the
realisations (the median unless asked otherwise; the header says which)::

    | log | method | estimate | <grid keys> | n | failed | omega (median) | E_m (median) | ... |

The "long" form (``form="long"``) has all four statistics, one row per parameter point and
metric::

    | log | method | estimate | <grid keys> | metric | n | failed | min | median | mean | max |

where a parameter point is a value of the grouping keys (default: log, method, estimate, the
noise level and the sweep's other grid keys), ``n`` counts the realisations with a value for the metric (NaN, e.g. zeta of a
run shorter than its interval, is left out), ``failed`` the point's failed runs, and the four
statistics are taken over realisations. ``estimate`` is ``online`` or ``smoothed`` (the methods
that smooth have both; like is compared with like, so it is always a grouping key). The timing
rows (``ms_per_step_median``: a run's median time per step, as ``tslam run`` reports it, for
the online estimate; ``smoothing_s`` for the smoothed one) are measurements, not results: leave them out (``timing=False``) to compare
two sweeps number for number. Rows are sorted (numbers as numbers, a missing value first), so
the same store gives the same table whatever order its runs finished in.
"""

from __future__ import annotations

import csv
import io
import logging
import math
import statistics
from pathlib import Path

_ROWS = [
    ("omega", "Omega (E / E_in)", "{:.3f}"),
    ("zeta_1800s", "zeta (T = 1800 s)", "{:.3f}"),
    ("E_m", "E (median abs. error) [m]", "{:.4f}"),
    ("E_in_m", "E_in (input's) [m]", "{:.4f}"),
    ("omega_last", "omega at the last step", "{:.3f}"),
    ("error_max_m", "largest unaligned error [m] (lost if > 0.3)", "{:.3f}"),
    ("nees_median", "NEES median (3 if consistent)", "{:.2f}"),
    ("nees_outside_999", "truth outside its own 99.9 % region", "{:.3f}"),
    ("relations_n", "relations used", "{:d}"),
    ("relations_trans_abs_mean_m", "relations: trans. abs. mean [m]", "{:.4f}"),
    ("relations_trans_abs_std_m", "relations: trans. abs. std [m]", "{:.4f}"),
    ("relations_rot_abs_mean_rad", "relations: rot. abs. mean [rad]", "{:.4f}"),
    ("relations_rot_abs_std_rad", "relations: rot. abs. std [rad]", "{:.4f}"),
]


def _fmt(value, pattern: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    try:
        return pattern.format(value)
    except (ValueError, TypeError):
        return str(value)


def metrics_table(result) -> str:
    """A Markdown table of one run's metrics (online, and smoothed where there is one)."""
    cols = ["online"] + (["smoothed"] if result.metrics_smoothed else [])
    lines = [
        f"{result.method} on {result.log} (noise level {result.noise_level:g}, seed {result.seed})",
        "",
        "| metric | " + " | ".join(cols) + " |",
        "|---|" + "---:|" * len(cols),
    ]
    for key, label, pattern in _ROWS:
        values = [result.metrics.get(key)]
        if result.metrics_smoothed:
            values.append(result.metrics_smoothed.get(key))
        if all(v is None for v in values):
            continue
        lines.append(f"| {label} | " + " | ".join(_fmt(v, pattern) for v in values) + " |")
    tm = result.timing
    lines.append(
        f"| time per step, median / p95 [ms] | {tm['ms_per_step_median']:.3f} / "
        f"{tm['ms_per_step_p95']:.3f} |" + " |" * (len(cols) - 1)
    )
    lines.append(f"| total time [s] | {tm['total_s']:.2f} |" + " |" * (len(cols) - 1))
    lines.append(f"| peak RSS [MiB] | {result.peak_rss_mb:.0f} |" + " |" * (len(cols) - 1))
    return "\n".join(lines)


#: The metrics of a sweep table, in their order (keys of ``RunResult.metrics``).
SWEEP_METRICS = (
    "omega",
    "zeta_1800s",
    "E_m",
    "E_in_m",
    "omega_last",
    "nees_median",
    "nees_outside_999",
    "relations_trans_abs_mean_m",
    "relations_rot_abs_mean_rad",
)
#: Timing rows: (name, estimate it belongs to, key of ``RunResult.timing``).
TIMING_ROWS = (
    ("ms_per_step_median", "online", "ms_per_step_median"),
    ("smoothing_s", "smoothed", "smoothing_s"),
)
STATS = ("min", "median", "mean", "max")
#: Grouping keys every run has (besides its settings and the grid keys).
BASE_KEYS = ("log", "method", "estimate", "noise_level", "realisation", "seed")


def run_rows(folder: str | Path) -> list[dict]:
    """One flat row per run and estimate from a sweep folder's store.

    Each row has ``run_id``, ``status``, ``folder``, the keys of :data:`BASE_KEYS`, the run's
    effective settings (requested ones for a failed run), ``metrics`` (a dict, empty for a
    failed run), ``timing`` and ``error``. Rows are sorted by ``(index, estimate)``.
    """
    from tslam import sweep
    from tslam.run import default_noise_level

    rows = []
    records = sweep.read_store(folder)
    codes: dict[str, set] = {}  # per method: one back-end's runs by one code, or mixed?
    for r in records:
        if r.get("status") == "ok":
            codes.setdefault(r.get("method"), set()).add(sweep.record_code(r))
    mixed = {m: len(c) for m, c in codes.items() if len(c) > 1}
    if mixed:
        logging.getLogger(__name__).warning(
            "%s: the runs of %s were made by %s versions of the code (tslam bench --stale "
            "redo makes them all with this one)",
            folder,
            ", ".join(sorted(map(str, mixed))),
            " / ".join(str(mixed[m]) for m in sorted(mixed, key=str)),
        )
    for rec in records:
        res = rec.get("result") or {}
        settings = dict(res.get("settings") or rec.get("settings") or {})
        noise = res.get("noise_level", rec.get("noise_level"))
        if noise is None:
            noise = default_noise_level(settings)
        base = {
            "run_id": rec["run_id"],
            "index": rec.get("index", 0),
            "status": rec.get("status"),
            "folder": rec.get("folder"),
            "log": rec.get("log"),
            "method": rec.get("method"),
            "noise_level": float(noise),
            "realisation": rec.get("realisation"),
            "seed": rec.get("seed"),
            "settings": settings,
            "timing": res.get("timing") or {},
            "error": rec.get("error"),
        }
        rows.append({**base, "estimate": "online", "metrics": res.get("metrics") or {}})
        if res.get("metrics_smoothed"):
            rows.append({**base, "estimate": "smoothed", "metrics": res["metrics_smoothed"]})
    rows.sort(key=lambda r: (r["index"], r["estimate"]))
    return rows


def row_value(row: dict, key: str):
    """A grouping key's value in a row: a base key, else a setting (None where absent)."""
    if key in BASE_KEYS:
        return row.get(key)
    return row["settings"].get(key)


def default_keys(folder: str | Path) -> list[str]:
    """``log, method, estimate, noise_level`` and the sweep's other grid keys (in the spec's
    order)."""
    from tslam import sweep

    grid = sweep.load_spec(folder).get("grid", {})
    keys = ["log", "method", "estimate", "noise_level"]
    for key in grid:
        key = sweep.ALIASES.get(key, key)
        if key not in keys:
            keys.append(key)
    return keys


def _sort_key(value):
    if value is None:
        return (0, 0.0, "")
    if isinstance(value, bool | int | float):
        return (1, float(value), "")
    return (2, 0.0, str(value))


def _finite_or_inf(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and not math.isnan(value)


def summarise(values: list[float]) -> dict:
    """``min``, ``median``, ``mean``, ``max`` of a non-empty list of numbers."""
    return {
        "min": min(values),
        "median": statistics.median(values),
        "mean": math.fsum(values) / len(values),
        "max": max(values),
    }


def sweep_summary(
    folder: str | Path,
    by: list[str] | None = None,
    metrics: list[str] | None = None,
    timing: bool = True,
) -> tuple[list, list]:
    """The sweep table as data: ``(keys, rows)``; each row a dict of the keys' values and
    ``metric``, ``n``, ``failed``, ``min``, ``median``, ``mean``, ``max``."""
    from tslam.errors import UsageError

    rows = run_rows(folder)
    keys = list(by) if by else default_keys(folder)
    if "estimate" not in keys:
        keys.append("estimate")
    known = set(BASE_KEYS) | {k for r in rows for k in r["settings"]} | set(default_keys(folder))
    unknown = [k for k in keys if k not in known]
    if unknown:
        raise UsageError(
            f"cannot group by {', '.join(map(repr, unknown))} (keys: {', '.join(sorted(known))})"
        )
    wanted = list(SWEEP_METRICS if metrics is None else metrics)
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault(tuple(row_value(row, k) for k in keys), []).append(row)
    out = []
    for point in sorted(groups, key=lambda p: tuple(_sort_key(v) for v in p)):
        members = groups[point]
        failed = sum(r["status"] != "ok" for r in members)
        ok = [r for r in members if r["status"] == "ok"]
        lines = [(m, [r["metrics"].get(m) for r in ok]) for m in wanted]
        if timing:
            lines += [
                (name, [r["timing"].get(src) for r in ok])
                for name, estimate, src in TIMING_ROWS
                if estimate == point[keys.index("estimate")]
            ]
        emitted = False
        for name, values in lines:
            values = [float(v) for v in values if _finite_or_inf(v)]
            if not values:
                continue
            out.append(
                {
                    **dict(zip(keys, point, strict=True)),
                    "metric": name,
                    "n": len(values),
                    "failed": failed,
                    **summarise(values),
                }
            )
            emitted = True
        if not emitted:
            out.append(
                {
                    **dict(zip(keys, point, strict=True)),
                    "metric": "-",
                    "n": 0,
                    "failed": failed,
                    **dict.fromkeys(STATS),
                }
            )
    return keys, out


def _cell(value, precise: bool = False) -> str:
    if value is None:
        return "" if precise else "-"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "" if precise else "-"
        return repr(value) if precise else f"{value:.4g}"
    return str(value)


_LATEX_ESCAPES = {
    "\\": r"\textbackslash{}",
    "_": r"\_",
    "%": r"\%",
    "&": r"\&",
    "#": r"\#",
    "$": r"\$",
    "{": r"\{",
    "}": r"\}",
}


def _latex(text: str) -> str:
    return "".join(_LATEX_ESCAPES.get(c, c) for c in text)


def format_table(
    columns: list[str], rows: list[list[str]], fmt: str, numeric: set[str] = frozenset()
) -> str:
    """Cells (already strings) as Markdown (``md``), LaTeX (``latex``, booktabs) or ``csv``."""
    if fmt == "md":
        align = ["---:" if c in numeric else "---" for c in columns]
        lines = ["| " + " | ".join(columns) + " |", "|" + "|".join(align) + "|"]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(lines)
    if fmt == "latex":
        spec = "".join("r" if c in numeric else "l" for c in columns)
        lines = [
            f"\\begin{{tabular}}{{{spec}}}",
            "\\toprule",
            " & ".join(_latex(c) for c in columns) + r" \\",
            "\\midrule",
        ]
        lines += [" & ".join(_latex(c) for c in r) + r" \\" for r in rows]
        lines += ["\\bottomrule", "\\end{tabular}"]
        return "\n".join(lines)
    if fmt == "csv":
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(columns)
        writer.writerows(rows)
        return buf.getvalue().rstrip("\n")
    from tslam.errors import UsageError

    raise UsageError(f"unknown table format {fmt!r} (md, latex, csv)")


FORMS = ("wide", "long")


def widen(keys: list[str], rows: list[dict], stat: str = "median") -> tuple[list[str], list[dict]]:
    """Long rows (:func:`sweep_summary`) as wide ones: one per parameter point, with ``n`` (the
    most realisations any metric has a value from), ``failed`` and ``"<metric> (<stat>)"``
    columns in the metrics' order; metrics without a value anywhere get no column."""
    from tslam.errors import UsageError

    if stat not in STATS:
        raise UsageError(f"unknown statistic {stat!r} (use one of {', '.join(STATS)})")
    metrics: list[str] = []
    points: dict[tuple, dict] = {}
    for r in rows:
        point = tuple(r[k] for k in keys)
        wide = points.setdefault(point, {**{k: r[k] for k in keys}, "n": 0, "failed": r["failed"]})
        if r["metric"] == "-":
            continue
        if r["metric"] not in metrics:
            metrics.append(r["metric"])
        wide["n"] = max(wide["n"], r["n"])
        wide[f"{r['metric']} ({stat})"] = r[stat]
    columns = [f"{m} ({stat})" for m in metrics]
    return columns, [
        {c: w.get(c) for c in [*keys, "n", "failed", *columns]} for w in points.values()
    ]


def sweep_table(
    folder: str | Path,
    fmt: str = "md",
    by: list[str] | None = None,
    metrics: list[str] | None = None,
    timing: bool = True,
    form: str = "wide",
    stat: str = "median",
) -> str:
    """The table of a sweep folder (see the module docstring). ``form``: ``wide`` (one row per
    parameter point, ``stat`` over realisations per metric column) or ``long`` (one row per
    point and metric, min/median/mean/max). ``fmt``: ``md``, ``latex`` or ``csv`` (full
    precision; the others show 4 significant digits). ``by``: grouping keys (default
    :func:`default_keys`). ``metrics``: which metrics (default :data:`SWEEP_METRICS`)."""
    from tslam.errors import UsageError

    if form not in FORMS:
        raise UsageError(f"unknown table form {form!r} (use one of {', '.join(FORMS)})")
    keys, rows = sweep_summary(folder, by=by, metrics=metrics, timing=timing)
    if form == "long":
        columns, numbers = keys + ["metric", "n", "failed", *STATS], {"n", "failed", *STATS}
    else:
        metric_columns, rows = widen(keys, rows, stat)
        columns, numbers = keys + ["n", "failed", *metric_columns], {"n", "failed", *metric_columns}
    precise = fmt == "csv"
    cells = [[_cell(r[c], precise) for c in columns] for r in rows]
    numeric = numbers | {
        k for k in keys if any(isinstance(r[k], int | float) and r[k] is not None for r in rows)
    }
    return format_table(columns, cells, fmt, numeric)
