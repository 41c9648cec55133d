"""The models pinned by hand (docs/definitions.md sections 4-6): the particle filter's map
update and per-whisk likelihood on a 5 x 5 map worked on paper, the noise-level mix and its
motion noise at 0 < lambda < 1, the odometry fit on noise of a known sigma, and the pose
graph's loop gates on a loop whose chi-square is known.

Every expected number here is derived in the comments from the definitions, not read from
the code under test.
"""

import math

import numpy as np
import pytest

from tslam import sources
from tslam.backends import pose_graph
from tslam.backends.base import RunContext, Step, make_backend
from tslam.backends.particle_filter import ParticleFilter, motion
from tslam.backends.pf_reference import ReferenceParticleFilter
from tslam.matching import MatchResult
from tslam.odometry import fit_odometry_model
from tslam.sensors.whisker import WhiskerSweep

# ---------------------------------------------------------------- the particle filter, by hand
# A 0.5 m map of 0.1 m cells centred on the origin: 5 x 5 cells, cell (ix, iy) covering
# x in [-0.25 + 0.1 ix, -0.15 + 0.1 ix). Cells hold round(100 logit(p)): the prior 0.1 is
# round(-219.72) = -220, the bounds 0.01 and 0.99 are -460 and 460.
HAND = {
    "extent_m": 0.5,
    "resolution_m": 0.1,
    "tile_cells": 8,
    "map_centre": (0.0, 0.0),
    "p_prior": 0.1,
    # one blob of 2 nats at its centre, sd 0.1 m, reaching 0.15 m: 200 units at the contact's
    # cell, round(200 exp(-1/2)) = 121 at the four edge neighbours (0.1 m), round(200 exp(-1))
    # = 74 at the four corners (0.141 m)
    "n_blob": 1,
    "blob_strength": 2.0,
    "r_blob": 0.1,
    "blob_cutoff": 1.5,
    "free_strength": 0.4,  # -40 units per swept free point
    "free_weight": 1.0,
    "likelihood_floor": 0.12,
    "p_miss": 0.2,
    "likelihood_gain": 0.5,
    "resample": "neff",
    "neff_threshold": 1e-9,  # never resample: the weighed poses stay readable
    "n_particles": 40,
}
CONTACT = np.array([[0.01, 0.02]])  # head frame; from the origin: cell (2, 2)
# the first whisk's swept arc: cells (3, 2), (3, 3) and (4, 2)
FREE = np.array([[0.11, 0.0], [0.11, 0.11], [0.21, 0.0]])
# the second whisk's arc, seen from the origin: cells (2, 2), (2, 1) and (3, 2)
FREE_2 = np.array([[0.01, 0.02], [0.01, -0.08], [0.11, 0.0]])

# The map after the first whisk at the origin (rows iy = 0..4, columns ix = 0..4): free points
# first, -40 at (3, 2), (3, 3) and (4, 2); then the blob: +200 at (2, 2), +121 at (1, 2), (3, 2),
# (2, 1), (2, 3), +74 at (1, 1), (3, 1), (1, 3), (3, 3). Nothing reaches a bound.
HAND_MAP = np.array(
    [
        [-220, -220, -220, -220, -220],
        [-220, -146, -99, -146, -220],
        [-220, -99, -20, -139, -260],
        [-220, -146, -99, -186, -220],
        [-220, -220, -220, -220, -220],
    ]
)


def _p(units):
    return 1.0 / (1.0 + math.exp(-units / 100.0))


def _hand_cell(x, y):
    """The hand map's value under world point (x, y); the prior outside the map."""
    ix, iy = math.floor((x + 0.25) / 0.1), math.floor((y + 0.25) / 0.1)
    if 0 <= ix < 5 and 0 <= iy < 5:
        return int(HAND_MAP[iy, ix])
    return -220


def _hand_log_likelihood(x, free_reward):
    """One particle at (x, 0, 0): the contact's log max(p, floor), plus the arc as one
    observation with a miss rate, log(p_miss + (1 - p_miss) exp(sum of its points' logs))."""
    p_contact = _p(_hand_cell(x + 0.01, 0.02))
    contact = math.log(max(p_contact, 0.12))
    arc = 0.0
    for hx, hy in FREE_2:
        term = math.log(max(1.0 - _p(_hand_cell(x + hx, hy)), 0.12))
        if free_reward == "penalty-only":  # no reward over an unexplored cell's log(1 - 0.1)
            term = min(term, math.log(0.9))
        arc += term
    return contact + math.log(0.2 + 0.8 * math.exp(arc)), p_contact < 0.12


