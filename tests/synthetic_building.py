"""A synthetic building for the laser loop-closure tests: a square corridor loop, a laser
ray-cast in it, odometry that drifts, written as a CARMEN log.

The corridor's centre line is a square of ``side`` metres (40 m round by default); the corridor
is 2 m wide, and door recesses (0.9 m wide, 0.4 m deep) in its walls make places tell apart.
``look_alike`` replaces the recesses of the first corridor by a run of evenly spaced ones on
both walls: a stretch where every 1.8 m looks the same. :func:`irregular_building_log` is a
larger loop (30 m a side) with doors at random, 2-7 m apart: at a laser's 8 m the corridors
look nearly alike, and every match on the way back has a runner-up that nearly ties.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from tslam import odometry
from tslam.logs import relations
from tslam.robot.arena import Arena

#: door recesses: (corridor k, distance along it from its start corner, wall: +1 outer, -1 inner)
DOORS = [
    (0, 2.3, 1), (0, 6.9, -1), (1, 1.6, -1), (1, 4.2, 1), (1, 7.7, 1),
    (2, 3.1, 1), (2, 5.0, -1), (2, 8.4, 1), (3, 1.2, 1), (3, 4.8, -1), (3, 6.1, 1),
]  # fmt: skip
ALONG = np.array([[1, 0], [0, 1], [-1, 0], [0, -1]], float)
OUT = np.array([[0, -1], [1, 0], [0, 1], [-1, 0]], float)  # away from the loop's centre


def doors(side: float, look_alike: bool) -> list[tuple[int, float, int]]:
    if not look_alike:
        return list(DOORS)
    run = [(0, float(s), wall) for s in np.arange(1.4, side - 1.0, 1.8) for wall in (1, -1)]
    return [d for d in DOORS if d[0] != 0] + run


def _outline(half: float, side: float, notches, sign: int) -> list[list[float]]:
    """A square of half-size ``half`` walked counter-clockwise from (-half, -half), with a
    0.9 m x 0.4 m notch at each ``(k, s)`` of ``notches``, cut ``sign`` x outward."""
    c0 = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float) * half
    out = []
    for k in range(4):
        out.append(c0[k].tolist())
        for s in sorted(s for (kk, s) in notches if kk == k):
            a = c0[k] + ALONG[k] * s
            for u, d in ((-0.45, 0.0), (-0.45, 0.4), (0.45, 0.4), (0.45, 0.0)):
                out.append((a + ALONG[k] * u + OUT[k] * d * sign).tolist())
    return out


def building(side: float = 10.0, look_alike: bool = False, door_list=None) -> Arena:
    """The corridor loop as an arena: the outer wall (free inside) and the inner block;
    ``door_list`` replaces the recesses (``(corridor, distance along it, wall)``)."""
    h = side / 2
    ds = doors(side, look_alike) if door_list is None else door_list
    # distance s along corridor k from its corner corresponds, on a wall square of half-size
    # h +- 1, to s + 1 (outer: its corner is 1 m further back) or s - 1 (inner)
    outer = _outline(h + 1, side, [(k, s + 1.0) for k, s, w in ds if w == 1], +1)
    inner = _outline(h - 1, side, [(k, s - 1.0) for k, s, w in ds if w == -1], -1)
    return Arena.from_dict(
        {
            "name": "corridor-loop",
            "wall": {"type": "polygon", "vertices": outer},
            "obstacles": [{"type": "polygon", "vertices": inner}],
        }
    )


def loop_path(side: float, step_m: float, laps: float, corner_radius: float = 0.8) -> np.ndarray:
    """``(N, 3)`` poses every ``step_m`` along the corridor's centre line (counter-clockwise,
    corners rounded), starting 1 m into the first corridor, ``laps`` times round."""
    h, r = side / 2, corner_radius
    pts = []
    corner = np.array([[-h, -h], [h, -h], [h, h], [-h, h]], float)
    for k in range(4):
        p0 = corner[k] + ALONG[k] * r
        p1 = corner[(k + 1) % 4] - ALONG[k] * r
        for u in np.linspace(0, 1, 200, endpoint=False):
            pts.append(p0 + u * (p1 - p0))
        centre = corner[(k + 1) % 4] - ALONG[k] * r + ALONG[(k + 1) % 4] * r
        a0 = math.atan2(*(p1 - centre)[::-1])
        for u in np.linspace(0, math.pi / 2, 40, endpoint=False):
            pts.append(centre + r * np.array([math.cos(a0 + u), math.sin(a0 + u)]))
    pts = np.array(pts + [pts[0]])
    s = np.concatenate([[0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    q = (1.0 - r + np.arange(int(laps * s[-1] / step_m)) * step_m) % s[-1]
    x, y = np.interp(q, s, pts[:, 0]), np.interp(q, s, pts[:, 1])
    ahead = (q + 0.05) % s[-1]
    xa, ya = np.interp(ahead, s, pts[:, 0]), np.interp(ahead, s, pts[:, 1])
    return np.stack([x, y, np.arctan2(ya - y, xa - x)], -1)


def drifting_odometry(truth: np.ndarray, heading_per_m: float, scale: float, seed: int = 0):
    """Dead reckoning of ``truth``'s increments with a scale error, a heading bias per metre
    driven and a little noise: ``(N, 3)`` poses from the true first pose."""
    rng = np.random.default_rng(seed)
    inc = odometry.increments(truth)
    dist = np.hypot(inc[:, 0], inc[:, 1])
    noisy = inc * [1.0 + scale, 1.0 + scale, 1.0] + rng.normal(0, [0.002, 0.001, 0.002], inc.shape)
    noisy[:, 2] += heading_per_m * dist
    noisy[0] = 0.0
    return odometry.dead_reckoning(truth[0], noisy)


def write_carmen(
    folder: Path,
    arena: Arena,
    truth: np.ndarray,
    odom: np.ndarray,
    name: str = "building",
    n_beams: int = 181,
    max_range: float = 8.0,
    rate_hz: float = 10.0,
    seed: int = 0,
) -> tuple[Path, Path]:
    """``name.clf`` (ROBOTLASER1 and ODOM lines: 180 degrees, ``max_range`` no-returns, 1 cm of
    range noise, a laser at the robot's centre) and ``name.relations`` (from the truth) in
    ``folder``; the truth also goes to ``name_truth.npy``."""
    rng = np.random.default_rng(seed)
    t = np.round(1.0e6 + np.arange(len(truth)) / rate_hz, 6)
    angles = -math.pi / 2 + np.arange(n_beams) * (math.pi / (n_beams - 1))
    lines = [f"# synthesised by tests/synthetic_building.py ({name})"]
    for i in range(len(truth)):
        a = truth[i, 2] + angles
        p1 = truth[i, :2] + max_range * np.stack([np.cos(a), np.sin(a)], -1)
        hit = arena.first_hit(np.broadcast_to(truth[i, :2], p1.shape), p1)
        r = np.minimum(hit * max_range + rng.normal(0, 0.01, n_beams), max_range)
        r[~(hit < 1.0)] = max_range
        o = odom[i]
        head = f"ROBOTLASER1 0 {angles[0]:.6f} {math.pi:.6f} {math.pi / (n_beams - 1):.8f}"
        head += f" {max_range} 0.01 0 {n_beams} "
        pose = f"{o[0]:.6f} {o[1]:.6f} {o[2]:.6f}"
        tail = f" 0 {pose} {pose} 0.5 0.0 0.5 0.2 0.0 {t[i]:.6f} synth {t[i] - t[0]:.6f}"
        lines.append(f"ODOM {pose} 0.5 0 0 {t[i]:.6f} synth 0")
        lines.append(head + " ".join(f"{v:.4f}" for v in r) + tail)
    folder.mkdir(parents=True, exist_ok=True)
    log_path = folder / f"{name}.clf"
    log_path.write_text("\n".join(lines) + "\n")
    rel = relations.relations_from_ground_truth(t, truth, lags_s=(2.0,), distances_m=(1.0, 10.0))
    rel_path = relations.write_relations(folder / f"{name}.relations", rel)
    np.save(folder / f"{name}_truth.npy", truth)
    return log_path, rel_path


def corridor_log(folder: Path, look_alike: bool = False, side: float = 10.0):
    """The drifting corridor-loop log: 1.25 laps at 5 cm a scan; by the time the robot is
    back at its start the odometry is about 2 m and 15 degrees off."""
    truth = loop_path(side, 0.05, 1.25)
    odom = drifting_odometry(truth, heading_per_m=0.0088, scale=0.02)
    name = "look-alike" if look_alike else "building"
    return write_carmen(folder, building(side, look_alike), truth, odom, name=name)


def random_doors(side: float, seed: int) -> list[tuple[int, float, int]]:
    """Recesses 2-7 m apart at random along each corridor, on a random wall."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(4):
        s = 1.0
        while True:
            s += rng.uniform(2.0, 7.0)
            if s > side - 1.0:
                break
            out.append((k, float(s), int(rng.choice([1, -1]))))
    return out


def irregular_building_log(folder: Path, side: float = 30.0, seed: int = 2):
    """1.15 laps of a ``side`` m corridor loop with :func:`random_doors`, 10 cm a scan,
    odometry drifting by about 0.09 rad a lap (as :func:`corridor_log`'s per corridor metre
    scaled to the longer loop)."""
    truth = loop_path(side, 0.1, 1.15)
    odom = drifting_odometry(truth, heading_per_m=0.0088 * 40 / (4 * side), scale=0.02, seed=seed)
    arena = building(side, door_list=random_doors(side, seed))
    return write_carmen(folder, arena, truth, odom, name="irregular")
