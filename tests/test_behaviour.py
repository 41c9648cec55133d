"""Behaviours: frontier exploration plans through what the whiskers sensed and covers a building."""

import numpy as np
import pytest

from tslam.errors import UsageError
from tslam.robot import simulator, stats
from tslam.robot.behaviour import FrontierExploration, make_behaviour


def explorer_with(cells: dict) -> FrontierExploration:
    agent = FrontierExploration(np.random.default_rng(0))
    agent._state = dict(cells)
    return agent


def test_the_plan_goes_round_a_touched_wall_to_the_nearest_frontier():
    free, touched = FrontierExploration._FREE, FrontierExploration._TOUCHED
    # Free cells x in [-3, 3], y in [-2, 2], ringed by touched cells except at (4, 0): the one
    # frontier is (3, 0). A touched wall at x = 0 leaves a gap at (0, 2).
    cells = {(x, y): free for x in range(-3, 4) for y in range(-2, 3)}
    for x in range(-4, 5):
        cells[(x, -3)] = cells[(x, 3)] = touched
    for y in range(-3, 4):
        cells[(-4, y)] = cells[(4, y)] = touched
    del cells[(4, 0)]
    for y in range(-2, 2):
        cells[(0, y)] = touched
    agent = explorer_with(cells)
    path = agent._plan((-2, 0))
    # 4 steps up to the gap, 5 from the gap down to the frontier: Manhattan distances.
    assert len(path) == 9 and (0, 2) in path and path[-1] == (3, 0) == agent._goal
    assert all(cells[c] == free for c in path)
    assert explorer_with({**cells, (0, 2): touched})._plan((-2, 0)) == []  # walled off
    given_up = explorer_with(cells)
    given_up._given_up.add((3, 0))
    assert given_up._plan((-2, 0)) == []


def test_exploration_is_deterministic_and_its_settings_are_checked():
    a = simulator.simulate("building", behaviour="exploration", n_whisks=60, seed=3)
    b = simulator.simulate("building", behaviour="exploration", n_whisks=60, seed=3)
    np.testing.assert_array_equal(a.pose_gt, b.pose_gt)
    assert a.meta["simulator"]["behaviour_settings"]["cell_m"] == 0.1
    with pytest.raises(UsageError, match="behaviour 'exploration'"):
        make_behaviour("exploration", np.random.default_rng(0), radius=3)


def test_exploration_covers_more_of_the_building_than_wall_following_or_attention():
    def coverage(behaviour):
        log = simulator.simulate("building", behaviour=behaviour, n_whisks=400, seed=1)
        s = stats.log_statistics(log)
        return s["arena_swept_fraction"], s["arena_visited_fraction"]

    explore = coverage("exploration")
    for other in ("wall-following", "attention"):
        swept, visited = coverage(other)
        # Measured (seed 1, 400 whisks): swept 0.173 against 0.034 (wall following) and 0.037
        # (attention); visited 0.044 against 0.008 and 0.014.
        assert explore[0] > 2 * swept and explore[1] > 2 * visited