def _sweep_of(free):
    """One whisker, based at the origin, that swept ``free`` without touching."""
    return WhiskerSweep(free[None], np.array([False]), np.zeros((1, 2)), np.array([0.25]))


def _hand_steps():
    sigma = np.array([0.1, 0.0, 0.0])  # the particles spread along x only
    return [
        # one whisker whose sweep samples are the free points: one arc per whisk
        Step(k, float(k), np.zeros(3), sigma, CONTACT, free, observation=_sweep_of(free))
        for k, free in enumerate((FREE, FREE_2))
    ]


@pytest.mark.parametrize("free_reward", ["full", "penalty-only"])
@pytest.mark.parametrize("filter_class", [ParticleFilter, ReferenceParticleFilter])
def test_the_pf_map_update_and_whisk_likelihood_by_hand(filter_class, free_reward):
    ctx = RunContext("whisker", np.zeros(3), 2, 1.0, np.array([0.1, 0.0, 0.0]))
    pf = filter_class(ctx, np.random.default_rng(7), **HAND, free_reward=free_reward)
    first, second = _hand_steps()
    pf.step(first)
    dense = pf.grids.dense(0) if hasattr(pf, "grids") else pf.maps[0]
    np.testing.assert_array_equal(dense, HAND_MAP, "blob or free-space update")
    pf.step(second)
    assert pf.last_indexes is None
    assert np.all(pf.poses[:, 1:] == 0.0)
    expected, floored = zip(
        *(_hand_log_likelihood(x, free_reward) for x in pf.poses[:, 0]), strict=True
    )
    expected = np.array(expected)
    assert any(floored) and not all(floored)  # the floor decides some particles' weights
    assert np.ptp(expected) > 0.1
    # some particle's arc crosses the cell swept free (below the prior), where penalty-only
    # caps the reward at log(1 - p_prior)
    assert any(_hand_cell(x + hx, hy) == -260 for x in pf.poses[:, 0] for hx, hy in FREE_2)
    # equal weights before this whisk: w_i = exp(gain ll_i) / sum_j exp(gain ll_j)
    w = np.exp(0.5 * (expected - expected.max()))
    np.testing.assert_allclose(pf.last_weights, w / w.sum(), rtol=1e-9, err_msg="likelihood")


def test_the_hand_likelihood_tells_each_model_change_apart():
    """The hand case is sensitive to what it pins: without the floor, with the miss term
    once per point, without the gain, or with the penalty's cap the other way, the weights
    move by more than the tolerance of the test above."""
    xs = np.linspace(-0.2, 0.2, 41)
    base = np.array([_hand_log_likelihood(x, "full")[0] for x in xs])

    def weights(ll, gain=0.5):
        w = np.exp(gain * (ll - ll.max()))
        return w / w.sum()

    no_floor = []
    per_point = []
    for x in xs:
        c = math.log(_p(_hand_cell(x + 0.01, 0.02)))
        terms = [math.log(1.0 - _p(_hand_cell(x + hx, hy))) for hx, hy in FREE_2]
        no_floor.append(c + math.log(0.2 + 0.8 * math.exp(sum(terms))))
        c = math.log(max(_p(_hand_cell(x + 0.01, 0.02)), 0.12))
        per_point.append(c + sum(math.log(0.2 + 0.8 * math.exp(t)) for t in terms))
    for other in (weights(np.array(no_floor)), weights(np.array(per_point)), weights(base, 1.0)):
        assert np.max(np.abs(other / weights(base) - 1)) > 1e-2


# ---------------------------------------------------------------- noise level lambda, eq. (1)
@pytest.fixture(scope="module")
def small_log():
    from tslam.robot.simulator import simulate

    return simulate(n_whisks=40, seed=21)


def _hand_fit(log):
    """The paper's fit, written out: true increments in the previous pose's frame, then per
    channel gain = sum(gt od) / sum(od^2) and sigma the residuals' sample sd."""
    p = log.pose_gt
    c, s = np.cos(p[:-1, 2]), np.sin(p[:-1, 2])
    dx, dy = p[1:, 0] - p[:-1, 0], p[1:, 1] - p[:-1, 1]
    dth = (p[1:, 2] - p[:-1, 2] + np.pi) % (2 * np.pi) - np.pi
    gt = np.c_[c * dx + s * dy, -s * dx + c * dy, dth]
    od = log.odom_raw[1:]
    gain = (gt * od).sum(0) / (od * od).sum(0)
    resid = gt - gain * od
    sigma = np.sqrt(((resid - resid.mean(0)) ** 2).sum(0) / (len(resid) - 1))
    return np.r_[np.zeros((1, 3)), gt], np.r_[np.zeros((1, 3)), od * gain], sigma


