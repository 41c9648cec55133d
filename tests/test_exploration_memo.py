"""Exploration remembers a search that found no frontier; the log is the same without it."""

import numpy as np

from tslam.robot import behaviour, simulator


class Forgetful(behaviour.FrontierExploration):
    """The same behaviour searching afresh at every whisk."""

    def _plan(self, start):
        self._exhausted = None
        return super()._plan(start)


def test_the_memo_changes_no_whisk_of_an_explored_room(monkeypatch):
    # l-room is explored within a few hundred whisks: after that the memo answers most searches
    logs = []
    for cls in (behaviour.FrontierExploration, Forgetful):
        monkeypatch.setitem(behaviour.BEHAVIOURS, "exploration", cls)
        logs.append(simulator.simulate("l-room", "shrewbot", "exploration", n_whisks=700, seed=7))
    for key, value in vars(logs[0]).items():
        if isinstance(value, np.ndarray):
            assert np.array_equal(value, getattr(logs[1], key), equal_nan=True), key


def test_the_memo_is_used_and_dropped_when_the_cells_change():
    rng = np.random.default_rng(0)
    agent = behaviour.FrontierExploration(rng)
    agent._state = {(0, 0): agent._FREE, (1, 0): agent._FREE}
    agent._state.update({(x, y): agent._TOUCHED for x in (-1, 0, 1, 2) for y in (-1, 1)})
    agent._state.update({(-1, 0): agent._TOUCHED, (2, 0): agent._TOUCHED})
    assert agent._plan((0, 0)) == []  # walled in: no frontier
    assert agent._exhausted is not None
    searched = agent._exhausted[1]
    assert set(searched) == {(0, 0), (1, 0)}
    del agent._state[(2, 0)]  # a wall cell forgotten: (1, 0) is a frontier again, but
    assert agent._plan((0, 0)) == []  # unannounced, the memo still answers (so it is used)
    agent._version += 1  # as _sense announces every change
    assert agent._plan((0, 0)) == [(1, 0)]
