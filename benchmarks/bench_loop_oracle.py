"""What limits the pose graph on touch: which loops it finds, or how well they are measured?

    .venv/bin/python benchmarks/bench_loop_oracle.py                   # 10 logs, ~4 min on 2 cores
    .venv/bin/python benchmarks/bench_loop_oracle.py --logs 3 --jobs 1  # a quick look

Per log (the logs of ``bench_graph.py``: simulator seeds 2013, 2014, ...; lambda = 1, default
settings) the ``graph`` back-end runs once; then its batch smoother is solved again
(``PoseGraph.smooth_with``) over the *same* added loops with parts of each loop's measurement
replaced by the ground truth, and the smoothed Omega of each variant is reported:

- ``measured``: the loops as added (the back-end's smoothed output);
- ``no_loops``: the odometry chain alone (dead reckoning, Omega 1);
- ``true``: every loop's relative pose ``z`` replaced by the true one, information unchanged;
- ``true_plus_noise``: the true ``z`` moved by a draw from the loop's own covariance (what
  loops whose stated covariance were honest would give; generator seeded per log);
- ``true_translation``, ``true_heading``: one part true, the other measured;
- ``along_removed``: the measured ``z`` with its error along the line from ``j`` to ``k``
  removed (the matcher's overlap bias, ``bench_match_bias.py``);
- ``along_dropped``: the measured ``z``, with the information along the line from ``j`` to ``k``
  removed (1 m^2 added to that variance): the loops constrain only the heading and the
  translation across that line;
- ``along_dropped_true_heading``: the same, with the true heading;
- ``along_dropped_true_heading_across``: the same, with the true heading and the true
  translation across the line (what the loops would give if what they measure besides the
  along-line part were exact);
- ``turn_dropped``: the measured ``z`` with the information along the turn about the wall's
  centre removed (the direction in which a circular wall cannot see a submap move: every loop's
  ridge; the centre is taken from the true arena, so this is an oracle too). Beside it, per log,
  ``turn_share``: the share of the added loops' squared error (heading scaled by the wall's
  radius) that lies along that turn;
- ``good_only``: only the loops whose measured translation is within 0.1 m of the truth;
- ``far_dropped``: only the loops less than ``far_gap`` (200) whisks apart;
- ``obstacle_far_true``: none of the back-end's loops, but one loop per keyframe whose submap
  touched an obstacle (two of its whisks with a contact more than 5 cm from the wall, by ground
  truth) to the nearest such keyframe at least ``far_gap`` whisks older within 0.15 m (true
  positions), with the true relative pose and sigmas 2 cm, 2 cm, 0.03 rad: what a front end
  that closed only far loops at obstacles, accurately, would give;
- ``obstacle_far_true_polygons``, ``obstacle_far_true_circles``: the same with only the
  keyframes whose obstacle contacts lie nearer a polygon (the boxes, the triangle) or nearer a
  circle (the cylinders, whose contacts cannot fix a turn about their centre);
- ``measured_plus_obstacle_far_true``: the back-end's loops and those together.

Also per log: the loops' error along ``j -> k`` and their measured-to-true distance ratio
(median), by gap. Writes ``benchmarks/results/bench_loop_oracle.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "bench_loop_oracle.json"
FIRST_SEED = 2013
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


def log_name(seed: int) -> str:
    return "shrewbot-arena" if seed == FIRST_SEED else f"shrewbot-arena@{seed}"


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


def one(seed: int) -> dict:
    from tslam import metrics, sources
    from tslam.backends.base import make_backend

    src = sources.open_source(log_name(seed), 1.0)
    rng = np.random.default_rng(np.random.SeedSequence(0))
    backend, _ = make_backend("graph", {}, src.context, rng)
    steps = list(src.steps())
    for step in steps:
        backend.step(step)
    smoothed = backend.smoothed()
    added = [lp for lp in backend.loops() if lp.status == "added"]
    truth = src.ground_truth

    def omega(poses):
        m = metrics.evaluate(src.t, poses, (src.t, truth), (src.t, src.input_poses))
        return float(m["omega"])

    from tslam.robot.arena import Circle

    wall = src.context.arena.wall
    wall = wall if isinstance(wall, Circle) else None  # a polygonal wall: no turn variant
    centre = None if wall is None else np.asarray(wall.center, float)
    lists = variants(added, truth, backend.s.far_gap, np.random.default_rng(seed), centre)
    s = backend.s
    obstacle = obstacle_loops(
        steps, truth, src.context.arena, s.keyframe_interval, s.submap_steps, s.far_gap
    )
    lists["obstacle_far_true"] = obstacle
    for kind in ("polygons", "circles"):
        lists[f"obstacle_far_true_{kind}"] = obstacle_loops(
            steps, truth, src.context.arena, s.keyframe_interval, s.submap_steps, s.far_gap, kind
        )
    lists["measured_plus_obstacle_far_true"] = added + obstacle
    row = {"log_seed": seed, "loops_added": len(added), "omega": {}, "loops_used": {}}
    for name in VARIANTS:
        poses = smoothed if name == "measured" else backend.smooth_with(lists[name])
        row["omega"][name] = omega(poses)
        row["loops_used"][name] = len(lists[name])
    row["loop_errors"] = loop_errors(added, truth)
    row["turn_share"] = (
        float("nan") if wall is None else turn_share(added, truth, centre, float(wall.radius))
    )
    return row


def main(argv=None) -> dict:
    from concurrent.futures import ProcessPoolExecutor

    from tqdm import tqdm

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--logs", type=int, default=10, help="simulated logs (seeds 2013, 2014, ...)")
    p.add_argument("--first-seed", type=int, default=FIRST_SEED)
    p.add_argument("--jobs", type=int, default=2, help="logs run in parallel processes")
    p.add_argument("--out", type=Path, default=OUT)
    a = p.parse_args(argv)
    seeds = list(range(a.first_seed, a.first_seed + a.logs))
    with ProcessPoolExecutor(max_workers=a.jobs) as pool:
        rows = list(tqdm(pool.map(one, seeds), total=len(seeds), desc="logs", unit="log"))
    summary = {
        name: {
            "median": float(np.median([r["omega"][name] for r in rows])),
            "max": float(np.max([r["omega"][name] for r in rows])),
        }
        for name in VARIANTS
    }
    print("smoothed Omega per log (" + " ".join(str(r["log_seed"]) for r in rows) + ")")
    for name in VARIANTS:
        per_log = " ".join(f"{r['omega'][name]:.2f}" for r in rows)
        print(f"  {name:26s} {per_log}   median {summary[name]['median']:.3f}"
              f"  max {summary[name]['max']:.2f}")  # fmt: skip
    shares = [r["turn_share"] for r in rows]
    print(f"share of the added loops' squared error along the turn about the wall's centre: "
          f"median {np.median(shares):.2f} ({min(shares):.2f} to {max(shares):.2f})")  # fmt: skip
    for gap in ("12-39", "40-199", "200+"):
        ratios = [r["loop_errors"][gap].get("ratio_median") for r in rows]
        ratios = [x for x in ratios if x is not None]
        n = sum(r["loop_errors"][gap]["n"] for r in rows)
        slopes = [r["loop_errors"][gap].get("along_slope") for r in rows]
        slopes = [x for x in slopes if x is not None]
        if ratios:
            print(f"loops {gap} whisks apart: {n} in all, distance ratio median over logs "
                  f"{np.median(ratios):.2f}, along error per metre of distance (median over "
                  f"logs) {np.median(slopes) if slopes else float('nan'):+.2f}")  # fmt: skip
    out = {"what": __doc__.split("\n")[0], "logs": rows, "summary": summary}
    from tslam.report import write_json

    write_json(a.out, out)
    print(f"wrote {a.out}")
    return out


if __name__ == "__main__":
    main()
