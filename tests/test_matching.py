"""tslam.matching: known shifts and rotations, an exhaustive-search oracle, ambiguity of a wall."""

import numpy as np
import pytest

from tslam import geometry
from tslam import matching as sm
from tslam.errors import TslamError


def submap(rng, noise=0.002):
    """A box corner, a cylinder and a slanted wall: what a window of whisks near clutter sees."""
    t = np.linspace(0.0, 1.0, 60)
    corner = np.r_[np.c_[0.3 * t - 0.2, np.full(60, -0.1)], np.c_[np.full(30, -0.2), 0.25 * t[:30]]]
    a = np.linspace(0.0, 2 * np.pi, 50, endpoint=False)
    cylinder = 0.06 * np.c_[np.cos(a), np.sin(a)] + [0.12, 0.12]
    wall = np.c_[0.15 + 0.2 * t[:40], -0.05 + 0.1 * t[:40]]
    pts = np.r_[corner, cylinder, wall]
    return pts + rng.normal(0.0, noise, pts.shape)


def exhaustive_best(score):
    """The oracle: ``score`` at every pose of the +-6 cm (1 cm) x +-0.1 rad (0.02) grid; the
    best score and the first pose that reaches it."""
    best, arg = -np.inf, None
    for th in 0.02 * np.arange(-5, 6):
        for sx in range(-6, 7):
            for sy in range(-6, 7):
                pose = np.array([sx * 0.01, sy * 0.01, th])
                s = score(pose)
                if s > best + 1e-12:
                    best, arg = s, pose
    return best, arg


def wall_arc(start, stop, n, radius=1.5):
    a = np.linspace(start, stop, n)
    return radius * np.c_[np.cos(a), np.sin(a)] - [radius, 0.0]


@pytest.mark.parametrize("truth", [(0.07, -0.04, 0.15), (-0.12, 0.09, -0.25), (0.0, 0.0, 0.0)])
def test_match_recovers_shift_and_rotation(truth):
    rng = np.random.default_rng(1)
    pts = submap(rng)
    ref = sm.Reference.build(pts)
    # The source is the same submap seen from the pose `truth` (in the reference frame).
    src = geometry.transform_points(geometry.inverse(truth), pts) + rng.normal(0, 0.002, pts.shape)
    r = sm.match(ref, src, search=sm.SearchOptions(search_xy=0.2, search_theta=0.3))
    assert np.hypot(*(r.pose[:2] - truth[:2])) < 0.004
    assert abs(geometry.wrap_angle(r.pose[2] - truth[2])) < 0.01
    assert r.overlap > 0.95
    assert r.score > 0.9
    assert r.ambiguity < 0.9
    assert np.all(r.sigmas < 0.05)


def test_search_with_a_far_initial_guess_finds_the_truth_inside_the_window():
    rng = np.random.default_rng(2)
    pts = submap(rng)
    ref = sm.Reference.build(pts)
    truth = np.array([0.05, 0.03, 0.1])
    src = geometry.transform_points(geometry.inverse(truth), pts)
    window = sm.SearchOptions(search_xy=0.25, search_theta=0.4)
    r = sm.match(ref, src, initial=(-0.1, 0.15, -0.15), search=window)
    assert np.hypot(*(r.pose[:2] - truth[:2])) < 0.004
    assert abs(r.pose[2] - truth[2]) < 0.01


def test_branch_and_bound_equals_exhaustive_search():
    rng = np.random.default_rng(3)
    pts = submap(rng, noise=0.004)
    ref = sm.Reference.build(pts, resolution=0.01)
    src = geometry.transform_points(geometry.inverse([0.031, -0.017, 0.08]), pts)[::3]
    free = rng.uniform(-0.2, 0.2, (40, 2))
    window = sm.SearchOptions(search_xy=0.06, search_theta=0.1, theta_step=0.02, levels=2)
    found = sm.correlative_search(ref, src, options=window, free_points=free)

    def score(pose):
        s = ref.likelihood(geometry.transform_points(pose, src)).mean()
        return s - 0.5 * ref.likelihood(geometry.transform_points(pose, free)).mean()

    best, arg = exhaustive_best(score)
    assert found.score == pytest.approx(best, abs=1e-9)
    np.testing.assert_allclose(found.pose, arg, atol=1e-9)
    assert found.n_evaluated < found.n_total


