"""The README's main job: every method on the default simulated log, one table, the figures.

:func:`main_job` is ``tslam demo``: a sweep (:mod:`tslam.sweep`) of dead reckoning, the particle
filter (``pf``) and the pose graph (``graph``) on ``shrewbot-arena`` at two noise levels with a
few realisations, then the Markdown table (:func:`tslam.report.tables.sweep_table`) and the
figures (:func:`tslam.report.figures.plot_folder`). A method whose back-end cannot be imported is
not left out: its runs fail like any other failing run, and the store and the table's ``failed``
column record them with the error. The sweep is resumable: run it again and the finished runs
are kept, while the failed ones are tried again.
"""

from __future__ import annotations

import logging
from pathlib import Path

log = logging.getLogger(__name__)

METHODS = ("dead-reckoning", "pf", "graph")
LOG = "shrewbot-arena"
NOISE_LEVELS = (0.5, 1.0)
REALISATIONS = 2
SEED = 2013
#: The metrics of the printed table (``table.md`` has them all).
BRIEF_METRICS = ("omega", "zeta_1800s", "E_m", "relations_trans_abs_mean_m")


def main_job(
    out: str | Path,
    n_whisks: int | None = None,
    log_name: str = LOG,
    methods=METHODS,
    noise_levels=NOISE_LEVELS,
    realisations: int = REALISATIONS,
    seed: int = SEED,
    n_workers: int | None = None,
    client=None,
    progress: bool = True,
) -> str:
    """Run the main job into ``out``; returns the report (the table and the files written).

    ``out/sweep`` (or ``out/sweep-first<N>`` with ``n_whisks``) is the sweep folder,
    ``out/table.md`` the table, ``out/figures/`` the figures. ``n_whisks`` keeps the first
    whisks of the log only (a quicker look).
    """
    from tslam import sweep
    from tslam.report import figures, tables

    out = Path(out)
    methods = list(methods)
    folder = out / ("sweep" if n_whisks is None else f"sweep-first{n_whisks}")
    spec = sweep.SweepSpec(
        logs=[str(log_name)],
        methods=methods,
        grid={"noise_level": list(noise_levels)},
        realisations=realisations,
        seed=seed,
        max_steps=n_whisks,
        out=str(folder),
    )
    outcome = sweep.run_sweep(
        spec,
        n_workers=n_workers,
        client=client,
        progress=progress,
        retry_failed=True,
        unavailable="record",
        stale="redo",  # the main job shows what this code does
    )
    log.info("%s", outcome)
    (out / "table.md").write_text(tables.sweep_table(folder, fmt="md") + "\n")
    brief = tables.sweep_table(folder, fmt="md", metrics=BRIEF_METRICS)
    paths = figures.plot_folder(folder, out=out / "figures")
    head = (
        f"{', '.join(methods)} on {log_name}"
        + (f" (first {n_whisks} whisks)" if n_whisks else "")
        + f", noise levels {', '.join(f'{x:g}' for x in noise_levels)}, "
        + f"{realisations} realisations"
    )
    lines = [head, "", brief, "", *failures(folder), str(outcome)]
    lines += [f"wrote {out / 'table.md'} (all metrics)"] + [f"wrote {p}" for p in paths]
    return "\n".join(lines)


def failures(folder) -> list[str]:
    """One line per method with failed runs: how many, and the first error."""
    from tslam import sweep

    failed: dict[str, list[str]] = {}
    total: dict[str, int] = {}
    for record in sweep.read_store(folder):
        total[record["method"]] = total.get(record["method"], 0) + 1
        if record["status"] != "ok":
            failed.setdefault(record["method"], []).append(record.get("error") or "?")
    return [
        f"{method}: {len(errors)} of {total[method]} runs failed: {errors[0]}"
        for method, errors in failed.items()
    ]
