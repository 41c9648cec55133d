"""Where localisation goes wrong: the error along the default log, by what the head touches.

    .venv/bin/python benchmarks/plot_localisation_error.py            # ~2 min
    .venv/bin/python benchmarks/plot_localisation_error.py --seed 2

Runs the ``pf`` back-end in localisation mode (lambda = 1) on the default log three times: with
the tempered settings at the brief's N_P = 100 (preset ``localisation-tempered``), and with the
shaft model and the weighted-mean output (preset ``localisation-shaft``) at N_P = 100 and 1000
(docs/experiments.md, 2026-12-13, "Session 6" and "Session 7"). Each whisk is
labelled by what its contacts touch (placed by ground truth; each contact goes to the nearest
surface, and the whisk to the majority): the circular wall, a polygon (the boxes, the
triangle), a cylinder, or nothing. The figure is the unaligned position error of each run
against the whisk, on bands coloured by that label, with the 0.3 m line of the brief's
loss-of-track test; the JSON has the median error by label and the whisks over 0.3 m.
A second figure, ``docs/img/pf_consistency.png``, shows for the two shaft-model runs the error
beside the filter's own 3-sigma bound (the largest axis of its position covariance,
``tslam.metrics.consistency``'s input), and where the truth lies outside its 99.9 % region.
Writes ``docs/img/pf_localisation_error.png``, ``docs/img/pf_consistency.png`` and
``benchmarks/results/plot_localisation_error.json``.
"""

from __future__ import annotations

import argparse
import logging
import sys
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FIGURE = ROOT / "docs" / "img" / "pf_localisation_error.png"
FIGURE_NEES = ROOT / "docs" / "img" / "pf_consistency.png"
OUT = ROOT / "benchmarks" / "results" / "plot_localisation_error.json"
LOG = "shrewbot-arena"
LABELS = ("nothing", "wall", "polygon", "cylinder")
COLOURS = {"nothing": "#ffffff", "wall": "#e0e0e0", "polygon": "#b9d7ea", "cylinder": "#f4c7a1"}


