"""Particle filter accuracy over 10 seeds: the paper's three conditions (section III).

    .venv/bin/python benchmarks/bench_pf_accuracy.py                  # all three, seeds 0-9
    .venv/bin/python benchmarks/bench_pf_accuracy.py --only slam --seeds 0 1
    .venv/bin/python benchmarks/bench_pf_accuracy.py --log shrewbot-arena@7 --only slam --settings '{"free_weight": 1}'  # tuning

"Seeds" here are **filter seeds on the default log** (dataset ``shrewbot-arena``, 2857 whisks,
simulator seed 2013): the log is the same in every realisation, the filter's random numbers
differ (``tslam.run.run(..., seed=s)``). Conditions and pass criteria (the project's brief, after
the paper's section III):

- ``localisation``: the true map (feathered +-50 mm), lambda = 1, N_P = 100. Pass: no loss of
  track in any seed (the largest unaligned position error under 0.3 m) and median E < 40 mm
  (paper: 37 mm against 1260 mm at the input). Reported beside it, not part of the pass: the
  seeds with omega_n > 1 at the last whisk, which the paper's Discussion counts as "possible
  tracking failures" (a weaker test than never leaving 0.3 m).
- ``slam``: full tSLAM, lambda = 1, N_P = 468. Pass: Omega < 1 and zeta(1800 s) < 1 in at least
  9 of 10 seeds.
- ``mapping``: lambda = 0 (one particle: nothing random, one run): the final map's cells within
  20 mm of a true surface and within reach of the path are darker than p_prior on average and
  swept free interior cells lighter.

Localisation runs four times, slam twice. Localisation: with the defaults (the paper's
settings), with the settings ``SELECTED["localisation"]`` below (the paper's map, tempered),
with ``SELECTED["localisation_shaft"]`` (the shaft model), both chosen on two *other* simulated
logs (``shrewbot-arena@7`` and ``@8``, 2857 whisks each; see docs/particle_filter.md), never on
this log, with ``SELECTED["localisation_shaft_k5"]`` (the same with 5 proposal samples per
particle, compared on the tuning logs @7-@10) and with ``SELECTED["localisation_shaft_regularised"]``
(the same with a moment-keeping jitter after each resampling, chosen on the tuning logs @7-@16). SLAM: with the defaults (only the contacts score a particle) and with the free points
scored too (``FREE_SCORED``, the other reading of the paper). Every run reports the
online output (the highest-posterior particle at each whisk, the paper's) and the smoothed one
(the final best particle's own path); the pass criteria are applied to the online output.

Writes ``benchmarks/results/bench_pf_accuracy.json`` with every run's metrics.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
import warnings
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parents[1] / "benchmarks" / "results"
LOG = "shrewbot-arena"
#: The settings each condition adds to ``mode=localisation, n_particles=100`` (or to N_P for slam),
#: read from the shipped presets (``tslam list presets`` gives each one's provenance: where it was
#: chosen and what it measured): the paper's map tempered (chosen on two *other* simulated logs,
#: shrewbot-arena@7 and @8, never on this log), the shaft model (chosen on the same tuning logs),
#: the shaft model with 5 proposal samples per particle (compared on @7-@10), and with the
#: moment-keeping jitter after each resampling (chosen on @7-@16; worse on this log, so an option
#: measured beside the selection, not the selection).
CONDITION_PRESETS = {
    "localisation": "localisation-tempered",
    "localisation_shaft": "localisation-shaft",
    "localisation_shaft_k5": "localisation-shaft-k5",
    "localisation_shaft_regularised": "localisation-shaft-regularised",
}


def _preset_extra(name: str) -> dict:
    """A preset's pf settings less the mode and particle count the condition sets itself."""
    from tslam import presets

    settings = presets.load(name).settings_for("pf")
    return {k: v for k, v in settings.items() if k not in ("mode", "n_particles")}


SELECTED = {key: _preset_extra(name) for key, name in CONDITION_PRESETS.items()}
#: The other reading of the paper for SLAM: the free points score a particle too (the default
#: before; on the tuning logs it made full SLAM worse than its input on every run).
FREE_SCORED = _preset_extra("slam-free-scored")


def unaligned_error(res) -> np.ndarray:
    return np.hypot(*(res.poses[:, :2] - res.ground_truth[:, :2]).T)


