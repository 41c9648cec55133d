"""The scan-to-map front-end of the graph back-end (``front_end="map"``, tslam.backends.touch_map):
known answers on exact contacts, the degeneracy-aware information and its factors."""

import numpy as np
import pytest

from tslam import geometry, metrics
from tslam.backends import touch_map
from tslam.backends.base import RunContext, Step, make_backend
from tslam.backends.graph_optimizer import PoseGraphOptimizer

SIGMA = np.array([0.002, 0.002, 0.004])


def outline_points(vertices, spacing=0.004):
    """Points every ``spacing`` m along a closed polygon."""
    out = []
    for a, b in zip(vertices, np.roll(vertices, -1, axis=0), strict=True):
        n = int(np.ceil(np.linalg.norm(b - a) / spacing))
        out.append(a + np.linspace(0, 1, n, endpoint=False)[:, None] * (b - a))
    return np.concatenate(out)


def distance_to_polygon(points, vertices):
    a, b = vertices, np.roll(vertices, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("nka,ka->nk", points[:, None] - a, ab) / np.sum(ab**2, 1), 0, 1)
    near = a + t[..., None] * ab
    return np.min(np.linalg.norm(points[:, None] - near, axis=2), axis=1)


def exact_log(truth, world, rng, sigma, bias, noise=1.0, n_contacts=12, reach=0.2, cone=None):
    """Steps along ``truth`` (N, 3) with exact contacts: points of ``world`` within ``reach``
    of the head (and within ``cone`` rad of its heading, if given), ``n_contacts`` of them;
    odometry = the true increments plus noise of ``noise * sigma`` and a heading ``bias`` per
    step (the steps state ``sigma``)."""
    inc = np.zeros_like(truth)
    inc[1:] = geometry.ominus(truth[1:], truth[:-1])
    odo = inc.copy()
    odo[1:] += rng.normal(0, 1, (len(truth) - 1, 3)) * sigma * noise
    odo[1:, 2] += bias
    steps = []
    for i in range(len(truth)):
        local = geometry.transform_points(geometry.inverse(truth[i]), world)
        ok = np.hypot(local[:, 0], local[:, 1]) < reach
        if cone is not None:
            ok &= np.abs(np.arctan2(local[:, 1], local[:, 0])) < cone
        near = local[ok]
        near = near[rng.permutation(len(near))[:n_contacts]]
        steps.append(Step(i, float(i), odo[i], sigma, contacts=near))
    return odo, steps


def run_map(steps, truth, sigma, **settings):
    ctx = RunContext("whisker", truth[0], len(steps), 1.0, sigma)
    be, _ = make_backend("graph", {"front_end": "map", **settings}, ctx, np.random.default_rng(0))
    online = np.array([be.step(s) for s in steps])
    return be, online


PENTAGON = 0.45 * np.c_[np.cos(np.arange(5) * 2 * np.pi / 5 + 0.3),
                        np.sin(np.arange(5) * 2 * np.pi / 5 + 0.3)]  # fmt: skip