def test_a_log_opened_at_lambda_mixes_odometry_and_truth_and_scales_the_noise(small_log):
    lam = 0.4
    gt, od, sigma = _hand_fit(small_log)
    src = sources.open_source(small_log, lam)
    assert src.context.noise_level == lam
    np.testing.assert_allclose(src.context.odometry_sigma, lam * sigma, rtol=1e-9)
    for step in src.steps():
        # dPsi_IN = lambda dPsi_OD + (1 - lambda) dPsi_GT, noise statistic lambda sigma
        np.testing.assert_allclose(
            step.odometry, lam * od[step.index] + (1 - lam) * gt[step.index], atol=1e-12
        )
        np.testing.assert_allclose(
            step.odometry_sigma, lam * sigma, rtol=1e-9, err_msg="noise not lambda sigma"
        )
    assert np.all(sigma > 0)


def test_the_pf_motion_noise_at_lambda_is_lambda_sigma(small_log):
    lam = 0.4
    _, _, sigma = _hand_fit(small_log)
    step = list(sources.open_source(small_log, lam).steps())[5]
    n = 20000
    moved = motion(np.zeros((n, 3)), step, np.random.default_rng(3), 1.0)
    # from the origin, a pose is its increment: odometry plus noise of sd lambda sigma
    np.testing.assert_allclose(moved.mean(0), step.odometry, atol=4 * lam * sigma.max() / 100)
    np.testing.assert_allclose(moved.std(0), lam * sigma, rtol=0.03)


# ---------------------------------------------------------------- the odometry fit
def test_the_odometry_fit_recovers_a_known_gain_and_sigma_exactly():
    """Noise built to be exactly zero-mean and uncorrelated with the odometry, with a sample
    sd of exactly sigma: least squares then returns the gain and sigma put in."""
    rng = np.random.default_rng(4)
    n = 60
    od = np.c_[rng.uniform(0.01, 0.1, n), rng.normal(0, 0.02, n), rng.normal(0, 0.2, n)]
    gain, sigma = np.array([1.2, 0.8, 1.05]), np.array([0.004, 0.003, 0.02])
    noise = rng.normal(0, 1, (n, 3))
    for c in range(3):
        basis = np.c_[np.ones(n), od[:, c]]
        noise[:, c] -= basis @ np.linalg.lstsq(basis, noise[:, c], rcond=None)[0]
        noise[:, c] *= sigma[c] / math.sqrt(np.sum(noise[:, c] ** 2) / (n - 1))
    raw = np.r_[np.zeros((1, 3)), od]
    gt = np.r_[np.zeros((1, 3)), gain * od + noise]
    model = fit_odometry_model(raw, gt)
    np.testing.assert_allclose(model.gain, gain, rtol=1e-12)
    np.testing.assert_allclose(model.sigma, sigma, rtol=1e-12)
    assert model.n == n


# ---------------------------------------------------------------- the pose graph's loop gates
SIGMA = np.array([1e-4, 1e-4, 1e-4])  # the floor: the estimate's relative covariance is ~1e-7
# These gates are the submaps front-end's (the stand-in matchers replace its sm.match); the
# touch default, front_end=map, has gates of its own (tests/test_touch_front_end.py).
SUBMAPS = {"front_end": "submaps"}


def _out_and_back():
    """20 steps of 5 cm along +x, a half turn, 19 back: step 40 is 5 cm from step 0, the
    only keyframe pair 40 steps apart. Contacts are random: the matcher is replaced."""
    rng = np.random.default_rng(0)
    odo = np.zeros((41, 3))
    odo[1:21, 0] = 0.05
    odo[21, 2] = np.pi
    odo[22:, 0] = 0.05
    return [
        Step(i, float(i), odo[i], SIGMA, contacts=rng.uniform(-0.2, 0.2, (25, 2)))
        for i in range(41)
    ]


def _matcher(offset, sd_xy=0.05, sd_theta=0.03):
    """A stand-in for the scan matcher: a perfect-looking match (score 1, overlap 1, no
    runner-up) whose pose is the estimate's guess moved by ``offset`` in its own frame."""
    cov = np.diag([sd_xy**2, sd_xy**2, sd_theta**2])

    def match(ref, contacts, guess, **kwargs):
        c, s = math.cos(guess[2]), math.sin(guess[2])
        pose = np.array(
            [guess[0] + c * offset[0] - s * offset[1], guess[1] + s * offset[0] + c * offset[1],
             guess[2] + offset[2]]
        )  # fmt: skip
        return MatchResult(
            pose, 1.0, 1.0, 0.0, np.linalg.inv(cov), cov, pose, 1.0, pose, 0.0, 1, 25, 1
        )

    return match