def localisation(seeds, extra=None, log=LOG) -> dict:
    from tslam.run import run

    rows = []
    for s in seeds:
        settings = {"mode": "localisation", "n_particles": 100, **(extra or {})}
        res = run(log, "pf", settings, 1.0, seed=s)
        err = unaligned_error(res)
        rows.append({
            "seed": s, "E_m": res.metrics["E_m"], "E_in_m": res.metrics["E_in_m"],
            "omega": res.metrics["omega"], "zeta_1800s": res.metrics["zeta_1800s"],
            "omega_last": res.metrics["omega_last"], "E_m_smoothed": res.metrics_smoothed["E_m"],
            "max_unaligned_error_m": float(err.max()),
            "median_unaligned_error_m": float(np.median(err)),
            "ms_per_step_median": res.timing["ms_per_step_median"],
            # the filter's own uncertainty against its error (tslam.metrics.consistency)
            "nees_median": res.metrics["nees_median"],
            "nees_outside_999": res.metrics["nees_outside_999"],
        })  # fmt: skip
        print(f"  localisation seed {s}: E {rows[-1]['E_m'] * 1e3:.1f} mm "
              f"(input {rows[-1]['E_in_m'] * 1e3:.0f} mm), max error "
              f"{rows[-1]['max_unaligned_error_m'] * 1e3:.0f} mm, omega at the last whisk "
              f"{rows[-1]['omega_last']:.2f}, NEES median {rows[-1]['nees_median']:.1f}, "
              f"beyond its 99.9 % region at {rows[-1]['nees_outside_999'] * 100:.1f} % of the "
              "whisks", flush=True)  # fmt: skip
    e = np.array([r["E_m"] for r in rows])
    lost = [r["seed"] for r in rows if r["max_unaligned_error_m"] >= 0.3]
    return {
        "settings": extra or {},
        "rows": rows,
        "E_m_median": float(np.median(e)),
        "nees_outside_999_median": float(np.median([r["nees_outside_999"] for r in rows])),
        "E_m_max": float(e.max()),
        "E_in_m": rows[0]["E_in_m"],
        "seeds_lost_track": lost,
        # the paper's own reading (its Discussion): a possible tracking failure is omega_n > 1
        # at the last whisk; reported beside the stricter test above, which is the criterion
        "seeds_omega_last_above_1": [r["seed"] for r in rows if r["omega_last"] > 1],
        "pass": bool(not lost and np.median(e) < 0.040),
    }


def slam(seeds, n_particles, extra=None, log=LOG) -> dict:
    from tslam.run import run

    rows = []
    for s in seeds:
        res = run(log, "pf", {"n_particles": n_particles, **(extra or {})}, 1.0, seed=s)
        m, sm = res.metrics, res.metrics_smoothed
        rows.append({
            "seed": s, "omega": m["omega"], "zeta_1800s": m["zeta_1800s"], "E_m": m["E_m"],
            "E_in_m": m["E_in_m"], "omega_last": m["omega_last"],
            "omega_smoothed": sm["omega"], "zeta_1800s_smoothed": sm["zeta_1800s"],
            "ms_per_step_median": res.timing["ms_per_step_median"],
            "total_s": res.timing["total_s"],
            # unaligned (the filter starts at the true pose): its spread against its error
            "nees_median": m["nees_median"], "nees_outside_999": m["nees_outside_999"],
        })  # fmt: skip
        print(f"  slam seed {s}: Omega {m['omega']:.3f} zeta {m['zeta_1800s']:.3f} "
              f"E {m['E_m']:.3f} m (input {m['E_in_m']:.3f} m); smoothed Omega "
              f"{sm['omega']:.3f} zeta {sm['zeta_1800s']:.3f}; NEES median {m['nees_median']:.1f}, "
              f"beyond the 99.9 % region {m['nees_outside_999'] * 100:.1f} %", flush=True)  # fmt: skip
    om = np.array([r["omega"] for r in rows])
    ze = np.array([r["zeta_1800s"] for r in rows])
    both = int(np.sum((om < 1) & (ze < 1)))
    return {
        "settings": extra or {},
        "rows": rows,
        "n_particles": n_particles,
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
    }


def mapping() -> dict:
    from tslam import grid, sources
    from tslam.backends.particle_filter import ParticleFilter

    src = sources.open_source(LOG, 0.0)
    pf = ParticleFilter(src.context, np.random.default_rng(0), mode="mapping")
    for step in src.steps():
        pf.step(step)
    m, spec = pf.map(), pf.model.spec
    clearance = grid.rasterise_clearance(src.context.arena, spec)
    centres = spec.cell_centres().reshape(-1, 2)
    gt = src.ground_truth[::2, :2]
    dist = np.empty(len(centres))
    for chunk in np.array_split(np.arange(len(centres)), 64):
        dist[chunk] = np.min(np.linalg.norm(centres[chunk, None] - gt[None], axis=2), axis=1)
    dist = dist.reshape(spec.ny, spec.nx)
    reach = dist < 0.15
    surface = m.probability[reach & (np.abs(clearance) < 0.02)]
    free = m.probability[reach & (clearance > 0.06)]
    prior = pf.settings.p_prior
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
    print(f"  mapping: surface cells mean p {out['surface_mean_p']:.3f}, free cells "
          f"{out['free_mean_p']:.3f} (prior {prior})", flush=True)  # fmt: skip
    return out