def test_featureless_circle_arc_is_ambiguous_and_degenerate_along_the_wall():
    ref = sm.Reference.build(wall_arc(-0.3, 0.3, 150))
    src = geometry.transform_points(geometry.inverse([0.02, 0.01, 0.05]), wall_arc(-0.1, 0.1, 50))
    r = sm.match(ref, src)
    assert r.ambiguity > 0.95
    # Well fixed across the wall (x here), free to slide along it (y, with the turn about the
    # arena's centre that keeps it on the circle).
    assert r.sigmas[0] < 0.05
    assert r.sigmas[1] > 0.3


def test_structured_submap_is_less_ambiguous_than_a_wall():
    rng = np.random.default_rng(4)
    pts = submap(rng)
    r = sm.match(sm.Reference.build(pts), pts)
    wall = sm.match(sm.Reference.build(wall_arc(-0.3, 0.3, 150)), wall_arc(-0.1, 0.1, 50))
    assert r.ambiguity < wall.ambiguity - 0.1


@pytest.mark.parametrize(
    "method, truth",
    [("point-to-line", (0.012, -0.008, 0.03)), ("point-to-point", (0.002, -0.001, 0.004))],
)
def test_icp_recovers_a_nearby_pose_exactly(method, truth):
    """Noise-free copy. Point-to-point gets stuck on wrong nearest-point pairs from farther
    away (from the point-to-line start it stops 2.6 mm, 0.013 rad off), so it starts closer."""
    pts = submap(np.random.default_rng(5), noise=0.0)
    ref = sm.Reference.build(pts)
    src = geometry.transform_points(geometry.inverse(truth), pts)
    out = sm.icp.icp(ref, src, initial=(0.0, 0.0, 0.0), method=method, max_iterations=50)
    np.testing.assert_allclose(out.pose, truth, atol=1e-6)
    assert out.converged and out.rms < 1e-6


def test_voxel_downsample_keeps_one_mean_point_per_cell():
    p = np.array([[0.001, 0.001], [0.003, 0.003], [0.5, 0.5], [0.0021, 0.0011]])
    out = sm.voxel_downsample(p, 0.01)
    np.testing.assert_allclose(out, [[0.0020333333, 0.0017], [0.5, 0.5]], atol=1e-9)


def test_bad_input_is_refused():
    with pytest.raises(TslamError, match="no points"):
        sm.Reference.build(np.zeros((0, 2)))
    ref = sm.Reference.build(np.array([[0.0, 0.0], [0.1, 0.0]]))
    with pytest.raises(TslamError, match="shape"):
        sm.match(ref, np.zeros((4, 3)))
    with pytest.raises(TslamError, match="finite"):
        sm.match(ref, np.array([[np.nan, 0.0]]))
    with pytest.raises(TslamError, match="ICP method"):
        sm.icp.icp(ref, np.array([[0.0, 0.0]]), method="nope")
    with pytest.raises(TslamError, match="needs a reference with seen"):
        sm.correlative_search(
            ref, np.array([[0.0, 0.0]]), options=sm.SearchOptions(region="observed")
        )
    with pytest.raises(TslamError, match="unknown region"):
        sm.correlative_search(ref, np.array([[0.0, 0.0]]), options=sm.SearchOptions(region="nope"))


def test_early_rejection_stops_after_the_search_and_keeps_its_result():
    rng = np.random.default_rng(4)
    pts = submap(rng)
    ref = sm.Reference.build(pts)
    src = geometry.transform_points(geometry.inverse([0.03, -0.02, 0.05]), pts)
    kw = dict(
        search=sm.SearchOptions(search_xy=0.1, search_theta=0.2),
        information=sm.InformationOptions(method="sampled"),
    )
    full = sm.match(ref, src, **kw)
    # below the threshold: the same search, then nothing (no ICP, no information)
    early = sm.match(ref, src, **kw, min_search_score=1.01)
    np.testing.assert_array_equal(early.search_pose, full.search_pose)
    assert early.search_score == full.search_score
    np.testing.assert_array_equal(early.pose, full.search_pose)
    assert early.icp_iterations == 0 and np.isnan(early.ambiguity)
    assert np.all(early.information == 0) and np.all(np.isinf(np.diag(early.covariance)))
    # above it: exactly the full match
    kept = sm.match(ref, src, **kw, min_search_score=full.search_score - 0.01)
    np.testing.assert_array_equal(kept.pose, full.pose)
    np.testing.assert_array_equal(kept.information, full.information)