def _run_graph(monkeypatch, offset, **settings):
    monkeypatch.setattr(pose_graph.sm, "match", _matcher(offset))
    steps = _out_and_back()
    ctx = RunContext("whisker", np.zeros(3), len(steps), 1.0, SIGMA)
    be, _ = make_backend(
        "graph", {**SUBMAPS, "loop_min_gap": 40, **settings}, ctx, np.random.default_rng(0)
    )
    for st in steps:
        be.step(st)
    smoothed = be.smoothed()
    dead = np.zeros((41, 3))
    for i in range(1, 41):
        c, s = math.cos(dead[i - 1, 2]), math.sin(dead[i - 1, 2])
        o = steps[i].odometry
        dead[i] = dead[i - 1] + [c * o[0] - s * o[1], s * o[0] + c * o[1], o[2]]
    return be.diagnostics(), smoothed, dead


@pytest.mark.parametrize(("threshold", "status"), [(9.5, "added"), (8.5, "rejected")])
def test_the_innovation_gate_at_a_known_chi_square(monkeypatch, threshold, status):
    # the match is 0.15 m off the estimate along x with sd 0.05 m: chi-square (0.15 / 0.05)^2
    # = 9, less the estimate's own relative variance (~1e-7 against 2.5e-3): 8.998 to 9.000
    diag, _, _ = _run_graph(
        monkeypatch, (0.15, 0.0, 0.0), consistency="none", innovation_chi2=threshold
    )
    loops = diag["loops"]
    assert [(lp["j"], lp["k"]) for lp in loops] == [(0, 40)]
    assert loops[0]["status"] == status, f"innovation gate at {threshold}"
    if status == "rejected":
        assert loops[0]["reason"] == "innovation"


def test_a_known_false_loop_is_refused(monkeypatch):
    # a confident match 0.3 m off what the odometry allows: chi-square 36 > 16.27
    diag, smoothed, dead = _run_graph(monkeypatch, (0.3, 0.0, 0.0))
    assert diag["loops"][0]["status"] == "rejected"
    assert diag["loops"][0]["reason"] == "innovation"
    assert diag["loops_added"] == 0
    np.testing.assert_allclose(smoothed, dead, atol=1e-6)


def test_a_false_loop_inside_the_gate_waits_for_a_consistent_partner(monkeypatch):
    # 0.1 m off: chi-square 4 passes the innovation gate, but with pairwise consistency a
    # lone loop has no partner to agree with and is never added
    diag, smoothed, dead = _run_graph(monkeypatch, (0.1, 0.0, 0.0))
    assert diag["loops"][0]["status"] == "pending"
    assert diag["loops_added"] == 0
    np.testing.assert_allclose(smoothed, dead, atol=1e-6)


# ------------------------------------------------- the verification gates at their thresholds
def _matcher_reporting(
    score=1.0, overlap=1.0, ambiguity=0.0, runner_up=(1.0, 0.0, 0.0), sd_xy=0.05
):
    """A stand-in matcher that returns the estimate's guess itself (innovation 0) with the
    given score, overlap and ambiguity, its runner-up peak ``runner_up`` away from the best
    (x, y, theta; NaN: no runner-up), covariance diag(sd_xy^2, sd_xy^2, 0.03^2)."""
    cov = np.diag([sd_xy**2, sd_xy**2, 0.03**2])

    def match(ref, contacts, guess, **kwargs):
        pose = np.asarray(guess, dtype=float).copy()
        second = pose + np.asarray(runner_up, dtype=float)
        return MatchResult(
            pose, score, overlap, ambiguity, np.linalg.inv(cov), cov, pose, score, second,
            0.0, 1, 25, 1,
        )  # fmt: skip

    return match


def _gated(monkeypatch, match, **settings):
    """The one loop (0, 40) of the out-and-back run, judged with ``match`` and no
    consistency wait: its status and reason."""
    monkeypatch.setattr(pose_graph.sm, "match", match)
    steps = _out_and_back()
    ctx = RunContext("whisker", np.zeros(3), len(steps), 1.0, SIGMA)
    be, _ = make_backend(
        "graph", {**SUBMAPS, "loop_min_gap": 40, "consistency": "none", **settings}, ctx,
        np.random.default_rng(0),
    )  # fmt: skip
    for st in steps:
        be.step(st)
    loops = be.diagnostics()["loops"]
    assert [(lp["j"], lp["k"]) for lp in loops] == [(0, 40)]
    return loops[0]["status"], loops[0]["reason"]


