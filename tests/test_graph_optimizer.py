"""The pose-graph optimiser: known answers (a closed loop, a linear weighted mean, SE-Sync's
optima), iSAM2 against batch LM, outlier rejection with a known truth, and ``tslam graph``."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tslam import geometry
from tslam.backends.graph_optimizer import (
    IncrementalOptimizer,
    PoseGraphOptimizer,
    isotropic_weights,
    sesync_cost,
)
from tslam.backends.loop_consistency import consistent_loop_closures
from tslam.errors import TslamError, UsageError
from tslam.graph_file import optimize_g2o_file
from tslam.logs.g2o import (
    PoseGraphFile,
    first_vertices,
    read_g2o,
    with_false_loop_closures,
    write_g2o,
)

REPO = Path(__file__).resolve().parents[1]
POSEGRAPH = REPO / "datasets" / "posegraph"
OLSON = POSEGRAPH / "manhattan_ground_truth"


def _square_loop(n_side=5):
    """Poses around a 4 x 4 m square, one metre apart, facing along the path."""
    poses = []
    heading = 0.0
    xy = np.zeros(2)
    for _side in range(4):
        for _ in range(n_side):
            poses.append([xy[0], xy[1], heading])
            xy = xy + 4.0 / n_side * np.array([np.cos(heading), np.sin(heading)])
        heading = geometry.wrap_angle(heading + np.pi / 2)
    return np.array(poses)


def _loop_optimizer(
    truth, initial, sigmas=(0.05, 0.05, 0.01), closures=((0, -1),), known_odometry=False
):
    opt = PoseGraphOptimizer()
    for k, p in enumerate(initial):
        opt.add_variable(k, p)
    opt.add_prior(0, truth[0])
    n = len(truth)
    for k in range(1, n):
        z = geometry.between(truth[k - 1], truth[k])
        opt.add_factor(k - 1, k, z, sigmas=sigmas, known_inlier=known_odometry)
    for i, j in closures:
        i, j = i % n, j % n
        opt.add_factor(i, j, geometry.between(truth[i], truth[j]), sigmas=sigmas)
    return opt


def test_loop_with_exact_closure_recovers_the_truth():
    truth = _square_loop()
    rng = np.random.default_rng(1)
    # initial values: dead reckoning with a heading drift, far from the truth
    steps = geometry.between(truth[:-1], truth[1:])
    steps[:, 2] += 0.05
    initial = geometry.integrate(truth[0], np.vstack([np.zeros(3), steps]))
    initial[:, :2] += rng.normal(0, 0.3, initial[:, :2].shape)
    assert np.abs(initial[:, :2] - truth[:, :2]).max() > 1.0
    opt = _loop_optimizer(truth, initial)
    result = opt.optimize("lm")
    keys, est = opt.estimates()
    assert np.array_equal(keys, np.arange(len(truth)))
    np.testing.assert_allclose(est[:, :2], truth[:, :2], atol=1e-6)
    np.testing.assert_allclose(geometry.wrap_angle(est[:, 2] - truth[:, 2]), 0, atol=1e-6)
    assert result.error < 1e-10 and result.method == "lm"
    assert np.all(result.weights == 1) and result.outer_iterations == 0


def test_linear_case_is_the_weighted_mean():
    """Two measurements of the same displacement along x (no rotation): the optimum is their
    inverse-variance weighted mean, and the error is half the weighted squared misfit."""
    opt = PoseGraphOptimizer()
    opt.add_variable(0, [0, 0, 0])
    opt.add_variable(1, [0.5, 0.3, 0.2])
    opt.add_prior(0, [0, 0, 0])
    s1, s2 = 0.1, 0.2
    opt.add_factor(0, 1, [1.0, 0, 0], sigmas=[s1, s1, 0.01])
    info = np.diag([1 / s2**2, 1 / s2**2, 1e4])
    opt.add_factor(0, 1, [1.3, 0, 0], information=info)
    result = opt.optimize("lm")
    w1, w2 = 1 / s1**2, 1 / s2**2
    mean = (w1 * 1.0 + w2 * 1.3) / (w1 + w2)
    np.testing.assert_allclose(opt.estimate(1), [mean, 0, 0], atol=1e-9)
    expected = 0.5 * (w1 * (mean - 1.0) ** 2 + w2 * (mean - 1.3) ** 2)
    assert result.error == pytest.approx(expected, rel=1e-6)


def test_bad_input_is_refused():
    opt = PoseGraphOptimizer()
    opt.add_variable(0, [0, 0, 0])
    with pytest.raises(TslamError, match="already exists"):
        opt.add_variable(0, [0, 0, 0])
    with pytest.raises(TslamError, match="exactly one of sigmas and information"):
        opt.add_factor(0, 1, [1, 0, 0])
    with pytest.raises(TslamError, match="positive and finite"):
        opt.add_factor(0, 1, [1, 0, 0], sigmas=[0.1, 0, 0.1])
    with pytest.raises(UsageError, match="unknown robust kernel"):
        opt.add_factor(0, 1, [1, 0, 0], sigmas=[0.1] * 3, robust="nope")
    with pytest.raises(UsageError, match="unknown optimisation method"):
        opt.optimize("newton")


def test_gnc_rejects_a_gross_outlier_and_lm_does_not():
    truth = _square_loop()
    n = len(truth)  # factors: prior, n - 1 odometry, 2 true closures, the outlier
    bad = (3, 12)
    for method in ("lm", "gnc", "gnc-gtsam"):
        # odometry known inliers, as a front end would mark them
        opt = _loop_optimizer(truth, truth + 0.05, closures=((0, -1), (2, 9)), known_odometry=True)
        index = opt.add_factor(bad[0], bad[1], [5.0, -3.0, 2.0], sigmas=(0.05, 0.05, 0.01))
        result = opt.optimize(method)
        err = np.abs(opt.estimates()[1][:, :2] - truth[:, :2]).max()
        if method == "lm":
            assert err > 0.5
        else:
            assert err < 1e-5, method
            assert result.weights[index] < 0.5
            assert np.sum(result.weights < 0.5) == 1 and result.weights.shape == (n + 3,)
            assert result.outer_iterations > 0 or method == "gnc-gtsam"


def test_isotropic_weights_and_sesync_cost_known_values():
    info = np.diag([4.0, 1.0, 9.0])
    info[0, 1] = info[1, 0] = 1.0
    tau, kappa = isotropic_weights(info[None])
    assert tau[0] == pytest.approx(2.0 / np.trace(np.linalg.inv(info[:2, :2])))
    assert kappa[0] == 9.0
    # one edge: R_i = I, R_j = rotation by 0.3, measured rotation 0.1, translation misfit (1, 2)
    pi, pj = np.array([[0.0, 0.0, 0.0]]), np.array([[2.0, 3.0, 0.3]])
    z = np.array([[1.0, 1.0, 0.1]])
    rot = np.sum((geometry.rotation_matrix(0.3) - geometry.rotation_matrix(0.1)) ** 2)
    assert rot == pytest.approx(8 * np.sin(0.1) ** 2)  # ||R(a) - R(b)||_F^2 = 8 sin^2((a-b)/2)
    f = sesync_cost(pi, pj, z, tau, kappa)
    assert f == pytest.approx(9.0 * rot + tau[0] * 5.0)
    # zero at the truth of exact measurements
    truth = _square_loop()
    z = geometry.between(truth[:-1], truth[1:])
    assert sesync_cost(truth[:-1], truth[1:], z, np.ones(len(z)), np.ones(len(z))) < 1e-20


def test_isam2_incremental_equals_batch_lm():
    """iSAM2 fed one pose at a time (odometry, then that pose's loop closures) ends at the
    batch LM optimum of the same graph (Olson's Manhattan, first 400 poses)."""
    g = first_vertices(read_g2o(OLSON / "manhattanOlson3500.g2o.bz2"), 400)
    # relinearise every variable that moved by more than 1e-5: iSAM2 is then exact to ~1e-6
    # (with the default 0.01, the result differs from the batch optimum by ~1 mm)
    isam = IncrementalOptimizer(relinearize_threshold=1e-5)
    batch = PoseGraphOptimizer()
    isam.add_variable(0, g.poses[0])
    isam.add_prior(0, g.poses[0])
    isam.update()
    later = g.edges.max(axis=1)
    estimate = {0: g.poses[0]}
    for k in range(1, g.n_poses):
        odo = np.flatnonzero((g.edges[:, 0] == k - 1) & (g.edges[:, 1] == k))[0]
        estimate[k] = geometry.compose(isam.estimate(k - 1), g.measurements[odo])
        isam.add_variable(k, estimate[k])
        for e in np.flatnonzero(later == k):
            i, j = g.edges[e]
            isam.add_factor(int(i), int(j), g.measurements[e], information=g.information[e])
        isam.update()
    isam.update(extra_iterations=5)
    for k, p in enumerate(g.poses):
        batch.add_variable(k, p)
    batch.add_prior(0, g.poses[0])
    for (i, j), z, info in zip(g.edges, g.measurements, g.information, strict=True):
        batch.add_factor(int(i), int(j), z, information=info)
    batch.optimize("lm")
    keys, poses = batch.estimates()
    inc = isam.estimates(keys)
    assert np.abs(inc[:, :2] - poses[:, :2]).max() < 1e-4
    assert np.abs(geometry.wrap_angle(inc[:, 2] - poses[:, 2])).max() < 1e-5
    cov = isam.marginal_covariance(int(keys[-1]))
    assert cov.shape == (3, 3) and np.all(np.linalg.eigvalsh(cov) > 0)


@pytest.mark.parametrize("name, f_star", [("CSAIL", 31.70), ("intel", 52.35)])
def test_reaches_sesync_optimum_with_isotropic_weights(name, f_star):
    out = optimize_g2o_file(POSEGRAPH / f"{name}.g2o.bz2", isotropic=True)
    assert abs(out["cost"] - f_star) / f_star < 1e-3
    # chi2 is the small-angle form of the same objective
    assert out["chi2"] == pytest.approx(out["cost"], rel=1e-4)
    assert out["n_outliers"] == 0 and out["initial"] == "lago"


def test_full_information_optimum_is_a_different_point():
    iso = optimize_g2o_file(POSEGRAPH / "CSAIL.g2o.bz2", isotropic=True)
    full = optimize_g2o_file(POSEGRAPH / "CSAIL.g2o.bz2", isotropic=False)
    # the isotropic optimum minimises the SE-Sync cost, so the full-information one costs more
    assert full["cost"] > iso["cost"] * (1 + 1e-4)


def _ate(poses, truth):
    h = geometry.align_2d(poses[:, :2], truth[:, :2])
    aligned = geometry.apply_alignment(h, poses)
    return float(np.sqrt(np.mean(np.sum((aligned[:, :2] - truth[:, :2]) ** 2, axis=1))))


@pytest.fixture(scope="module")
def olson_small(tmp_path_factory):
    """Olson's Manhattan, first 500 poses, with 10 % false loop closures (seed 0)."""
    g = first_vertices(read_g2o(OLSON / "manhattanOlson3500.g2o.bz2"), 500)
    truth = np.loadtxt(OLSON / "manhattanOlson3500_nodes_groundTruth.dat.bz2")[:500]
    bad, is_false = with_false_loop_closures(g, 0.1, seed=0)
    folder = tmp_path_factory.mktemp("olson")
    return {
        "clean": write_g2o(g, folder / "clean.g2o"),
        "bad": write_g2o(bad, folder / "bad.g2o"),
        "truth": truth,
        "is_false": is_false,
        "graph": bad,
    }


def test_false_loop_closures_are_random_but_reproducible(olson_small):
    g = olson_small["graph"]
    again, is_false = with_false_loop_closures(
        first_vertices(read_g2o(OLSON / "manhattanOlson3500.g2o.bz2"), 500), 0.1, seed=0
    )
    assert np.array_equal(again.edges, g.edges) and np.array_equal(
        is_false, olson_small["is_false"]
    )
    n_false = int(is_false.sum())
    assert n_false == round(0.1 * (g.n_edges - n_false))
    false_edges = g.edges[is_false]
    assert np.all(false_edges[:, 1] - false_edges[:, 0] > 1)


def test_consistency_check_finds_exactly_the_false_closures(olson_small):
    g = olson_small["graph"]
    accepted, _, info = consistent_loop_closures(
        g.ids, g.edges, g.measurements, g.information, g.poses[0]
    )
    assert np.array_equal(accepted, ~olson_small["is_false"])
    assert info["supported"] < info["accepted"]  # the innovation test brought some back


def test_robust_step_matches_clean_ate_and_plain_lm_does_not(olson_small, tmp_path):
    truth = olson_small["truth"]
    ate = {}
    for label, path, robust in [
        ("clean", olson_small["clean"], "none"),
        ("robust", olson_small["bad"], "gnc"),
        ("plain", olson_small["bad"], "none"),
    ]:
        out = optimize_g2o_file(path, robust=robust, out=tmp_path / f"{label}.tum")
        from tslam.logs.tum import read_tum

        _, poses = read_tum(tmp_path / f"{label}.tum")
        ate[label] = _ate(poses, truth)
        if label == "robust":
            assert out["n_outliers"] == int(olson_small["is_false"].sum())
    assert ate["robust"] <= 1.1 * ate["clean"]
    assert ate["plain"] > 3 * ate["clean"]


def _tslam(*args):
    return subprocess.run(
        [sys.executable, "-m", "tslam.cli", *map(str, args)], capture_output=True, text=True
    )


def test_cli_graph_json(tmp_path):
    truth = _square_loop()
    n = len(truth)
    edges = np.array([(k, k + 1) for k in range(n - 1)] + [(0, n - 1)])
    z = geometry.between(truth[edges[:, 0]], truth[edges[:, 1]])
    info = np.repeat(np.diag([100.0, 100.0, 400.0])[None], len(edges), 0)
    start = truth + np.random.default_rng(0).normal(0, 0.1, truth.shape)
    g = PoseGraphFile(np.arange(n), start, edges, z, info)
    path = write_g2o(g, tmp_path / "loop.g2o.gz")
    out = _tslam("graph", path, "--isotropic", "--json", "--out", tmp_path / "p.tum")
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    expected = {"cost", "chi2", "iterations", "time_s", "n_poses", "n_edges", "n_outliers"}
    assert expected <= set(report)
    assert report["n_poses"] == n and report["n_edges"] == n
    assert report["cost"] < 1e-12 and report["chi2"] < 1e-12
    assert report["iterations"] >= 1 and report["time_s"] > 0
    from tslam.logs.tum import read_tum

    t, poses = read_tum(tmp_path / "p.tum")
    assert np.array_equal(t, np.arange(n))
    # the gauge is the first vertex at its file pose: the loop's shape is the truth's
    rel = geometry.between(poses[:-1], poses[1:])
    np.testing.assert_allclose(rel, z[:-1], atol=1e-6)


def test_cli_graph_malformed_file(tmp_path):
    path = tmp_path / "bad.g2o"
    path.write_text("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0\n")
    out = _tslam("graph", path, "--json")
    assert out.returncode == 1
    assert f"{path}:3: EDGE_SE2 needs 11 fields" in out.stderr
    assert out.stdout == ""


def test_lago_failing_on_a_connected_graph_falls_back_to_odometry(tmp_path):
    """gtsam's LAGO raises std::map::at on this connected graph (chains 0-1-2 and 3-...-7
    joined by a loop edge 0-7); the odometry initialisation takes over and says so."""
    lines = [f"VERTEX_SE2 {i} {i} 0 0" for i in range(8)]
    info = "1 0 0 1 0 1"
    edges = [(0, 1), (1, 2), (3, 4), (4, 5), (5, 6), (6, 7)]
    lines += [f"EDGE_SE2 {i} {j} 1 0 0 {info}" for i, j in edges]
    lines.append(f"EDGE_SE2 0 7 7 0 0 {info}")
    path = tmp_path / "lago.g2o"
    path.write_text("\n".join(lines) + "\n")
    out = optimize_g2o_file(path)
    assert out["initial"] == "odometry"
    assert out["chi2"] == pytest.approx(0.0, abs=1e-9)


def test_isam2_by_cholesky_goes_on_by_qr_where_it_meets_an_indeterminate_system():
    """A straight unclosed chain with 0.02 rad of heading noise a step stops Cholesky's iSAM2
    ("Indeterminate linear system") within 720 steps; the optimiser rebuilds itself by QR and
    ends where QR alone ends, estimates and marginals alike."""
    from tslam.backends.graph_optimizer import IncrementalOptimizer

    def chain(factorization):
        opt = IncrementalOptimizer(factorization=factorization)
        opt.add_variable(0, np.zeros(3))
        opt.add_prior(0, np.zeros(3))
        for i in range(1, 1000):
            opt.add_variable(i, [0.2 * i, 0.0, 0.0])
            opt.add_factor(i - 1, i, [0.2, 0.0, 0.0], sigmas=[0.005, 0.005, 0.02])
            if i % 40 == 0:
                opt.update()
        opt.update()
        return opt

    cholesky, qr = chain("cholesky"), chain("qr")
    assert cholesky.factorization == "qr"
    np.testing.assert_allclose(cholesky.estimates(), qr.estimates(), atol=1e-9)
    np.testing.assert_allclose(
        cholesky.marginal_covariance(999), qr.marginal_covariance(999), rtol=1e-6
    )
    # dead reckoning's variance along the chain: the heading noise swings the far end
    assert qr.marginal_covariance(999)[2, 2] == pytest.approx(999 * 0.02**2, rel=1e-6)


def test_relative_covariance_is_the_marginal_with_the_gauge_moved_to_its_first_pose():
    """iSAM2's relative covariance of two poses (from their joint marginal, prior far off on
    pose 0) against an independent answer: gtsam's batch Marginals of the same factors with
    the prior moved onto the first pose of the pair, where that pose is known and the other's
    marginal is the relative covariance itself. A loop closure correlates the two."""
    import gtsam

    rng = np.random.default_rng(3)
    n = 8
    steps = np.column_stack(
        [np.full(n - 1, 0.5), rng.normal(0, 0.05, n - 1), rng.normal(0.3, 0.1, n - 1)]
    )
    poses = [np.zeros(3)]
    for z in steps:
        poses.append(geometry.compose(poses[-1], z))
    sig_odo, sig_loop = np.array([0.05, 0.03, 0.02]), np.array([0.02, 0.02, 0.01])
    loop_z = geometry.ominus(poses[7], poses[1])
    isam = IncrementalOptimizer()
    for k, p in enumerate(poses):
        isam.add_variable(k, p)
    isam.add_prior(0, poses[0], sigmas=(0.5, 0.5, 0.2))  # far off: the marginals are wide
    for k, z in enumerate(steps):
        isam.add_factor(k, k + 1, z, sigmas=sig_odo)
    isam.add_factor(1, 7, loop_z, sigmas=sig_loop)
    isam.update()

    def pose2(p):
        return gtsam.Pose2(float(p[0]), float(p[1]), float(p[2]))

    for i, j in [(2, 5), (1, 7), (3, 3 + 3)]:
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        for k, p in enumerate(poses):
            values.insert(k, pose2(p))
        graph.add(
            gtsam.PriorFactorPose2(i, pose2(poses[i]), gtsam.noiseModel.Isotropic.Sigma(3, 1e-7))
        )
        for k, z in enumerate(steps):
            graph.add(
                gtsam.BetweenFactorPose2(
                    k, k + 1, pose2(z), gtsam.noiseModel.Diagonal.Sigmas(sig_odo)
                )
            )
        graph.add(
            gtsam.BetweenFactorPose2(
                1, 7, pose2(loop_z), gtsam.noiseModel.Diagonal.Sigmas(sig_loop)
            )
        )
        expected = gtsam.Marginals(graph, values).marginalCovariance(j)
        got = isam.relative_covariance(i, j)
        np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-10)
        # the marginals' sum (their correlation ignored) is far wider
        assert np.trace(isam.marginal_covariance(i) + isam.marginal_covariance(j)) > 10 * np.trace(
            expected
        )
