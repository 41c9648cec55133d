"""The graph's rule for ambiguous matches (``ambiguous_loops="group"``), with a stand-in matcher.

Each match's best peak is the true relative pose (the odometry here is exact) and its runner-up
nearly ties it. Where the runner-ups fall at different places for different keyframes (doors
at irregular spacing), only the best peaks agree with each other: the loops are added. Where
they fall one period off every time (a look-alike corridor), the runner-ups agree with each
other as well as the bests do: nothing is added. By default every ambiguous match is refused.
"""

import math

import numpy as np
import pytest

from tslam.backends import pose_graph
from tslam.backends.base import RunContext, Step, make_backend

SIGMA = np.array([1e-3, 1e-3, 1e-3])
N_OUT = 60  # steps out along +x, then a half turn and as many back


def _out_and_back():
    rng = np.random.default_rng(0)
    odo = np.zeros((2 * N_OUT + 1, 3))
    odo[1 : N_OUT + 1, 0] = 0.05
    odo[N_OUT + 1, 2] = np.pi
    odo[N_OUT + 2 :, 0] = 0.05
    return [
        Step(i, float(i), odo[i], SIGMA, contacts=rng.uniform(-0.2, 0.2, (25, 2)))
        for i in range(len(odo))
    ]


def _ambiguous_matcher(alias):
    """Best peak at the guess (the truth), runner-up ``alias(n)`` metres along the guess's x
    at the n-th call, score ratio 0.97; a confident 2 cm / 0.01 rad covariance."""
    cov = np.diag([0.02**2, 0.02**2, 0.01**2])
    calls = []

    def match(ref, contacts, guess, **kwargs):
        n = len(calls)
        calls.append(n)
        g = np.asarray(guess, float)
        c, s = math.cos(g[2]), math.sin(g[2])
        a = alias(n)
        second = np.array([g[0] + c * a, g[1] + s * a, g[2]])
        return pose_graph.sm.MatchResult(
            pose=g.copy(), score=0.95, overlap=1.0, ambiguity=0.97,
            information=np.linalg.inv(cov), covariance=cov, search_pose=g.copy(),
            search_score=0.95, second_pose=second, icp_rms=0.0, icp_iterations=1,
            n_points=25, n_evaluated=100,
        )  # fmt: skip

    return match


def _run(monkeypatch, alias, **settings):
    monkeypatch.setattr(pose_graph.sm, "match", _ambiguous_matcher(alias))
    steps = _out_and_back()
    ctx = RunContext("whisker", np.zeros(3), len(steps), 1.0, SIGMA)
    be, _ = make_backend(
        "graph",
        # the submaps front-end's rule (its sm.match is replaced; front_end=map has its own)
        {
            "front_end": "submaps",
            "loop_min_gap": 40,
            "near_m": 0.3,
            "max_candidates": 1,
            **settings,
        },
        ctx,
        np.random.default_rng(0),
    )
    for st in steps:
        be.step(st)
    be.smoothed()
    return be.diagnostics()


def _irregular(n):
    return (1.1, -2.3, 1.7, -0.9, 2.9, -1.4, 0.6, -2.7)[n % 8]


def _periodic(n):
    return 1.8


def test_ambiguous_matches_are_refused_by_default(monkeypatch):
    diag = _run(monkeypatch, _irregular)
    assert diag["n_matches"] >= 3
    assert diag["loops_added"] == 0
    assert {lp["reason"] for lp in diag["loops"]} == {"ambiguity"}


def test_ambiguous_matches_whose_best_peaks_alone_agree_are_added(monkeypatch):
    diag = _run(monkeypatch, _irregular, ambiguous_loops="group")
    assert diag["n_matches"] >= 3
    # every match but possibly the last (no later keyframe to agree with) is added
    added = [lp for lp in diag["loops"] if lp["status"] == "added"]
    assert len(added) >= diag["n_matches"] - 1
    assert {lp["reason"] for lp in added} == {"agreed"}
    for lp in added:
        np.testing.assert_allclose(lp["z"], lp["guess"], atol=1e-12)


def test_look_alike_matches_one_period_off_are_refused(monkeypatch):
    # the runner-ups agree with each other as well as the best peaks do: no pairing is unique
    diag = _run(monkeypatch, _periodic, ambiguous_loops="group")
    assert diag["n_matches"] >= 3
    assert diag["loops_added"] == 0
    assert all(lp["status"] in ("rejected", "ambiguous") for lp in diag["loops"])
    assert {lp["reason"] for lp in diag["loops"] if lp["status"] == "rejected"} <= {"ambiguity"}


@pytest.mark.parametrize("alias", [_irregular, _periodic])
def test_a_lone_ambiguous_match_is_never_added(monkeypatch, alias):
    # one candidate pair only (the gap leaves one keyframe pair): nothing to agree with
    diag = _run(monkeypatch, alias, ambiguous_loops="group", loop_min_gap=2 * N_OUT - 2)
    assert diag["n_matches"] == 1
    assert diag["loops_added"] == 0