@pytest.mark.parametrize(
    ("report", "settings", "verdict"),
    [
        # a score at min_score passes (the gate refuses only below it), just under it fails
        ({"score": 0.5}, {"min_score": 0.5}, ("added", "")),
        ({"score": 0.49}, {"min_score": 0.5}, ("rejected", "score")),
        # the same for the overlap
        ({"overlap": 0.6}, {"min_overlap": 0.6}, ("added", "")),
        ({"overlap": 0.59}, {"min_overlap": 0.6}, ("rejected", "overlap")),
        # an ambiguity at max_ambiguity passes; above it, a runner-up 1 m away (chi-square
        # (1 / 0.05)^2 = 400 in the match's covariance) is a distinct alternative
        ({"ambiguity": 0.85}, {"max_ambiguity": 0.85}, ("added", "")),
        ({"ambiguity": 0.86}, {"max_ambiguity": 0.85}, ("rejected", "ambiguity")),
        # a runner-up 0.1 m along x: chi-square (0.1 / 0.05)^2 = 4, on the ridge for a ridge
        # gate of 4.5 (a featureless direction, no alternative), off it for 3.5
        ({"ambiguity": 0.9, "runner_up": (0.1, 0.0, 0.0)}, {"ridge_chi2": 4.5}, ("added", "")),
        (
            {"ambiguity": 0.9, "runner_up": (0.1, 0.0, 0.0)},
            {"ridge_chi2": 3.5},
            ("rejected", "ambiguity"),
        ),
        # 0.06 rad in heading against sd 0.03: chi-square 4 again
        ({"ambiguity": 0.9, "runner_up": (0.0, 0.0, 0.06)}, {"ridge_chi2": 4.5}, ("added", "")),
        (
            {"ambiguity": 0.9, "runner_up": (0.0, 0.0, 0.06)},
            {"ridge_chi2": 3.5},
            ("rejected", "ambiguity"),
        ),
        # exactly on the ridge gate: 0.5^2 / 0.25^2 = 4 in binary floating point too
        (
            {"ambiguity": 0.9, "runner_up": (0.5, 0.0, 0.0), "sd_xy": 0.25},
            {"ridge_chi2": 4.0},
            ("added", ""),
        ),
        # no runner-up at all: nothing to be confused with
        ({"ambiguity": 0.9, "runner_up": (np.nan,) * 3}, {}, ("added", "")),
    ],
)
def test_the_score_overlap_and_ambiguity_gates_at_their_thresholds(
    monkeypatch, report, settings, verdict
):
    assert _gated(monkeypatch, _matcher_reporting(**report), **settings) == verdict


# ------------------------------------------------- the pf: two particles, one, a wide blob
def test_two_particles_are_weighed_by_the_hand_likelihood_and_one_is_not_weighed():
    ctx = RunContext("whisker", np.zeros(3), 2, 1.0, np.array([0.1, 0.0, 0.0]))
    pair = ParticleFilter(ctx, np.random.default_rng(3), **{**HAND, "n_particles": 2})
    for st in _hand_steps():
        pair.step(st)
    ll = np.array([_hand_log_likelihood(x, "full")[0] for x in pair.poses[:, 0]])
    assert abs(ll[0] - ll[1]) > 1e-3  # the two particles tell apart
    w = np.exp(0.5 * (ll - ll.max()))  # the gain 0.5, equal weights before the whisk
    np.testing.assert_allclose(pair.last_weights, w / w.sum(), rtol=1e-9)
    # one particle has weight 1 whatever it sees: nothing to weigh, nothing to resample
    one = ParticleFilter(ctx, np.random.default_rng(3), **{**HAND, "n_particles": 1})
    for st in _hand_steps():
        one.step(st)
    assert one.last_weights is None
    assert one.diagnostics()["n_resamples"] == 0


