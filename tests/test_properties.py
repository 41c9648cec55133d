"""Invariants checked on generated cases (hypothesis): the SE(2) group laws, the alignment's
refusal to reflect, resampling that keeps each particle's weight in expectation, and file
formats that read back what they write (docs/definitions.md sections 1, 5 and 7)."""

import math
import os

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from tslam import geometry, resampling
from tslam.logs.g2o import PoseGraphFile, read_g2o, write_g2o
from tslam.logs.relations import Relations, read_relations, write_relations
from tslam.logs.tum import read_tum, write_tum

# fewer examples under mutation testing (benchmarks/mutation/run.sh), where each mutant reruns these
EXAMPLES = int(os.environ.get("TSLAM_HYPOTHESIS_EXAMPLES", "60"))
FAST = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])

coordinate = st.floats(-50.0, 50.0, allow_nan=False, allow_infinity=False)
angle = st.floats(-math.pi, math.pi, exclude_max=True, allow_nan=False)
pose = st.tuples(coordinate, coordinate, angle).map(np.array)


def _same_pose(a, b, atol=1e-9):
    """Equal positions and equal headings on the circle."""
    np.testing.assert_allclose(a[..., :2], b[..., :2], atol=atol)
    np.testing.assert_allclose(geometry.wrap_angle(a[..., 2] - b[..., 2]), 0.0, atol=atol)


# ---------------------------------------------------------------- SE(2) group laws
@FAST
@given(pose, pose, pose)
def test_composition_is_associative(a, b, c):
    left = geometry.compose(geometry.compose(a, b), c)
    right = geometry.compose(a, geometry.compose(b, c))
    _same_pose(left, right, atol=1e-8)


@FAST
@given(pose)
def test_identity_and_inverse(a):
    zero = np.zeros(3)
    _same_pose(geometry.compose(a, zero), a)
    _same_pose(geometry.compose(zero, a), a)
    _same_pose(geometry.compose(a, geometry.inverse(a)), zero, atol=1e-8)
    _same_pose(geometry.compose(geometry.inverse(a), a), zero, atol=1e-8)
    _same_pose(geometry.inverse(geometry.inverse(a)), a, atol=1e-8)


@FAST
@given(pose, pose)
def test_ominus_undoes_compose_and_is_between(a, d):
    b = geometry.compose(a, d)
    _same_pose(geometry.ominus(b, a), d, atol=1e-8)
    _same_pose(geometry.compose(a, geometry.ominus(b, a)), b, atol=1e-8)
    np.testing.assert_array_equal(geometry.between(a, b), geometry.ominus(b, a))
    # b (-) a is a^-1 (+) b
    _same_pose(geometry.ominus(b, a), geometry.compose(geometry.inverse(a), b), atol=1e-8)


@FAST
@given(pose, pose)
def test_results_are_wrapped(a, b):
    for p in (geometry.compose(a, b), geometry.ominus(b, a), geometry.inverse(a)):
        assert -math.pi <= p[2] < math.pi


@FAST
@given(st.floats(-1e4, 1e4, allow_nan=False))
def test_wrap_angle_keeps_the_direction(x):
    w = float(geometry.wrap_angle(x))
    assert -math.pi <= w < math.pi
    assert abs(math.cos(w) - math.cos(x)) < 1e-9
    assert abs(math.sin(w) - math.sin(x)) < 1e-9


@FAST
@given(pose, st.lists(st.tuples(coordinate, coordinate), min_size=1, max_size=5))
def test_transform_points_is_composition_with_a_zero_heading(a, points):
    pts = np.array(points)
    as_poses = geometry.compose(a, np.c_[pts, np.zeros(len(pts))])
    np.testing.assert_allclose(geometry.transform_points(a, pts), as_poses[:, :2], atol=1e-9)


@FAST
@given(pose, hnp.arrays(float, (6, 3), elements=st.floats(-0.5, 0.5)))
def test_integrate_is_sequential_composition(start, increments):
    path = geometry.integrate(start, increments)
    p = start
    for k in range(len(increments)):
        p = geometry.compose(p, increments[k])
        _same_pose(path[k], p, atol=1e-9)


# ---------------------------------------------------------------- alignment never reflects
cloud = hnp.arrays(float, st.tuples(st.integers(3, 12), st.just(2)), elements=coordinate)


def _scatter_eigenvalues(points):
    c = points - points.mean(0)
    return np.linalg.eigvalsh(c.T @ c)


@FAST
@given(cloud, pose)
def test_alignment_recovers_a_rigid_motion(points, h):
    assume(_scatter_eigenvalues(points)[0] > 1e-3)
    target = geometry.transform_points(h, points)
    got = geometry.align_2d(points, target)
    np.testing.assert_allclose(geometry.transform_points(got, points), target, atol=1e-6)


@FAST
@given(cloud, angle)
def test_alignment_does_not_fit_a_mirror_image(points, axis):
    """Against its mirror image about any line, the best proper rigid fit leaves a squared
    error of 4 lambda_min (the smaller eigenvalue of the centred scatter): zero only for
    collinear points. A reflection would fit exactly."""
    c, s = math.cos(2 * axis), math.sin(2 * axis)
    mirror = points @ np.array([[c, s], [s, -c]]).T
    h = geometry.align_2d(points, mirror)
    residual = np.sum((geometry.transform_points(h, points) - mirror) ** 2)
    lam = _scatter_eigenvalues(points)
    scale = max(1.0, float(lam[1]))
    assert abs(residual - 4 * lam[0]) <= 1e-7 * scale