def stepped_wall(x0, x1, step_at=0.15):
    """A straight wall (y = 0) from x0 to x1 every 5 mm with a 4 cm step at ``step_at``."""
    x = np.arange(x0, x1 + 1e-9, 0.005)
    y = np.where(x > step_at, 0.04, 0.0)
    return np.c_[x, y]


def test_observed_region_score_is_not_pulled_into_the_reference():
    """The source reaches 0.2 m past the end of the reference. Scored over all its contacts
    (those past the end read ~0) the best shift tucks it inside the reference; scored over the
    contacts inside what the reference observed, the truth (the identity) wins, to a cell."""
    ref_pts = stepped_wall(-0.2, 0.2)
    seen = np.c_[np.linspace(-0.2, 0.2, 41), np.full(41, 0.08)]  # swept free tips beside it
    src = stepped_wall(0.05, 0.35)
    kw = dict(search_xy=0.25, search_theta=0.02, theta_step=0.01, levels=3)
    plain = sm.correlative_search(
        sm.Reference.build(ref_pts, margin=0.3),
        src,
        options=sm.SearchOptions(**kw),
        runner_up=False,
    )
    ref = sm.Reference.build(ref_pts, margin=0.3, observed=seen, observed_radius=0.04)
    assert np.all(ref.observed(src[src[:, 0] < 0.2])) and not np.any(ref.observed(src[-5:]))
    found = sm.correlative_search(
        ref, src, options=sm.SearchOptions(**kw, region="observed"), runner_up=False
    )
    assert plain.pose[0] < -0.05  # the plain score tucks the source in
    assert abs(found.pose[0]) <= 0.01 + 1e-9  # no pull: within a cell of the truth
    assert abs(found.pose[1]) <= 0.01 + 1e-9 and abs(found.pose[2]) <= 0.01 + 1e-9


def test_observed_region_branch_and_bound_equals_exhaustive_search():
    rng = np.random.default_rng(4)
    pts = submap(rng, noise=0.004)
    seen = pts[pts[:, 0] < 0.1] + [0.0, 0.02]  # the reference observed only part of the scene
    ref = sm.Reference.build(pts[pts[:, 0] < 0.1], resolution=0.01, observed=seen)
    src = geometry.transform_points(geometry.inverse([0.031, -0.017, 0.08]), pts)[::3]
    free = rng.uniform(-0.2, 0.2, (40, 2))
    window = sm.SearchOptions(
        search_xy=0.06, search_theta=0.1, theta_step=0.02, levels=2, region="observed",
        min_observed=0.4,
    )  # fmt: skip
    found = sm.correlative_search(ref, src, options=window, free_points=free)

    def score(pose):
        moved = geometry.transform_points(pose, src)
        inside = ref.observed(moved)
        if inside.sum() < 0.4 * len(src):
            return -np.inf  # not a candidate
        s = ref.likelihood(moved[inside]).sum() / inside.sum()
        return s - 0.5 * ref.likelihood(geometry.transform_points(pose, free)).mean()

    best, arg = exhaustive_best(score)
    assert found.score == pytest.approx(best, abs=1e-9)
    np.testing.assert_allclose(found.pose, arg, atol=1e-9)
    assert found.n_evaluated < found.n_total


def test_option_groups_are_frozen_and_keep_the_old_keyword_defaults():
    """match()'s three groups replace its keywords; their defaults are the keywords' old ones
    (the touch front-end and the benchmarks rely on them)."""
    import dataclasses

    search, icp_options, information = (
        sm.SearchOptions(), sm.IcpOptions(), sm.InformationOptions()
    )  # fmt: skip
    with pytest.raises(dataclasses.FrozenInstanceError):
        search.search_xy = 1.0
    assert (search.search_xy, search.search_theta, search.theta_step, search.levels) == (
        0.2, 0.3, None, 4,
    )  # fmt: skip
    assert (search.free_weight, search.distinct_xy, search.distinct_theta) == (0.5, 0.05, 0.1)
    assert (search.region, search.min_observed) == ("all", 0.5)
    assert (icp_options.method, icp_options.max_distance, icp_options.iterations) == (
        "point-to-line", 0.04, 20,
    )  # fmt: skip
    assert (information.method, information.point_sigma, information.sample_step) == (
        "hessian", 0.02, 2,
    )  # fmt: skip
    assert information.min_sigma == (0.005,) * 3 and information.max_sigma == (1.0,) * 3
    assert information.independent_points is None