def test_a_wide_blob_on_one_cell_tiles_lands_whole_in_every_particles_map():
    """40 particles at the origin, never resampled, each fusing one contact whose blob covers
    49 cells, on tiles of one cell: the tile pool must be reserved for 40 x 49 tiles (the
    blob's reach bounds it). Expected: a 1.0 m map of 0.1 m cells (cell (ix, iy) covers
    x in [-0.5 + 0.1 ix, ...)), the contact at the origin in cell (5, 5); a blob of 1 nat at
    its centre, sd 0.2 m, reaching 0.4 m = 4 cells: round(100 exp(-(dx^2 + dy^2) / 8)) units
    for dx^2 + dy^2 <= 16, on the prior's -220."""
    settings = {
        "extent_m": 1.0, "resolution_m": 0.1, "tile_cells": 1, "map_centre": (0.0, 0.0),
        "n_blob": 1, "blob_strength": 1.0, "r_blob": 0.2, "blob_cutoff": 2.0,
        "n_particles": 40, "resample": "neff", "neff_threshold": 1e-9,
    }  # fmt: skip
    ctx = RunContext("whisker", np.zeros(3), 1, 1.0, np.array([0.01, 0.01, 0.01]))
    pf = ParticleFilter(ctx, np.random.default_rng(0), **settings)
    pf.step(Step(0, 0.0, np.zeros(3), np.full(3, 0.01), np.zeros((1, 2)), np.zeros((0, 2))))
    expected = np.full((10, 10), -220)
    for dy in range(-4, 5):
        for dx in range(-4, 5):
            if dx * dx + dy * dy <= 16:
                expected[5 + dy, 5 + dx] += round(100 * math.exp(-(dx * dx + dy * dy) / 8))
    assert np.sum(expected != -220) == 49
    for i in range(40):
        np.testing.assert_array_equal(pf.grids.dense(i), expected, f"particle {i}")
    pf.grids.check()


def _weighed_second_whisk(with_sweep=True, **settings):
    """The hand filter after its two whisks (the first fused, the second weighed), with
    ``settings`` over HAND; ``with_sweep=False``: the steps carry no whisker sweep."""
    ctx = RunContext("whisker", np.zeros(3), 2, 1.0, np.array([0.1, 0.0, 0.0]))
    pf = ParticleFilter(ctx, np.random.default_rng(11), **{**HAND, **settings})
    sigma = np.array([0.1, 0.0, 0.0])
    for k, (st, free) in enumerate(zip(_hand_steps(), (FREE, FREE_2), strict=True)):
        pf.step(st if with_sweep else Step(k, float(k), np.zeros(3), sigma, CONTACT, free))
    return pf


def _free_logs(x):
    """log max(1 - p, floor) of each point of the second arc, for a particle at (x, 0, 0)."""
    return [math.log(max(1.0 - _p(_hand_cell(x + hx, hy)), 0.12)) for hx, hy in FREE_2]


def _contact_log(x):
    return math.log(max(_p(_hand_cell(x + 0.01, 0.02)), 0.12))


def _hand_weights(ll, gain=0.5):
    w = np.exp(gain * (ll - ll.max()))
    return w / w.sum()


def test_a_free_weight_of_two_squares_the_free_points_likelihood():
    # no miss term: a particle's log-likelihood is the contact's log plus twice the sum of
    # its free points' logs (the exponent of eq. "free_weight")
    pf = _weighed_second_whisk(free_weight=2.0, p_miss=0.0)
    ll = np.array([_contact_log(x) + 2.0 * sum(_free_logs(x)) for x in pf.poses[:, 0]])
    np.testing.assert_allclose(pf.last_weights, _hand_weights(ll), rtol=1e-9)


def test_without_a_sweep_each_free_point_misses_on_its_own():
    # no whisker sweep to group the free points into arcs: each point is one observation
    # with its own miss rate, log(0.2 + 0.8 (1 - p)) per point (floored)
    pf = _weighed_second_whisk(with_sweep=False)
    ll = np.array(
        [
            _contact_log(x) + sum(math.log(0.2 + 0.8 * math.exp(t)) for t in _free_logs(x))
            for x in pf.poses[:, 0]
        ]
    )
    np.testing.assert_allclose(pf.last_weights, _hand_weights(ll), rtol=1e-9)


def test_three_hundred_unresampled_particles_each_fuse_the_hand_map():
    # every particle its own group of copies (no resampling), more groups than any small
    # count: each map, the last one's too, is the hand-worked first-whisk map
    ctx = RunContext("whisker", np.zeros(3), 1, 1.0, np.array([0.1, 0.0, 0.0]))
    pf = ParticleFilter(ctx, np.random.default_rng(0), **{**HAND, "n_particles": 300})
    pf.step(_hand_steps()[0])
    for i in (0, 255, 256, 257, 298, 299):
        np.testing.assert_array_equal(pf.grids.dense(i), HAND_MAP, f"particle {i}")