# ---------------------------------------------------------------- resampling, in expectation
class CommonUniform:
    """A generator whose every uniform draw is ``u``: averaging over a grid of ``u`` gives
    the exact expectation of anything linear in the draws' marginals (each draw uniform)."""

    def __init__(self, u):
        self.u = u

    def random(self, size=None):
        return self.u if size is None else np.full(size, self.u)


weights = hnp.arrays(
    float, st.integers(1, 20), elements=st.floats(0.0, 1.0, allow_nan=False)
).filter(lambda w: w.sum() > 1e-6)


@settings(max_examples=max(5, EXAMPLES // 3), deadline=None)
@given(weights)
def test_every_scheme_copies_each_particle_n_w_times_in_expectation(w):
    n, grid = len(w), 1000
    target = n * w / w.sum()
    for scheme in (
        resampling.low_variance_resample,
        resampling.stratified_resample,
        resampling.multinomial_resample,
        resampling.residual_resample,
    ):
        copies = np.zeros(n)
        for k in range(grid):
            idx = scheme(w, CommonUniform((k + 0.5) / grid))
            assert len(idx) == n and np.all(np.diff(idx) >= 0)
            copies += np.bincount(idx, minlength=n)
        # a step function of u with at most two jumps of n, integrated by the midpoint rule
        np.testing.assert_allclose(
            copies / grid, target, atol=2 * n / grid + 1e-9, err_msg=str(scheme)
        )


@FAST
@given(weights, st.floats(0.0, 1.0, exclude_max=True))
def test_low_variance_copies_are_floor_or_ceil_of_n_w(w, u):
    n = len(w)
    copies = np.bincount(resampling.low_variance_resample(w, CommonUniform(u)), minlength=n)
    nw = n * w / w.sum()
    assert np.all(copies >= np.floor(nw - 1e-9)) and np.all(copies <= np.ceil(nw + 1e-9))


# ---------------------------------------------------------------- files read back what they write
times = hnp.arrays(float, st.integers(1, 8), elements=st.floats(0.0, 1e9, allow_nan=False))


@FAST
@given(times, st.data())
def test_tum_round_trip(tmp_path_factory, t, data):
    poses = data.draw(hnp.arrays(float, (len(t), 3), elements=st.floats(-1e3, 1e3)))
    poses[:, 2] = geometry.wrap_angle(poses[:, 2])
    path = write_tum(tmp_path_factory.mktemp("tum") / "p.tum", t, poses)
    t2, p2 = read_tum(path)
    np.testing.assert_array_equal(t2, t)
    np.testing.assert_array_equal(p2[:, :2], poses[:, :2])
    # the heading goes through a quaternion: the same angle to rounding
    np.testing.assert_allclose(geometry.wrap_angle(p2[:, 2] - poses[:, 2]), 0.0, atol=1e-12)


@FAST
@given(times, st.data())
def test_relations_round_trip(tmp_path_factory, t1, data):
    t2 = data.draw(hnp.arrays(float, len(t1), elements=st.floats(0.0, 1e9)))
    delta = data.draw(hnp.arrays(float, (len(t1), 3), elements=st.floats(-1e3, 1e3)))
    rel = Relations(t1, t2, delta)
    back = read_relations(write_relations(tmp_path_factory.mktemp("rel") / "r.relations", rel))
    np.testing.assert_array_equal(back.t1, rel.t1)
    np.testing.assert_array_equal(back.t2, rel.t2)
    np.testing.assert_array_equal(back.delta[:, :2], rel.delta[:, :2])
    # the yaw is wrapped again on reading: the same angle to rounding
    np.testing.assert_allclose(
        geometry.wrap_angle(back.delta[:, 2] - rel.delta[:, 2]), 0, atol=1e-12
    )


@FAST
@given(st.integers(2, 6), st.data())
def test_g2o_round_trip(tmp_path_factory, n, data):
    poses = data.draw(hnp.arrays(float, (n, 3), elements=st.floats(-1e3, 1e3)))
    poses[:, 2] = geometry.wrap_angle(poses[:, 2])
    edges = np.c_[np.arange(n - 1), np.arange(1, n)]
    z = data.draw(hnp.arrays(float, (n - 1, 3), elements=st.floats(-10, 10)))
    z[:, 2] = geometry.wrap_angle(z[:, 2])
    diag = data.draw(hnp.arrays(float, (n - 1, 3), elements=st.floats(0.1, 1e4)))
    info = np.stack([np.diag(d) for d in diag])
    info[:, 0, 1] = info[:, 1, 0] = 0.01
    graph = PoseGraphFile(np.arange(n), poses, edges, z, info)
    back = read_g2o(write_g2o(graph, tmp_path_factory.mktemp("g2o") / "g.g2o"))
    np.testing.assert_array_equal(back.ids, graph.ids)
    np.testing.assert_array_equal(back.edges, graph.edges)
    for got, put in ((back.poses, graph.poses), (back.measurements, graph.measurements)):
        np.testing.assert_array_equal(got[:, :2], put[:, :2])
        np.testing.assert_allclose(geometry.wrap_angle(got[:, 2] - put[:, 2]), 0, atol=1e-12)
    np.testing.assert_array_equal(back.information, graph.information)