def test_polygon_with_exact_contacts_maps_the_outline_within_a_centimetre():
    rng = np.random.default_rng(1)
    n = 2 * 150 + 1  # two laps of a 0.25 m circle inside a pentagon
    a = np.linspace(0, 4 * np.pi, n)
    truth = np.c_[0.25 * np.cos(a), 0.25 * np.sin(a), geometry.wrap_angle(a + np.pi / 2)]
    _, steps = exact_log(truth, outline_points(PENTAGON), rng, SIGMA, bias=0.001, noise=0.5)
    # exact contacts: the point sigma of the information is a few millimetres
    be, online = run_map(steps, truth, SIGMA, map_matching={"point_sigma_m": 0.003})
    smooth = be.smoothed()
    dead = geometry.integrate(truth[0], np.array([s.odometry for s in steps]))

    def map_error(poses, first=0):
        pts = [geometry.transform_points(p, s.contacts) for p, s in zip(poses, steps, strict=True)]
        return distance_to_polygon(np.concatenate(pts[first:]), PENTAGON)

    # dead reckoning (0.3 rad of heading bias over the run) maps the outline far off
    assert np.percentile(map_error(dead), 90) > 0.025
    # the map from the smoothed poses lies on the true outline: within 1 cm
    err = map_error(smooth)
    assert np.percentile(err, 95) < 0.01 and np.median(err) < 0.004
    e_sm, _ = metrics.absolute_errors(smooth, truth)
    e_dr, _ = metrics.absolute_errors(dead, truth)
    assert np.max(e_sm) < 0.01 and np.median(e_sm) < np.median(e_dr) / 2
    # and online, what was known at each whisk, on the second lap
    second = map_error(online, first=n // 2)
    assert np.percentile(second, 95) < 0.015
    assert np.percentile(second, 95) < np.percentile(map_error(dead, first=n // 2), 95) / 3
    d = be.diagnostics()
    assert d["loops_added"] > 50
    assert any(lp["k"] - lp["j"] >= 140 for lp in d["loops"] if lp["status"] == "added")


def map_graph_and_bare_chain(ctx):
    """The map front-end's graph and the bare odometry chain (no loops) on ``ctx``, both with
    odometry sigmas floored only at 1e-7."""
    floor = {"min_odometry_sigma": (1e-7, 1e-7, 1e-7)}
    be, _ = make_backend("graph", {"front_end": "map", **floor}, ctx, np.random.default_rng(0))
    no_loops = {"front_end": "submaps", "max_candidates": 0}
    dead, _ = make_backend("graph", {**no_loops, **floor}, ctx, np.random.default_rng(0))
    return be, dead


def turn_variance_ratios(sigma):
    """At the centre of a circular wall, turning on the spot with odometry sigmas ``sigma``:
    the graph's marginal variance of the heading (the turn about the wall's centre) over dead
    reckoning's, and the same of the position, every 50 whisks from whisk 100; and the loops
    added."""
    rng = np.random.default_rng(2)
    n = 201
    truth = np.c_[np.zeros(n), np.zeros(n), geometry.wrap_angle(0.04 * np.arange(n))]
    t = np.linspace(0, 2 * np.pi, 600, endpoint=False)
    _, steps = exact_log(truth, 0.15 * np.c_[np.cos(t), np.sin(t)], rng, sigma, 0.0, cone=1.0)
    be, dead = map_graph_and_bare_chain(RunContext("whisker", truth[0], n, 1.0, sigma))
    turn, position = [], []
    for s in steps:
        be.step(s)
        dead.step(s)
        if s.index % 50 == 0 and s.index >= 100:
            cov = be.opt.marginal_covariance(s.index)
            cov_dr = dead.opt.marginal_covariance(s.index)
            assert cov_dr[2, 2] == pytest.approx(s.index * sigma[2] ** 2, rel=1e-3)
            turn.append(cov[2, 2] / cov_dr[2, 2])
            position.append(np.trace(cov[:2, :2]) / np.trace(cov_dr[:2, :2]))
    return np.array(turn), np.array(position), be.diagnostics()["loops_added"]


def test_circular_arena_leaves_the_turn_about_its_centre_exactly_unobserved():
    """The wall pins the position and nothing pins the turn: its marginal variance stays dead
    reckoning's (which grows by sigma_theta^2 per whisk, checked), while the position's falls.
    With the position known almost exactly (0.01 mm per whisk) the estimated robot sits on the
    estimated centre and the turn gets no information at all: within 1e-4 of dead reckoning's
    variance (normals taken at the map points instead of at the contacts leak 2-11 %)."""
    turn, position, loops = turn_variance_ratios(np.array([1e-5, 1e-5, 0.004]))
    assert loops > 20
    np.testing.assert_allclose(turn, 1.0, atol=1e-4)
    assert np.all(turn <= 1.0 + 1e-9)
    # with 2 mm of position noise per whisk the estimate puts the robot a few millimetres off
    # the centre it estimates, where a turn does move the contacts: the linearisation's
    # information, lambda delta^2 per factor (delta the offset), is below 1 % of the odometry's
    turn, position, loops = turn_variance_ratios(SIGMA)
    assert loops > 20
    np.testing.assert_allclose(turn, 1.0, atol=0.01)
    # the position: observed, far below dead reckoning's once the wall is mapped around
    assert position[-1] < 0.1 and np.all(np.diff(position) < 0)


def slide_variance_ratios(sigma):
    """Along a straight wall (y = 0.1), 5 mm per whisk with odometry sigmas ``sigma``: the
    graph's marginal variance of x (the slide along the wall), y and the heading over dead
    reckoning's, every 50 whisks from whisk 100; and the loops added."""
    rng = np.random.default_rng(4)
    n = 201
    truth = np.c_[0.005 * np.arange(n), np.zeros(n), np.zeros(n)]
    x = np.arange(-0.3, 1.6, 0.004)
    _, steps = exact_log(truth, np.c_[x, np.full(len(x), 0.1)], rng, sigma, 0.0, cone=1.2)
    be, dead = map_graph_and_bare_chain(RunContext("whisker", truth[0], n, 1.0, sigma))
    ratios = []
    for s in steps:
        be.step(s)
        dead.step(s)
        if s.index % 50 == 0 and s.index >= 100:
            cov = be.opt.marginal_covariance(s.index)
            cov_dr = dead.opt.marginal_covariance(s.index)
            assert cov_dr[0, 0] == pytest.approx(s.index * sigma[0] ** 2, rel=0.01)
            ratios.append(np.diag(cov) / np.diag(cov_dr))
    return np.array(ratios), be.diagnostics()["loops_added"]


def test_straight_wall_leaves_the_slide_along_it_exactly_unobserved():
    """With the heading and the offset from the wall known almost exactly, the slide along the
    wall keeps dead reckoning's variance within 1e-4; with 2 mm / 4 mrad of noise per whisk
    within 1 % (the estimate's robot is not exactly parallel to the wall it estimates), while
    the distance to the wall is observed (its variance well below dead reckoning's)."""
    ratios, loops = slide_variance_ratios(np.array([0.002, 1e-5, 1e-5]))
    assert loops > 20
    np.testing.assert_allclose(ratios[:, 0], 1.0, atol=1e-4)
    ratios, loops = slide_variance_ratios(SIGMA)
    assert loops > 20
    np.testing.assert_allclose(ratios[:, 0], 1.0, atol=0.01)
    assert np.all(ratios[:, 1] < 0.6)


def test_observed_information_drops_exactly_the_blind_direction():
    # contacts on a straight wall y = 0.1 (normal along y): the slide along x is blind
    pts = np.c_[np.linspace(-0.1, 0.1, 21), np.full(21, 0.1)]
    normals = np.tile([0.0, 1.0], (21, 1))
    jac = touch_map.point_to_line_jacobian(pts, normals)
    h = jac.T @ jac / 0.01**2
    info, basis, kept = touch_map.observed_information(h, 0.1, threshold=1.0 / 0.01**2)
    assert len(kept) == 2
    np.testing.assert_allclose(info @ [1.0, 0.0, 0.0], 0.0, atol=1e-6 * np.abs(h).max())
    # the observed part is unchanged: across the wall and the turn
    for v in ([0.0, 1.0, 0.0], [0.0, 0.0, 1.0]):
        assert v @ info @ v == pytest.approx(v @ h @ v, rel=1e-9)
    # a correction is projected onto the observed directions
    np.testing.assert_allclose(touch_map.project([0.05, 0.01, 0.02], basis, 0.1), [0, 0.01, 0.02])
    # with a threshold above everything, nothing is kept
    assert len(touch_map.observed_information(h, 0.1, threshold=1e12)[2]) == 0


def test_circle_or_line_fit_gives_normals_blind_to_the_surface_symmetry():
    rng = np.random.default_rng(3)
    # an exact arc (0.6 rad of a 0.4 m circle about (0.3, -0.2)): fitted exactly, every normal
    # at a point near it points at the centre, so the Jacobian of the distances has nothing
    # along the turn about the centre (in the frame of the pose the contacts are given in)
    centre, radius = np.array([0.3, -0.2]), 0.4
    a = rng.uniform(1.0, 1.6, 30)
    arc = centre + radius * np.c_[np.cos(a), np.sin(a)]
    surface = touch_map.fit_circle_or_line(arc)
    near = arc + rng.normal(0, 0.005, arc.shape)
    normals, dist = touch_map.surface_normal_and_distance(surface, near)
    radial = (near - centre) / np.linalg.norm(near - centre, axis=1)[:, None]
    np.testing.assert_allclose(np.abs(np.sum(normals * radial, axis=1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(np.abs(dist), np.abs(np.linalg.norm(near - centre, axis=1) - radius),
                               rtol=0.05)  # fmt: skip
    jac = touch_map.point_to_line_jacobian(near, normals)
    turn = np.array([centre[1], -centre[0], 1.0])  # about the centre: t = -perp(c), w = 1
    np.testing.assert_allclose(jac @ turn, 0.0, atol=1e-12)
    # an exact straight wall: the slide along it is blind
    wall = np.c_[np.linspace(-0.2, 0.2, 15), 0.1 + 0.5 * np.linspace(-0.2, 0.2, 15)]
    normals, dist = touch_map.surface_normal_and_distance(touch_map.fit_circle_or_line(wall), wall)
    jac = touch_map.point_to_line_jacobian(wall, normals)
    np.testing.assert_allclose(jac @ [1.0, 0.5, 0.0], 0.0, atol=1e-9)
    np.testing.assert_allclose(dist, 0.0, atol=1e-12)


def test_a_factor_with_a_singular_information_leaves_its_blind_direction_to_the_rest():
    """A between factor observing only y and theta (x blind) next to an odometry factor: the
    optimum takes x from the odometry alone, y and theta from both by their information."""
    opt = PoseGraphOptimizer()
    opt.add_variable(0, [0, 0, 0])
    opt.add_variable(1, [0, 0, 0])
    opt.add_prior(0, [0, 0, 0])
    opt.add_factor(0, 1, [1.0, 0.0, 0.0], sigmas=[0.1, 0.1, 0.1])
    opt.add_factor(0, 1, [0.5, 0.2, 0.0], information=np.diag([0.0, 1e4, 1e4]))
    opt.optimize("lm")
    x = opt.estimate(1)
    assert x[0] == pytest.approx(1.0, abs=1e-4)  # (0.505 if x counted as y does)
    assert x[1] == pytest.approx(0.2 * 1e4 / (1e4 + 1e2), abs=1e-3)
    assert x[2] == pytest.approx(0.0, abs=1e-3)


def test_voxel_map_keeps_the_oldest_whisk_and_the_mean():
    pts = np.array([[0.001, 0.001], [0.003, 0.005], [0.021, 0.0]])
    mean, owner = touch_map.voxel_map(pts, np.array([7, 3, 5]), 0.01)
    order = np.argsort(mean[:, 0])
    np.testing.assert_allclose(mean[order], [[0.002, 0.003], [0.021, 0.0]])
    np.testing.assert_array_equal(owner[order], [3, 5])


def test_front_end_setting_is_validated():
    from tslam.errors import UsageError

    ctx = RunContext("whisker", np.zeros(3), 10, 1.0, SIGMA)
    with pytest.raises(UsageError):
        make_backend("graph", {"front_end": "landmarks"}, ctx, np.random.default_rng(0))
    with pytest.raises(UsageError):
        make_backend("graph", {"map_matching": {"nope": 1}}, ctx, np.random.default_rng(0))