def test_a_likelihood_table_whose_probabilities_underflow_stays_finite():
    # a cell of -80000 units has p = 1 / (1 + e^800), 0 in double precision: its contact
    # log-likelihood is taken at the least positive floor, log 1e-300, not log 0
    from tslam import grid

    with np.errstate(over="ignore"):  # e^800 overflows to inf on the way: p = 0 exactly
        log_p, log_1mp = grid.log_likelihood_tables(-80000, -79999)
    np.testing.assert_allclose(log_p, math.log(1e-300), rtol=1e-12)
    np.testing.assert_allclose(log_1mp, 0.0, atol=1e-12)


# ------------------------------------------------- the pairwise consistency gate
def _out_back_and_on():
    """The out-and-back run and 5 more steps of 2 cm: keyframe 40 is 5 cm beyond keyframe 0
    on one side, keyframe 45 5 cm on the other; with ``near_m`` 6 cm they are the only
    candidate pairs (keyframe 5 is 30 cm from keyframe 45)."""
    steps = _out_and_back()
    rng = np.random.default_rng(1)
    for i in range(41, 46):
        odo = np.array([0.02, 0.0, 0.0])
        steps.append(Step(i, float(i), odo, SIGMA, contacts=rng.uniform(-0.2, 0.2, (25, 2))))
    return steps


@pytest.mark.parametrize(("threshold", "status"), [(4.6, "added"), (4.4, "pending")])
def test_the_pairwise_consistency_gate_at_a_known_chi_square(monkeypatch, threshold, status):
    # loop (0, 40) agrees with the estimate exactly; loop (0, 45) is 0.15 m off along its
    # x (innovation chi-square 9, inside the gate). Their cycle, (0, 40) then 40 -> 45 then
    # (0, 45) reversed, is the identity moved by 0.15 m, in covariance 2 x 0.05^2 per axis
    # (both matches) plus 5 steps of (1e-4)^2: chi-square 0.15^2 / (0.005 + 5e-8) = 4.49996
    exact, offset = _matcher((0.0, 0.0, 0.0)), _matcher((0.15, 0.0, 0.0))

    def match(ref, contacts, guess, **kwargs):  # (0, 45)'s guess has x = -0.05
        return (offset if guess[0] < 0 else exact)(ref, contacts, guess, **kwargs)

    monkeypatch.setattr(pose_graph.sm, "match", match)
    steps = _out_back_and_on()
    ctx = RunContext("whisker", np.zeros(3), len(steps), 1.0, SIGMA)
    # found one keyframe apart (9th and 10th), inside a window of one
    settings = {**SUBMAPS, "loop_min_gap": 40, "near_m": 0.06, "consistency_chi2": threshold,
                "consistency_window": 1}  # fmt: skip
    be, _ = make_backend("graph", settings, ctx, np.random.default_rng(0))
    for st in steps:
        be.step(st)
    loops = be.diagnostics()["loops"]
    assert [(lp["j"], lp["k"]) for lp in loops] == [(0, 40), (0, 45)]
    assert [lp["status"] for lp in loops] == [status, status], f"cycle gate at {threshold}"


# ------------------------------------------------- the grid's edges
def _one_tile_grid():
    """An 8 x 8 map of 0.1 m cells on one tile of 8 cells, x and y in [-0.4, 0.4): every
    row of the tile is a row of the map. The prior 0.1 is -220 units; bounds +-460."""
    from tslam import grid

    spec = grid.GridSpec.centred((0.0, 0.0), 0.8, 0.1, 8)
    return grid, spec, grid.SharedGrids(spec, 1, -220, -460, 460)


def test_a_point_just_off_the_map_reads_the_background_not_the_far_edge():
    grid, spec, grids = _one_tile_grid()
    # a blob of 300 units on the top row's cell (4, 7), centre (0.05, 0.35)
    kernel = (np.array([0]), np.array([0]), np.array([300]))
    grids.fuse(np.zeros((1, 3)), np.array([0]), np.array([[0.05, 0.35]]), np.zeros((0, 2)),
               0, kernel, 0.5)  # fmt: skip
    assert grids.dense(0)[7, 4] == 80
    log_p, log_1mp = grid.log_likelihood_tables(-460, 460)
    prior = math.log(1.0 / (1.0 + math.exp(2.2)))  # p(-220 units)
    # a contact just below the map (row -1 of column 4), just above it (row 8), on the cell
    for y, expected in ((-0.45, prior), (0.45, prior), (0.35, math.log(1 / (1 + math.exp(-0.8))))):
        got = grids.log_likelihood(np.zeros((1, 3)), np.array([[0.05, y]]), np.zeros((0, 2)),
                                   log_p, log_1mp)  # fmt: skip
        np.testing.assert_allclose(got, [expected], rtol=1e-12, err_msg=f"y = {y}")
    # the same off the left and right edges, in the blob's row
    grids.fuse(np.zeros((1, 3)), np.array([0]), np.array([[0.35, 0.05], [-0.35, -0.05]]),
               np.zeros((0, 2)), 0, kernel, 0.5)  # fmt: skip
    for x, y in ((-0.45, 0.05), (0.45, -0.05)):
        got = grids.log_likelihood(np.zeros((1, 3)), np.array([[x, y]]), np.zeros((0, 2)),
                                   log_p, log_1mp)  # fmt: skip
        np.testing.assert_allclose(got, [prior], rtol=1e-12, err_msg=f"x = {x}")