def touch_labels(steps, truth, arena) -> np.ndarray:
    """Per whisk, the index into ``LABELS`` of what most of its contacts lie nearest to."""
    from tslam import geometry

    parts = [arena.part(which) for which in ("wall", "polygons", "circles")]
    out = np.zeros(len(steps), dtype=int)
    for i, st in enumerate(steps):
        if len(st.contacts):
            world = geometry.transform_points(truth[i], st.contacts)
            d = np.stack([np.abs(p.clearance(world)) for p in parts])  # (3, K)
            out[i] = 1 + int(np.argmax(np.bincount(np.argmin(d, axis=0), minlength=3)))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seed", type=int, default=2, help="filter seed")
    a = p.parse_args(argv)
    warnings.filterwarnings("ignore", category=RuntimeWarning)
    logging.basicConfig(level=logging.ERROR)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tslam import metrics, sources
    from tslam.report import write_json
    from tslam.run import run

    src = sources.open_source(LOG, 1.0)
    truth = src.ground_truth
    labels = touch_labels(list(src.steps()), truth, src.context.arena)
    runs = {  # name: (preset, n_particles)
        "selected, N_P = 100": ("localisation-tempered", 100),
        "shaft model, mean, N_P = 100": ("localisation-shaft", 100),
        "shaft model, mean, N_P = 1000": ("localisation-shaft", 1000),
    }
    result = {"log": LOG, "seed": a.seed, "labels": {}, "runs": {}}
    for lab_i, lab in enumerate(LABELS):
        result["labels"][lab] = int(np.sum(labels == lab_i))
    errors, covs, nees_out = {}, {}, {}
    for name, (preset, n_particles) in runs.items():
        res = run(LOG, "pf", {"n_particles": n_particles}, 1.0, seed=a.seed, preset=preset)
        err = np.hypot(*(res.poses[:, :2] - truth[:, :2]).T)
        errors[name] = err
        covs[name] = res.covariances
        nees_out[name] = metrics.nees(res.poses, res.covariances, truth) > metrics.NEES_999
        over = np.flatnonzero(err > 0.3)
        result["runs"][name] = {
            "preset": preset,
            "n_particles": n_particles,
            "E_m": res.metrics["E_m"],
            "median_error_by_label_m": {
                lab: float(np.median(err[labels == i])) for i, lab in enumerate(LABELS)
            },
            "whisks_over_0.3_m": over.tolist(),
            "ms_per_step_median": res.timing["ms_per_step_median"],
            "nees_median": res.metrics["nees_median"],
            "nees_outside_999": res.metrics["nees_outside_999"],
        }
        by = ", ".join(
            f"{lab} {v * 1e3:.0f}"
            for lab, v in result["runs"][name]["median_error_by_label_m"].items()
        )
        print(f"{name}: E {res.metrics['E_m'] * 1e3:.1f} mm; median error by touch (mm): {by}; "
              f"over 0.3 m at {len(over)} whisks {over[:12].tolist()}")  # fmt: skip

    fig, ax = plt.subplots(figsize=(11, 4))
    n = np.arange(len(labels))
    starts = np.flatnonzero(np.r_[True, labels[1:] != labels[:-1]])
    ends = np.r_[starts[1:], len(labels)]
    for s0, s1 in zip(starts, ends, strict=True):
        ax.axvspan(s0 - 0.5, s1 - 0.5, color=COLOURS[LABELS[labels[s0]]], lw=0)
    for (name, err), colour in zip(
        errors.items(), ("tab:red", "tab:green", "tab:blue"), strict=True
    ):
        ax.plot(n, err, color=colour, lw=0.8, label=name)
    ax.axhline(0.3, color="k", ls="--", lw=0.8, label="0.3 m (loss-of-track test)")
    for lab in LABELS[1:]:
        ax.fill_between([], [], color=COLOURS[lab], label=f"touching: {lab}")
    ax.set_xlim(0, len(labels))
    ax.set_ylim(0, max(0.45, max(float(e.max()) for e in errors.values()) * 1.05))
    ax.set_xlabel("whisk")
    ax.set_ylabel("position error [m]")
    ax.set_title(
        f"pf localisation on {LOG}, lambda = 1, filter seed {a.seed}: error by what the head touches"
    )
    ax.legend(loc="upper left", fontsize=8, ncol=3, framealpha=0.9)
    fig.tight_layout()
    FIGURE.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIGURE, dpi=110)
    shaft = [name for name in runs if name.startswith("shaft")]
    fig, axes = plt.subplots(len(shaft), 1, figsize=(11, 2.6 * len(shaft)), sharex=True)
    for ax, name in zip(np.atleast_1d(axes), shaft, strict=True):
        bound = 3.0 * np.sqrt(np.linalg.eigvalsh(covs[name][:, :2, :2])[:, 1])
        ax.fill_between(n, 0, bound, color="tab:green", alpha=0.25, lw=0,
                        label="filter's own 3-sigma (largest position axis)")  # fmt: skip
        ax.plot(n, errors[name], color="k", lw=0.8, label="position error")
        out = nees_out[name]
        ax.plot(n[out], np.full(out.sum(), -0.02), "|", color="tab:red", ms=5,
                label="truth outside its 99.9 % region (NEES, x, y, heading)")  # fmt: skip
        r = result["runs"][name]
        ax.set_title(f"{name}: E {r['E_m'] * 1e3:.1f} mm; truth outside its 99.9 % region at "
                     f"{r['nees_outside_999'] * 100:.1f} % of the whisks", fontsize=9)  # fmt: skip
        ax.set_ylim(-0.04, max(0.4, float(np.percentile(bound, 99)) * 1.1))
        ax.set_ylabel("m")
        ax.legend(loc="upper left", fontsize=7, ncol=3, framealpha=0.9)
    np.atleast_1d(axes)[-1].set_xlabel("whisk")
    np.atleast_1d(axes)[-1].set_xlim(0, len(labels))
    fig.tight_layout()
    fig.savefig(FIGURE_NEES, dpi=110)
    write_json(OUT, result)
    print(f"wrote {FIGURE}, {FIGURE_NEES} and {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