def explore(args) -> int:
    """A tuning run: the chosen conditions with ``--settings`` on ``--log``; nothing written.
    The selections in ``SELECTED`` and the SLAM default were made with runs like
    ``--log shrewbot-arena@8 --only slam --seeds 0 1 2 3 4 5 --settings '{"free_weight": 0}'``."""
    warnings.filterwarnings("ignore", category=RuntimeWarning)
    logging.basicConfig(level=logging.ERROR)
    log = args.log or LOG
    extra = json.loads(args.settings or "{}")
    for which in args.only or ["localisation", "slam"]:
        if which == "localisation":
            r = localisation(args.seeds, extra, log)
            e_s = np.median([row["E_m_smoothed"] for row in r["rows"]])
            print(f"{log} localisation {extra}: E median {r['E_m_median'] * 1e3:.1f} mm "
                  f"(smoothed {e_s * 1e3:.1f} mm), over 0.3 m in {len(r['seeds_lost_track'])}"
                  f"/{len(r['rows'])}, omega_n > 1 at the last whisk in "
                  f"{len(r['seeds_omega_last_above_1'])}")  # fmt: skip
        elif which == "slam":
            r = slam(args.seeds, args.particles, extra, log)
            print(f"{log} slam N_P={args.particles} {extra}: Omega median "
                  f"{r['omega_median']:.2f} (smoothed {r['omega_smoothed_median']:.2f}), both "
                  f"< 1 in {r['n_both_below_1']}/{len(r['rows'])} (smoothed "
                  f"{r['n_both_below_1_smoothed']})")  # fmt: skip
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, nargs="*", default=list(range(10)))
    parser.add_argument("--only", choices=["localisation", "slam", "mapping"], nargs="*")
    parser.add_argument("--particles", type=int, default=468, help="N_P for slam")
    parser.add_argument(
        "--log",
        default=None,
        help="another log (e.g. the tuning logs shrewbot-arena@7, @8); with --settings, runs "
        "only the conditions named by --only, prints, and writes nothing",
    )
    parser.add_argument("--settings", default=None, help="pf settings as JSON (see --log)")
    args = parser.parse_args(argv)
    if args.log is not None or args.settings is not None:
        return explore(args)
    warnings.filterwarnings("ignore", category=RuntimeWarning)
    logging.basicConfig(level=logging.ERROR)
    which = args.only or ["mapping", "localisation", "slam"]
    out = {"log": LOG, "seeds": args.seeds, "seeds_are": "filter seeds on the default log"}
    seconds = {}  # per condition: a partial run (--only) replaces only its own
    for name in which:
        start = time.perf_counter()
        if name == "mapping":
            out["mapping"] = mapping()
        elif name == "localisation":
            print("localisation, default settings")
            out["localisation"] = localisation(args.seeds)
            print(f"localisation, selected settings {SELECTED['localisation']}")
            out["localisation_selected"] = localisation(args.seeds, SELECTED["localisation"])
            print(f"localisation, the shaft model {SELECTED['localisation_shaft']}")
            out["localisation_shaft"] = localisation(args.seeds, SELECTED["localisation_shaft"])
            print(f"localisation, the shaft model, 5 proposal samples "
                  f"{SELECTED['localisation_shaft_k5']}")  # fmt: skip
            out["localisation_shaft_k5"] = localisation(
                args.seeds, SELECTED["localisation_shaft_k5"]
            )
            print(f"localisation, the shaft model, regularised "
                  f"{SELECTED['localisation_shaft_regularised']}")  # fmt: skip
            out["localisation_shaft_regularised"] = localisation(
                args.seeds, SELECTED["localisation_shaft_regularised"]
            )
        else:
            print("slam, default settings (contacts score)")
            out["slam"] = slam(args.seeds, args.particles)
            print(f"slam, free points scored too {FREE_SCORED}")
            out["slam_free_scored"] = slam(args.seeds, args.particles, FREE_SCORED)
        seconds[name] = time.perf_counter() - start
    for k in [k for k in out if isinstance(out[k], dict) and "pass" in out[k]]:
        extra = ""
        if "E_m_median" in out[k]:
            extra = (
                f"median E {out[k]['E_m_median'] * 1e3:.0f} mm, lost {out[k]['seeds_lost_track']} "
                f"(omega_n > 1 at the last whisk: {out[k]['seeds_omega_last_above_1']})"
            )
        if "n_both_below_1" in out[k]:
            extra = (f"Omega median {out[k]['omega_median']:.2f}, both < 1 in "
                     f"{out[k]['n_both_below_1']}/{len(out[k]['rows'])}")  # fmt: skip
        print(f"{k}: {'PASS' if out[k]['pass'] else 'FAIL'} {extra}")
    path = RESULTS / "bench_pf_accuracy.json"
    previous = json.loads(path.read_text()) if path.exists() else {}
    previous.pop("slam_selected", None)  # a condition of an earlier version of this script
    old_seconds = previous.get("seconds")
    previous.update(out)  # a partial run (--only) keeps the other conditions' last results
    previous["seconds"] = {**(old_seconds if isinstance(old_seconds, dict) else {}), **seconds}
    from tslam.report import write_json

    write_json(path, previous)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
