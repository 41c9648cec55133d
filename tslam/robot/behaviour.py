"""Behaviours: what the head does after each whisk (docs/definitions.md section 3, the paper's section II-B).

A behaviour sees the whisk it just made (:class:`tslam.robot.physics.Whisk`, head frame) and the
head's pose, and asks for a head motion ``(dx, dy, dtheta)`` in the head frame. The simulator
then bounds it (:class:`MotionLimits`) and makes it safe (:func:`feasible_motion`): the head's
footprint never enters an obstacle along the whole swept path.

- :class:`TactileAttention` (``attention``, the default, after Mitchinson et al. 2012): at the
  end of each whisk every reported contact is a candidate with salience equal to its deflection
  (times log-normal salience noise); an exploration candidate, a random point ahead whose
  salience is drawn from an exponential distribution, stands for the noise on the rest of the
  saliency map. Inhibition of return damps candidates near recently attended points. The winner
  takes all: the head orients so that its nose (the fovea, the head-frame origin) goes to the
  winning point, stopping ``standoff_m`` short of a contact. This yields wall following,
  exploration and novelty seeking without any of them being programmed.
- :class:`WallFollowing` (``wall-following``): keep the nearest sensed surface on one side at
  ``follow_distance_m`` and move along it; when contact is lost, arc towards that side for a few
  whisks, then go straight until something is touched. The paper's discussion (section IV-B)
  expects this thigmotaxis to help mapping.

The behaviours hold their own state (the inhibition-of-return memory, the lost-contact count)
and draw their randomness from the generator they are given. They use the robot's own
observations (estimated contacts) and, for inhibition of return, the true head pose: the
short-term kinematics of the head are taken as exact, only the odometry is noisy.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from tslam import geometry
from tslam.errors import UsageError
from tslam.robot import physics
from tslam.robot.arena import Arena


@dataclass(frozen=True)
class MotionLimits:
    """Bounds on the head motion per whisk, like Shrewbot's neck and body together.

    The paper gives no figures; ours: at most ``max_translation_m = 0.15`` m and
    ``max_rotation_deg = 60`` degrees per whisk (a whisk lasts ~1.3 s: 0.12 m/s and 46 deg/s,
    unhurried for a Robotino base carrying a 3-DoF neck). A larger request is scaled down as a
    whole (translation and rotation by the same factor), so the head goes part of the way.
    """

    max_translation_m: float = 0.15
    max_rotation_deg: float = 60.0

    def bound(self, motion) -> np.ndarray:
        motion = np.asarray(motion, float)
        trans = np.hypot(motion[0], motion[1])
        rot = abs(motion[2])
        f = 1.0
        if trans > self.max_translation_m:
            f = min(f, self.max_translation_m / trans)
        if rot > np.radians(self.max_rotation_deg):
            f = min(f, np.radians(self.max_rotation_deg) / rot)
        return motion * f

    def to_dict(self) -> dict:
        return asdict(self)


def feasible_motion(
    arena: Arena,
    circles: np.ndarray,
    pose,
    desired,
    limits: MotionLimits,
    rng: np.random.Generator,
    min_move_m: float = 0.01,
    min_turn_rad: float = np.radians(3.0),
    stop_gap_m: float = 0.02,
) -> tuple[np.ndarray, str]:
    """A safe motion near ``desired`` (head frame, ``(3,)``) from ``pose``.

    The bounded ``desired`` motion if its whole swept path is free (``full``); else the part of
    it before the footprint would first come within 2 mm of solid space, stopping where it is
    still ``stop_gap_m`` clear (``part``), if that moves the head at least ``min_move_m`` or
    turns it ``min_turn_rad``; else its rotation alone, cut short the same way (``turn``); else
    a 3 cm step away from the nearest solid point, then a random turn of up to 30 deg
    (``back``); else staying still (``stay``). Every motion returned has a free swept path.
    Returns ``(motion, which)``.
    """
    pose = np.asarray(pose, float)
    m = limits.bound(desired)
    footprint_reach = float(np.max(np.hypot(circles[:, 0], circles[:, 1]) + circles[:, 2]))
    near = arena.near(pose[:2], limits.max_translation_m + footprint_reach + 0.01)

    def useful(motion):
        return np.hypot(motion[0], motion[1]) >= min_move_m or abs(motion[2]) >= min_turn_rad

    f = physics.path_free_fraction(near, circles, pose, m, stop_gap=stop_gap_m)
    if f >= 1.0:
        return m, "full"
    if useful(f * m):
        return f * m, "part"
    turn = np.array([0.0, 0.0, m[2]])
    f = physics.path_free_fraction(near, circles, pose, turn, stop_gap=stop_gap_m)
    if useful(f * turn):
        return f * turn, "turn"
    away = 0.03 * physics.escape_direction(near, circles, pose)
    for back in (np.array([away[0], away[1], rng.uniform(-0.5, 0.5)]), np.append(away, 0.0)):
        if physics.path_is_free(near, circles, pose, back):
            return back, "back"
    return np.zeros(3), "stay"


def orient_to(target, standoff: float) -> np.ndarray:
    """The motion (head frame) that points the nose at ``target`` ``(2,)`` (head frame) and
    brings it to ``standoff`` metres short of it (backwards if it is nearer than that)."""
    target = np.asarray(target, float)
    dist = np.hypot(target[0], target[1])
    heading = np.arctan2(target[1], target[0]) if dist > 1e-9 else 0.0
    reach = dist - standoff  # negative: back off along the bearing
    return np.array([reach * np.cos(heading), reach * np.sin(heading), heading])


class TactileAttention:
    """Winner-takes-all tactile attention with inhibition of return (see the module docstring).

    Settings (metres, radians unless named otherwise; defaults are ours):
    ``standoff_m = 0.08``: the nose stops this short of an attended contact's estimate (the
    whisker tip, which lies on or beyond the surface).
    ``salience_noise = 0.3``: log-normal noise (sigma of the log) on each contact's salience.
    ``explore_salience = 0.02``: mean salience (radians of deflection, exponential) of the
    exploration candidate; a contact deflects 0.05 to 0.26 rad, so exploration mostly wins when
    nothing, or only faint and inhibited contacts, are sensed.
    ``explore_bearing_deg = 60``: standard deviation of the exploration candidate's bearing.
    ``explore_distance_m = (0.10, 0.25)``: its distance range from the nose.
    ``ior_radius_m = 0.12``, ``ior_strength = 0.9``, ``ior_decay = 0.85``: an attended point
    damps the salience of candidates near it by ``1 - s exp(-d^2 / (2 r^2))``, ``s`` starting at
    ``ior_strength`` and multiplied by ``ior_decay`` each whisk (forgotten below 0.05).
    ``habituation_radius_m = 0.25``, ``habituation_scale = 8``, ``habituation_decay = 0.995``:
    a slower, broader memory of attended places (novelty seeking): a contact's salience is
    divided by ``1 + v / scale``, ``v`` the sum of ``exp(-d^2 / (2 r^2))`` over attended points,
    each weighted ``decay^age`` (a half-life of ~140 whisks). Where the robot has dwelt long,
    contacts lose to exploration and it leaves for somewhere new.
    """

    def __init__(
        self,
        rng: np.random.Generator,
        standoff_m: float = 0.08,
        salience_noise: float = 0.3,
        explore_salience: float = 0.02,
        explore_bearing_deg: float = 60.0,
        explore_distance_m: tuple[float, float] = (0.10, 0.25),
        ior_radius_m: float = 0.12,
        ior_strength: float = 0.9,
        ior_decay: float = 0.85,
        habituation_radius_m: float = 0.25,
        habituation_scale: float = 8.0,
        habituation_decay: float = 0.995,
    ):
        self.rng = rng
        self.settings = dict(
            standoff_m=standoff_m,
            salience_noise=salience_noise,
            explore_salience=explore_salience,
            explore_bearing_deg=explore_bearing_deg,
            explore_distance_m=list(explore_distance_m),
            ior_radius_m=ior_radius_m,
            ior_strength=ior_strength,
            ior_decay=ior_decay,
            habituation_radius_m=habituation_radius_m,
            habituation_scale=habituation_scale,
            habituation_decay=habituation_decay,
        )
        self._hab_points = np.zeros((0, 2))
        self._hab_strength = np.zeros(0)
        self._ior_points = np.zeros((0, 2))
        self._ior_strength = np.zeros(0)
        self.last_target_kind = "none"

    def choose(self, pose, whisk: physics.Whisk) -> np.ndarray:
        """The desired head motion ``(3,)`` (head frame) after ``whisk``, made at ``pose``."""
        s = self.settings
        rng = self.rng
        pts = whisk.contact_est[whisk.contact]
        salience = whisk.deflection[whisk.contact] * np.exp(
            s["salience_noise"] * rng.normal(size=len(pts))
        )
        bearing = rng.normal(0.0, np.radians(s["explore_bearing_deg"]))
        dist = rng.uniform(*s["explore_distance_m"])
        explore = np.array([dist * np.cos(bearing), dist * np.sin(bearing)])
        explore_salience = s["explore_salience"] * rng.exponential()
        cand = np.vstack([pts, explore[None, :]])
        sal = np.append(salience, explore_salience)
        world = geometry.transform_points(pose, cand)
        if len(self._ior_points):
            d2 = np.sum((world[:, None, :] - self._ior_points[None]) ** 2, -1)
            damp = 1.0 - self._ior_strength * np.exp(-d2 / (2 * s["ior_radius_m"] ** 2))
            sal = sal * np.prod(damp, axis=1)
        if len(self._hab_points):
            d2 = np.sum((world[:-1, None, :] - self._hab_points[None]) ** 2, -1)
            visits = np.exp(-d2 / (2 * s["habituation_radius_m"] ** 2)) @ self._hab_strength
            sal[:-1] = sal[:-1] / (1.0 + visits / s["habituation_scale"])
        win = int(np.argmax(sal))
        is_contact = win < len(pts)
        self.last_target_kind = "contact" if is_contact else "explore"
        self._ior_strength = self._ior_strength * s["ior_decay"]
        keep = self._ior_strength >= 0.05
        self._ior_points = np.vstack([self._ior_points[keep], world[win][None]])
        self._ior_strength = np.append(self._ior_strength[keep], s["ior_strength"])
        self._hab_strength = self._hab_strength * s["habituation_decay"]
        keep = self._hab_strength >= 0.05
        self._hab_points = np.vstack([self._hab_points[keep], world[win][None]])
        self._hab_strength = np.append(self._hab_strength[keep], 1.0)
        return orient_to(cand[win], s["standoff_m"] if is_contact else 0.0)


class WallFollowing:
    """Follow the nearest sensed surface, keeping it on ``side`` (see the module docstring).

    Settings (defaults are ours): ``side = "left"`` (or ``"right"``); ``follow_distance_m =
    0.07`` from the surface to the nose; ``step_m = 0.10`` along it per whisk; ``search_turn_deg
    = 30`` and ``search_whisks = 4``: after losing contact, arc towards the side this much per
    whisk for this many whisks, then go straight ahead ``step_m`` per whisk;
    ``heading_noise_deg = 5``: exploration noise on the heading.
    """

    def __init__(
        self,
        rng: np.random.Generator,
        side: str = "left",
        follow_distance_m: float = 0.07,
        step_m: float = 0.10,
        search_turn_deg: float = 30.0,
        search_whisks: int = 4,
        heading_noise_deg: float = 5.0,
    ):
        if side not in ("left", "right"):
            raise UsageError(f"wall-following side must be 'left' or 'right', got {side!r}")
        self.rng = rng
        self.settings = dict(
            side=side,
            follow_distance_m=follow_distance_m,
            step_m=step_m,
            search_turn_deg=search_turn_deg,
            search_whisks=search_whisks,
            heading_noise_deg=heading_noise_deg,
        )
        self._since_contact = 10**9
        self.last_target_kind = "none"

    def choose(self, pose, whisk: physics.Whisk) -> np.ndarray:
        s = self.settings
        sign = 1.0 if s["side"] == "left" else -1.0
        noise = self.rng.normal(0.0, np.radians(s["heading_noise_deg"]))
        pts = whisk.contact_est[whisk.contact]
        if len(pts):
            self._since_contact = 0
            self.last_target_kind = "contact"
            c = pts[np.argmin(np.hypot(pts[:, 0], pts[:, 1]))]
            normal = -c / max(np.hypot(*c), 1e-9)
            tangent = sign * np.array([-normal[1], normal[0]])
            goal = c + normal * s["follow_distance_m"] + tangent * s["step_m"]
            heading = np.arctan2(tangent[1], tangent[0]) + noise
            return np.array([goal[0], goal[1], geometry.wrap_angle(heading)])
        self._since_contact += 1
        if self._since_contact <= s["search_whisks"]:
            self.last_target_kind = "search"
            turn = sign * np.radians(s["search_turn_deg"]) + noise
            return np.array([0.6 * s["step_m"], 0.0, turn])
        self.last_target_kind = "explore"
        return np.array([s["step_m"], 0.0, noise])


class FrontierExploration:
    """Frontier seeking on top of tactile attention, for worlds larger than the whiskers' reach.

    The robot keeps a coarse grid of what its whiskers have told it, in the world frame
    (``cell_m = 0.1``): a cell is *free* when a swept tip (or the nose) passed through it without
    contact, *touched* when a reported contact fell in it. A *frontier* is a free cell beside a
    cell never sensed. After each whisk:

    1. with a goal frontier, step along the shortest 4-connected path to it through free cells
       (a breadth-first search), aiming ``lookahead_cells`` along the path (the simulator bounds
       the motion and keeps the head clear of what it has not sensed);
    2. with none, or once the goal is sensed or ``patience`` whisks pass without reaching it (it
       is then given up), choose the frontier nearest along such paths;
    3. with no reachable frontier left, tactile attention decides (:class:`TactileAttention`,
       whose settings ``attention`` passes on).

    While under way, a contact straight ahead (within ``bump_m`` of the nose, within 30 deg of
    the heading) hands the whisk to attention, so the head still orients to what it touches and
    the touched cells reroute the next plan. A head that has not moved for two whisks in a row is
    wedged: it backs 5 cm straight out, or turns at random by up to 60 deg, in turn, until it
    moves (and a goal it was blocked on is given up). Like inhibition of return, the grid uses the true
    pose: the head's short-term kinematics are taken as exact; only the odometry is noisy.
    """

    def __init__(
        self,
        rng: np.random.Generator,
        cell_m: float = 0.1,
        lookahead_cells: int = 2,
        patience: int = 25,
        bump_m: float = 0.06,
        attention: dict | None = None,
    ):
        self.rng = rng
        self.attention = TactileAttention(rng, **(attention or {}))
        self.settings = dict(
            cell_m=cell_m,
            lookahead_cells=lookahead_cells,
            patience=patience,
            bump_m=bump_m,
            attention=self.attention.settings,
        )
        self._state: dict[tuple[int, int], int] = {}  # cell -> FREE or TOUCHED
        self._given_up: set[tuple[int, int]] = set()
        # A search that found no frontier stays true until the cells or the given-up set change:
        # (version, cells searched, its start, whether the start was a frontier). Without it a
        # fully explored building costs a search of every cell at every whisk.
        self._version = 0
        self._exhausted: tuple | None = None
        self._goal: tuple[int, int] | None = None
        self._goal_age = 0
        self._last_pose = None
        self._blocked = 0  # whisks in a row without moving
        self.last_target_kind = "none"

    _FREE, _TOUCHED = 1, 2
    _STEPS = ((1, 0), (-1, 0), (0, 1), (0, -1))

    def _cell(self, xy) -> tuple[int, int]:
        return (
            int(np.floor(xy[0] / self.settings["cell_m"])),
            int(np.floor(xy[1] / self.settings["cell_m"])),
        )

    def _sense(self, pose, whisk: physics.Whisk) -> None:
        tips = whisk.sweep_tips.copy()
        tips[whisk.contact, -1] = np.nan  # the last tip of a contact is the contact itself
        free = geometry.transform_points(pose, tips.reshape(-1, 2))
        known = len(self._state)
        for xy in [pose[:2], *free[np.isfinite(free[:, 0])]]:
            self._state.setdefault(self._cell(xy), self._FREE)
        changed = len(self._state) != known
        for xy in geometry.transform_points(pose, whisk.contact_est[whisk.contact]):
            cell = self._cell(xy)
            changed |= self._state.get(cell) != self._TOUCHED
            self._state[cell] = self._TOUCHED
        self._version += changed

    def _passable(self, cell) -> bool:
        return self._state.get(cell) == self._FREE

    def _is_frontier(self, cell) -> bool:
        x, y = cell
        return cell not in self._given_up and any(
            (x + dx, y + dy) not in self._state for dx, dy in self._STEPS
        )

    def _plan(self, start) -> list[tuple[int, int]]:
        """The path (cells, start excluded) to ``self._goal``, or to the nearest frontier when
        there is no goal (which it then becomes); empty when none is reachable."""
        from collections import deque

        if self._goal is None and self._exhausted is not None:
            version, searched, old_start, start_was_frontier = self._exhausted
            if version == self._version and start in searched:
                if start == old_start or not start_was_frontier:
                    return []  # the same cells, reachable the same way: still no frontier
        parent = {start: start}
        queue = deque([start])
        found = None
        while queue:
            cell = queue.popleft()
            if cell != start and (
                cell == self._goal if self._goal is not None else self._is_frontier(cell)
            ):
                found = cell
                break
            x, y = cell
            for dx, dy in self._STEPS:
                nxt = (x + dx, y + dy)
                if nxt not in parent and (self._passable(nxt) or nxt == self._goal):
                    parent[nxt] = cell
                    queue.append(nxt)
        if found is None:
            if self._goal is None:
                self._exhausted = (self._version, parent, start, self._is_frontier(start))
            return []
        path = [found]
        while parent[path[-1]] != start:
            path.append(parent[path[-1]])
        self._goal = found
        return path[::-1]

    def choose(self, pose, whisk: physics.Whisk) -> np.ndarray:
        """The desired head motion ``(3,)`` (head frame) after ``whisk``, made at ``pose``."""
        s = self.settings
        pose = np.asarray(pose, float)
        self._sense(pose, whisk)
        attended = self.attention.choose(pose, whisk)  # keeps its memory (and draws) every whisk
        # A head that did not move since the last whisk is blocked (wedged in a corner, say).
        blocked = self._last_pose is not None and np.allclose(pose, self._last_pose, atol=1e-3)
        self._last_pose = pose.copy()
        self._blocked = self._blocked + 1 if blocked else 0
        if self._blocked >= 2:
            # Still stuck: back straight out the way the head faces from, or turn at random.
            self.last_target_kind = "escape"
            if self._blocked % 2 == 0:
                return np.array([-0.05, 0.0, 0.0])
            return np.array([0.0, 0.0, self.rng.uniform(-np.pi / 3, np.pi / 3)])
        pts = whisk.contact_est[whisk.contact]
        ahead = (np.hypot(pts[:, 0], pts[:, 1]) < s["bump_m"] + 0.16) & (
            np.abs(np.arctan2(pts[:, 1], pts[:, 0])) < np.radians(30)
        )
        if ahead.any():
            self.last_target_kind = "contact"
            return attended
        here = self._cell(pose[:2])
        self._goal_age += 1
        if self._goal is not None and (
            not self._is_frontier(self._goal) or self._goal_age > s["patience"] or blocked
        ):
            if self._goal_age > s["patience"] or blocked:
                self._given_up.add(self._goal)
                self._version += 1
            self._goal = None
        if self._goal is None:
            self._goal_age = 0
        path = self._plan(here)
        if not path:
            self._goal = None
            self.last_target_kind = "attention"
            return attended
        target = path[min(len(path), s["lookahead_cells"]) - 1]
        world = (np.array(target, float) + 0.5) * s["cell_m"]
        local = geometry.transform_points(geometry.inverse(pose), world[None])[0]
        self.last_target_kind = "frontier"
        return orient_to(local, 0.0)


BEHAVIOURS = {
    "attention": TactileAttention,
    "wall-following": WallFollowing,
    "exploration": FrontierExploration,
}


def make_behaviour(name: str, rng: np.random.Generator, **settings):
    """A behaviour by name (``attention``, ``wall-following``, ``exploration``) with its
    settings."""
    if name not in BEHAVIOURS:
        raise UsageError(f"unknown behaviour {name!r} (known: {', '.join(BEHAVIOURS)})")
    try:
        return BEHAVIOURS[name](rng, **settings)
    except TypeError as exc:
        raise UsageError(f"behaviour {name!r}: {exc}") from None