def test_the_grid_refuses_a_negative_blob_and_arcs_of_no_points():
    from tslam import grid
    from tslam.errors import TslamError

    with pytest.raises(TslamError, match="r_blob"):
        grid.blob_kernel(-0.025, 0.0125, 2.0, 100.0)
    _, _, grids = _one_tile_grid()
    tables = grid.log_likelihood_tables(-460, 460)
    with pytest.raises(TslamError, match="groups of 0"):
        grids.log_likelihood(np.zeros((1, 3)), np.zeros((0, 2)), np.zeros((0, 2)), *tables,
                             free_group=0, p_miss=0.1)  # fmt: skip


@pytest.mark.parametrize(("extra", "status"), [(2, "pending"), (3, "rejected")])
def test_a_lone_loop_waits_consistency_window_keyframes_then_is_refused(monkeypatch, extra, status):
    # loop (0, 40), 0.1 m off (inside the innovation gate, no partner), found at the 9th
    # keyframe; then the run goes on along -x, 5 cm a step, past any candidate (near_m 6 cm):
    # with a window of 2 it still waits 2 keyframes later and is refused at the 3rd
    monkeypatch.setattr(pose_graph.sm, "match", _matcher((0.1, 0.0, 0.0)))
    steps = _out_and_back()
    rng = np.random.default_rng(2)
    for i in range(41, 41 + 5 * extra):
        odo = np.array([0.05, 0.0, 0.0])
        steps.append(Step(i, float(i), odo, SIGMA, contacts=rng.uniform(-0.2, 0.2, (25, 2))))
    ctx = RunContext("whisker", np.zeros(3), len(steps), 1.0, SIGMA)
    settings = {**SUBMAPS, "loop_min_gap": 40, "near_m": 0.06, "consistency_window": 2}
    be, _ = make_backend("graph", settings, ctx, np.random.default_rng(0))
    for st in steps:
        be.step(st)
    loops = be.diagnostics()["loops"]
    assert [(lp["j"], lp["k"]) for lp in loops] == [(0, 40)]
    assert loops[0]["status"] == status, f"{extra} keyframes later"
    if status == "rejected":
        assert loops[0]["reason"] == "inconsistent"


def test_the_cycle_gate_turns_each_loops_covariance_into_the_cycles_frame(monkeypatch):
    """Two loops of one pair (0, 40), both a quarter turn, b 0.1 m further than a along j's
    x, each with covariance diag(0.1^2, 0.05^2, 0.03^2) in its own (k) frame. Their cycle
    a (+) b^-1 is (-0.1, 0, 0) in j's frame, where both covariances read diag(0.05^2, 0.1^2,
    .) (k's x is j's y): chi-square 0.1^2 / (2 x 0.05^2) = 2, and no odometry between
    (same ends). Unturned, either covariance would give 0.1^2 / (0.05^2 + 0.1^2) = 0.8."""
    monkeypatch.setattr(pose_graph.sm, "match", _matcher_reporting(score=0.0))  # none added
    steps = _out_and_back()
    ctx = RunContext("whisker", np.zeros(3), len(steps), 1.0, SIGMA)
    be, _ = make_backend("graph", {**SUBMAPS, "loop_min_gap": 40}, ctx, np.random.default_rng(0))
    for st in steps:
        be.step(st)
    information = np.linalg.inv(np.diag([0.1**2, 0.05**2, 0.03**2]))
    quarter = math.pi / 2
    a = pose_graph.Loop(0, 40, np.array([0.0, 0.0, quarter]), information, 1.0, 1.0, 0.0)
    b = pose_graph.Loop(0, 40, np.array([0.1, 0.0, quarter]), information, 1.0, 1.0, 0.0)
    be.s = be.s.model_copy(update={"consistency_chi2": 2.1})
    assert be._consistent(a, b) and be._consistent(b, a)
    be.s = be.s.model_copy(update={"consistency_chi2": 1.9})
    assert not be._consistent(a, b) and not be._consistent(b, a)
