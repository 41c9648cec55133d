"""The robot's odometry against the paper's figures, for both noise models.

    .venv/bin/python benchmarks/bench_calibration.py             # writes results/bench_calibration.{json,md}
    .venv/bin/python benchmarks/bench_calibration.py --seeds 3   # a quick look

Logs: the default recipe (``shrewbot-arena``, the shrewbot array, tactile attention, 2857
whisks) with simulator seed 2013 and seeds 5, 6, ... (``--seeds`` of them). Seeds 2013 and 0-4
are the trajectories the motion model's alphas were calibrated on (docs/simulator.md); 5 on are
held out. Each trajectory is simulated once with the per-whisk model; its motion-model odometry
is drawn from the same odometry stream the simulator would use, so it equals
``simulate(..., odometry_model="motion")`` (checked on the first seed).

Per log and model: the paper's ``E^IN*`` (mean position error of the dead-reckoned input after
the rigid alignment to the truth) at ``lambda = 1`` and ``lambda = 0.1``, and the regression fit
of section II-E (gains, relative sigmas on x forward, y left, theta).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from tslam import geometry, odometry
from tslam.robot import simulator

RESULTS = Path(__file__).resolve().parent / "results"
CALIBRATION_SEEDS = (2013, 0, 1, 2, 3, 4)


def input_error(pose_gt, odom_raw, noise_level: float) -> float:
    """The paper's ``E^IN*``: mean aligned error of the dead-reckoned input at ``noise_level``."""
    gt = odometry.increments(pose_gt)
    fit = odometry.fit_odometry_model(odom_raw, gt)
    dead = odometry.dead_reckoning(
        pose_gt[0], odometry.mix_input(fit.corrected(odom_raw), gt, noise_level)
    )
    aligned = geometry.apply_alignment(geometry.align_2d(dead[:, :2], pose_gt[:, :2]), dead)
    return float(np.mean(np.hypot(*(aligned[:, :2] - pose_gt[:, :2]).T)))


def motion_odometry_of(log, seed: int) -> np.ndarray:
    """The odometry ``simulate(..., odometry_model="motion")`` would log for this trajectory."""
    rng_odometry = np.random.default_rng(seed).spawn(5)[2]
    gt = odometry.increments(log.pose_gt)
    return simulator.motion_odometry(
        gt, simulator.ODOMETRY_GAIN, simulator.SHREWBOT_ALPHA, rng_odometry
    )["odom_raw"]


def row(seed: int, model: str, log, odom_raw) -> dict:
    fit = odometry.fit_odometry_model(odom_raw, odometry.increments(log.pose_gt))
    return {
        "seed": seed,
        "model": model,
        "held_out": seed not in CALIBRATION_SEEDS,
        "E_in_lambda1_m": input_error(log.pose_gt, odom_raw, 1.0),
        "E_in_lambda0.1_m": input_error(log.pose_gt, odom_raw, 0.1),
        "gain": fit.gain.tolist(),
        "relative_sigma": fit.relative_sigma.tolist(),
        "duration_min": float(log.t[-1] / 60),
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10, help="held-out seeds beside 2013")
    args = parser.parse_args(argv)
    seeds = [2013, *range(5, 5 + args.seeds)]
    rows = []
    for i, seed in enumerate(seeds):
        log = simulator.simulate(seed=seed)
        motion = motion_odometry_of(log, seed)
        if i == 0:
            check = simulator.simulate(seed=seed, n_whisks=200, odometry_model="motion")
            short = simulator.simulate(seed=seed, n_whisks=200)
            assert np.array_equal(check.odom_raw, motion_odometry_of(short, seed))
        rows.append(row(seed, "per-whisk", log, log.odom_raw))
        rows.append(row(seed, "motion", log, motion))
    summary = {}
    for model in ("per-whisk", "motion"):
        held = [r for r in rows if r["model"] == model and r["held_out"]]
        summary[model] = {
            key: [
                float(np.median([r[key] for r in held])),
                float(np.min([r[key] for r in held])),
                float(np.max([r[key] for r in held])),
            ]
            for key in ("E_in_lambda1_m", "E_in_lambda0.1_m")
        }
        summary[model]["relative_sigma_median"] = np.median(
            [r["relative_sigma"] for r in held], 0
        ).tolist()
        summary[model]["seed_2013"] = next(
            r for r in rows if r["model"] == model and r["seed"] == 2013
        )
    RESULTS.mkdir(exist_ok=True)
    out = {
        "alpha": list(simulator.SHREWBOT_ALPHA),
        "seeds": seeds,
        "rows": rows,
        "summary": summary,
    }
    (RESULTS / "bench_calibration.json").write_text(json.dumps(out, indent=1) + "\n")
    lines = [
        "| model | E_in, lambda = 1 (m): seed 2013; held-out median [min, max] | E_in, lambda = 0.1 (m) | relative sigma x, y, theta (held-out median) |",
        "|---|---|---|---|",
    ]
    for model, s in summary.items():
        a, b = s["E_in_lambda1_m"], s["E_in_lambda0.1_m"]
        r0 = s["seed_2013"]
        lines.append(
            f"| {model} | {r0['E_in_lambda1_m']:.3f}; {a[0]:.3f} [{a[1]:.3f}, {a[2]:.3f}] | "
            f"{r0['E_in_lambda0.1_m']:.3f}; {b[0]:.3f} [{b[1]:.3f}, {b[2]:.3f}] | "
            + ", ".join(f"{v:.3f}" for v in s["relative_sigma_median"])
            + " |"
        )
    (RESULTS / "bench_calibration.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
