import logging

import numpy as np
import pytest

from tslam import geometry, grid, sources
from tslam.backends.base import RunContext, Step, make_backend
from tslam.backends.particle_filter import (
    ParticleFilter,
    contact_directions,
    regularise,
    shaft_points,
    spread_about,
    weighted_mean_pose,
)
from tslam.backends.pf_reference import ReferenceParticleFilter
from tslam.errors import TslamError, UsageError
from tslam.robot.simulator import simulate
from tslam.sensors.laser import LaserScan

# a small map keeps the reference (whole dense maps per particle) quick
SMALL = {"extent_m": 3.2, "resolution_m": 0.025, "tile_cells": 8}


@pytest.fixture(scope="module")
def short_log():
    return simulate(n_whisks=60, seed=3)


@pytest.fixture(scope="module")
def long_log():
    return simulate(n_whisks=300, seed=4)


def run_pair(log, lam, steps, **settings):
    src = sources.open_source(log, lam)
    fast = ParticleFilter(src.context, np.random.default_rng(5), **settings)
    ref = ReferenceParticleFilter(src.context, np.random.default_rng(5), **settings)
    for k, st in enumerate(src.steps()):
        if k == steps:
            break
        yield k, fast, ref, fast.step(st), ref.step(st)


@pytest.mark.parametrize(
    "settings",
    [
        {"n_particles": 12},
        {"n_particles": 9, "resample": "neff", "blob_side": "beyond", "output": "mean"},
        {"n_particles": 11, "likelihood_gain": 0.3},
        {
            "n_particles": 7,
            "free_weight": 1.0,
            "p_miss": 0.05,
            "free_reward": "penalty-only",
            "fuse_order": "contacts-first",
        },
        {
            "n_particles": 8,
            "likelihood_floor": 0.05,
            "p_prior": 0.05,
            "blob_side": "ahead",
            "free_weight": 0.5,
        },
        {"n_particles": 10, "mode": "localisation", "contact_point": "deflection"},
        {"n_particles": 6, "mode": "localisation", "solid_depth_m": 0.1, "p_miss": 0.1},
        {
            "n_particles": 6,
            "mode": "localisation",
            "localisation_model": "clearance",
            "clearance_resolution_m": 0.01,
            "free_weight": 0.3,
            "likelihood_gain": 0.5,
        },
        {
            "n_particles": 5,
            "mode": "localisation",
            "localisation_model": "clearance",
            "clearance_resolution_m": 0.01,
            "contact_floor": 0.0,
            "free_floor": 0.0,
            "shaft_fractions": (0.5, 1.0),
            "likelihood_gain": 0.1,
        },
        {
            "n_particles": 5,
            "mode": "localisation",
            "localisation_model": "clearance",
            "clearance_resolution_m": 0.01,
            "pressed_deg": 0.0,
            "likelihood_gain": 0.2,
        },
        {
            "n_particles": 5,
            "mode": "localisation",
            "localisation_model": "clearance",
            "clearance_resolution_m": 0.01,
            "proposal_samples": 3,
            "likelihood_gain": 0.5,
            "resample": "neff",
            "output": "mean",
        },
        {
            "n_particles": 6,
            "mode": "localisation",
            "localisation_model": "clearance",
            "clearance_resolution_m": 0.01,
            "likelihood_gain": 0.5,
            "resample": "neff",
            "regularise_bandwidth": 0.3,
        },
        {
            "n_particles": 5,
            "mode": "localisation",
            "localisation_model": "clearance",
            "clearance_resolution_m": 0.01,
            "tabulate_free_term": False,
            "free_weight": 1.0,
        },
        {"n_particles": 8, "regularise_bandwidth": 0.5},
    ],
)
def test_fast_filter_agrees_with_reference(short_log, settings):
    n_resampled, spread = 0, 0.0
    for k, fast, ref, pf, pr in run_pair(short_log, 1.0, 40, **SMALL, **settings):
        np.testing.assert_allclose(fast.poses, ref.poses, atol=1e-12, err_msg=f"step {k}")
        np.testing.assert_allclose(pf, pr, atol=1e-12)
        np.testing.assert_allclose(fast.last_weights, ref.last_weights, rtol=1e-9, atol=1e-300)
        # the cloud's second moment about the output, which the harness records as its NEES
        np.testing.assert_allclose(fast.covariance(), ref.covariance(), rtol=1e-9, atol=1e-15)
        spread = max(spread, float(np.trace(ref.covariance())))
        if ref.last_indexes is None:
            assert fast.last_indexes is None
        else:
            n_resampled += 1
            np.testing.assert_array_equal(fast.last_indexes, ref.last_indexes)
        assert fast.best == ref.best
        if k % 8 == 0:
            for i in range(fast.n):
                np.testing.assert_array_equal(fast.grids.dense(i), ref.maps[i], f"step {k} map {i}")
            fast.grids.check()
    assert n_resampled > 0 and spread > 0
    np.testing.assert_array_equal(fast.map().probability, ref.map().probability)
    # The smoothed output: the final best particle's ancestry (fast: backtracked through the
    # stored resampling indexes) against its whole path (reference: copied at each resampling).
    np.testing.assert_allclose(fast.smoothed(), ref.smoothed(), atol=1e-5)


def test_smoothed_path_is_the_final_particles_ancestry(short_log):
    src = sources.open_source(short_log, 1.0)
    pf = ParticleFilter(src.context, np.random.default_rng(2), n_particles=20, **SMALL)
    out = np.array([pf.step(st) for st in src.steps()])
    path = pf.smoothed()
    assert path.shape == out.shape
    np.testing.assert_allclose(path[0], src.context.initial_pose, atol=1e-6)
    np.testing.assert_allclose(path[-1], out[-1], atol=1e-5)  # where the output ends
    # Consecutive poses of one particle differ by the input odometry plus its own noise only:
    # the path never jumps between particles, unlike the per-step output.
    steps = list(src.steps())
    noise = np.array(
        [
            (geometry.ominus(path[n], path[n - 1]) - steps[n].odometry) / steps[n].odometry_sigma
            for n in range(1, len(path))
        ]
    )
    assert np.abs(noise).max() < 6.0
    jumps = np.array(
        [
            (geometry.ominus(out[n], out[n - 1]) - steps[n].odometry) / steps[n].odometry_sigma
            for n in range(1, len(out))
        ]
    )
    assert np.abs(jumps).max() > 6.0  # the per-step output does jump on this log
    off = ParticleFilter(
        src.context, np.random.default_rng(2), n_particles=5, smoothed_output=False
    )
    off.step(steps[0])
    assert off.smoothed() is None


def test_mapping_mode_runs_one_particle_along_the_input(short_log):
    last = None
    for last in run_pair(short_log, 0.0, 30, mode="mapping", **SMALL):
        np.testing.assert_array_equal(last[3], last[4])
    _, fast, ref, pf, _ = last
    assert fast.n == 1
    np.testing.assert_array_equal(fast.grids.dense(0), ref.maps[0])
    src = sources.open_source(short_log, 0.0)
    np.testing.assert_allclose(pf, src.ground_truth[29], atol=1e-9)


def run_filter(log, lam, seed=0, **settings):
    src = sources.open_source(log, lam)
    pf = ParticleFilter(src.context, np.random.default_rng(seed), **settings)
    return src, pf, np.array([pf.step(st) for st in src.steps()])


def test_same_seed_same_numbers_other_seed_other_numbers(short_log):
    _, _, a = run_filter(short_log, 1.0, seed=1, n_particles=20)
    _, _, b = run_filter(short_log, 1.0, seed=1, n_particles=20)
    _, _, c = run_filter(short_log, 1.0, seed=2, n_particles=20)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_first_output_is_the_initial_pose(short_log):
    src, _, poses = run_filter(short_log, 1.0, n_particles=10)
    np.testing.assert_array_equal(poses[0], src.ground_truth[0])


def test_mapping_only_darkens_surfaces_and_lightens_free_space(long_log):
    """The paper's mapping-only condition (lambda = 0): measured against the true geometry."""
    src, pf, _ = run_filter(long_log, 0.0, mode="mapping")
    m = pf.map()
    spec = pf.model.spec
    clearance = grid.rasterise_clearance(src.context.arena, spec)
    centres = spec.cell_centres().reshape(-1, 2)
    # only cells a whisker could have reached from the path count
    gt = src.ground_truth[:, :2]
    dist = np.empty(len(centres))
    for chunk in np.array_split(np.arange(len(centres)), 16):
        dist[chunk] = np.min(np.linalg.norm(centres[chunk, None, :] - gt[None], axis=2), axis=1)
    dist = dist.reshape(spec.ny, spec.nx)
    near_path = dist < 0.15
    surface = near_path & (np.abs(clearance) < 0.02)
    free = near_path & (clearance > 0.06)
    assert surface.sum() > 50 and free.sum() > 200
    prior = pf.settings.p_prior
    on_surface, in_free = m.probability[surface], m.probability[free]
    assert np.mean(on_surface) > prior + 0.2
    assert np.mean(in_free) < prior - 0.015
    # swept free space is lighter, and free space is rarely darker than the prior
    assert np.mean(in_free < prior - 0.03) > 0.2
    assert np.mean(in_free > prior + 0.03) < 0.05
    assert np.mean(on_surface > prior + 0.03) > 0.5
    # and beyond the whiskers' reach (0.16 m) plus a blob nothing was touched
    untouched = dist > 0.3
    np.testing.assert_allclose(m.probability[untouched], prior, atol=2e-3)


def test_localisation_keeps_track_on_a_short_log(long_log):
    """Given the true map, lambda = 1: the output stays near the truth (paper III-A; the
    10-seed check on the full log is benchmarks/bench_pf_accuracy.py)."""
    src, _, poses = run_filter(long_log, 1.0, n_particles=100, mode="localisation")
    # the map fixes the world frame, so errors are taken without alignment
    err = np.hypot(*(poses[:, :2] - src.ground_truth[:, :2]).T)
    err_in = np.hypot(*(src.input_poses[:, :2] - src.ground_truth[:, :2]).T)
    assert np.median(err) < 0.08
    assert np.median(err) < 0.5 * np.median(err_in)
    assert np.max(err) < 0.5  # no loss of track


def test_localisation_map_is_the_feathered_truth(long_log):
    src = sources.open_source(long_log, 1.0)
    pf = ParticleFilter(src.context, np.random.default_rng(0), mode="localisation", n_particles=2)
    m = pf.map()
    clearance = grid.rasterise_clearance(src.context.arena, pf.model.spec)
    inside = clearance < -0.06
    open_space = clearance > 0.06
    np.testing.assert_allclose(m.probability[inside], 0.9, atol=2e-3)
    np.testing.assert_allclose(m.probability[open_space], 0.1, atol=2e-3)


def test_settings_are_checked(short_log):
    ctx = sources.open_source(short_log, 1.0).context
    with pytest.raises(UsageError, match="mode"):
        make_backend("pf", {"mode": "slammy"}, ctx, np.random.default_rng(0))
    with pytest.raises(UsageError, match="no setting"):
        make_backend("pf", {"particles": 3}, ctx, np.random.default_rng(0))
    with pytest.raises(UsageError):
        make_backend("pf", {"p_prior": 0.001}, ctx, np.random.default_rng(0))
    with pytest.raises(UsageError, match="mode=localisation only"):
        make_backend("pf", {"localisation_model": "clearance"}, ctx, np.random.default_rng(0))
    with pytest.raises(UsageError, match="shaft_fractions"):
        make_backend(
            "pf", {"mode": "localisation", "shaft_fractions": (0.5, 1.2)}, ctx,
            np.random.default_rng(0),
        )  # fmt: skip
    bare = RunContext("whisker", np.zeros(3), 10, 1.0, np.ones(3) * 0.01)
    with pytest.raises(TslamError, match="localisation"):
        ParticleFilter(bare, np.random.default_rng(0), mode="localisation")


def test_non_finite_observations_are_refused():
    ctx = RunContext("laser", np.zeros(3), 2, 1.0, np.ones(3) * 0.01)
    pf = ParticleFilter(ctx, np.random.default_rng(0), n_particles=4)
    bad = Step(0, 0.0, np.zeros(3), np.ones(3) * 0.01, contacts=np.array([[np.nan, 0.0]]))
    with pytest.raises(TslamError, match="finite"):
        pf.step(bad)


def test_a_laser_like_step_with_hundreds_of_contacts():
    ctx = RunContext("laser", np.zeros(3), 3, 1.0, np.array([0.01, 0.01, 0.005]))
    pf = ParticleFilter(ctx, np.random.default_rng(0), n_particles=50, blob_side="beyond")
    a = np.linspace(-np.pi / 2, np.pi / 2, 361)
    scan = np.stack([1.5 * np.cos(a), 1.5 * np.sin(a)], -1)
    obs = LaserScan(np.full(361, 1.5), a, np.ones(361, bool), np.zeros(3), scan)
    for k in range(3):
        pose = pf.step(Step(k, float(k), np.zeros(3), ctx.odometry_sigma, scan, observation=obs))
        pf.grids.check()
    assert np.all(np.isfinite(pose))
    m = pf.map()
    ix, iy = pf.model.spec.cell_index(scan)
    assert np.mean(m.probability[iy, ix]) > 0.5


def test_contact_directions_point_from_the_whisker_base(short_log):
    src = sources.open_source(short_log, 1.0)
    st = next(s for s in src.steps() if len(s.contacts) > 2)
    d = contact_directions(st, len(st.contacts))
    np.testing.assert_allclose(np.hypot(d[:, 0], d[:, 1]), 1.0)
    bases = src.context.array.base[st.observation.contact, :2]
    along = np.einsum("ij,ij->i", st.contacts - bases, d)
    np.testing.assert_allclose(along, np.linalg.norm(st.contacts - bases, axis=1))


def test_ahead_directions_follow_the_sweep(short_log):
    src = sources.open_source(short_log, 1.0)
    st = next(s for s in src.steps() if len(s.contacts) > 2)
    d = contact_directions(st, len(st.contacts), "ahead")
    tips = st.observation.tips[st.observation.contact]
    step_dir = tips[:, -1] - tips[:, -2]
    moving = np.hypot(*step_dir.T) > 0
    np.testing.assert_allclose(
        d[moving], step_dir[moving] / np.hypot(*step_dir[moving].T)[:, None], atol=1e-12
    )


def test_diagnostics_report_storage(short_log):
    _, pf, _ = run_filter(short_log, 1.0, n_particles=30)
    d = pf.diagnostics()
    assert d["n_steps"] == 60 and d["n_resamples"] == 60
    assert 0 < d["map_storage_bytes"] <= d["map_storage_bytes_peak"] < d["map_unshared_bytes"]
    assert d["free_weight"] == 0.0  # the default resolved for SLAM


def test_the_free_weight_default_depends_on_the_mode():
    from tslam.backends.particle_filter import Settings, effective_free_weight

    assert effective_free_weight(Settings(mode="slam")) == 0.0
    assert effective_free_weight(Settings(mode="localisation")) == 1.0
    assert effective_free_weight(Settings(mode="slam", free_weight=0.5)) == 0.5


def test_mapping_warns_when_lambda_is_not_zero(short_log, caplog):
    src = sources.open_source(short_log, 1.0)
    with caplog.at_level(logging.WARNING):
        ParticleFilter(src.context, np.random.default_rng(0), mode="mapping")
    assert "lambda = 0" in caplog.text


def test_map_figure_is_written(short_log, tmp_path):
    from tslam.report.map_plot import save_map_figure

    src, pf, poses = run_filter(short_log, 1.0, n_particles=10, **SMALL)
    out = save_map_figure(
        tmp_path / "map.png", grid_map=pf.map(), arena=src.context.arena,
        ground_truth=src.ground_truth, estimate=poses, odometry=src.input_poses, align=True,
    )  # fmt: skip
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_contacts_from_deflection_recover_the_radial_distance(short_log):
    """The simulator bends a whisker by overshoot * l / r (times 10 % noise), so the moved
    contacts land near the true contacts, much nearer than the tips."""
    from tslam.backends.particle_filter import contacts_from_deflection

    src = sources.open_source(short_log, 1.0)
    moved, tips, true = [], [], []
    for k, st in enumerate(src.steps()):
        hit = st.observation.contact
        truth = short_log.contact_true[k][hit]
        ok = np.isfinite(truth[:, 0])
        c = contacts_from_deflection(st, st.contacts, np.radians(3.0))
        moved.append(c[ok]), tips.append(st.contacts[ok]), true.append(truth[ok])
    moved, tips, true = (np.concatenate(a) for a in (moved, tips, true))
    err_moved = np.median(np.linalg.norm(moved - true, axis=1))
    err_tip = np.mean(np.linalg.norm(tips - true, axis=1))
    assert err_moved < 0.5 * err_tip


def test_weighted_mean_pose_wraps_headings():
    from tslam.backends.particle_filter import weighted_mean_pose

    poses = np.array([[0.0, 0.0, np.pi - 0.1], [2.0, 4.0, -np.pi + 0.1]])
    np.testing.assert_allclose(weighted_mean_pose(poses, np.array([0.5, 0.5])), [1, 2, np.pi])


def heading_profile(log, settings, offsets):
    """At each whisk with 3 or more contacts, the head turned about its true position by
    ``offsets``: the offset of the highest likelihood under ``settings`` (localisation)."""
    from tslam.backends.particle_filter import free_group_size

    src = sources.open_source(log, 1.0)
    truth = src.ground_truth
    pf = ParticleFilter(
        src.context, np.random.default_rng(0), mode="localisation", n_particles=len(offsets),
        **settings,
    )  # fmt: skip
    m, best = pf.model, []
    for n, st in enumerate(src.steps()):
        if n == 0 or st.observation.contact.sum() < 3:
            continue
        pf.poses = np.repeat(truth[n][None], len(offsets), axis=0)
        pf.poses[:, 2] += offsets
        pf._trig = (np.cos(pf.poses[:, 2]), np.sin(pf.poses[:, 2]))
        if m.clearance is not None:
            ll = pf._clearance_log_likelihood(st)
        else:
            ll = pf.grids.log_likelihood(
                pf.poses, st.contacts, st.free, m.log_p, m.log_1mp, pf._trig,
                free_group_size(st), 0.0,
            )  # fmt: skip
        best.append(offsets[np.argmax(ll)])
    return np.abs(best)


def test_a_pressed_whiskers_sweep_lies_in_the_surface_and_a_free_one_does_not(long_log):
    """The premise of ``pressed_deg``: a touching whisker whose sweep barely turned touched from
    its start, so the samples the model would otherwise score as swept free lie at or in the
    surface at the true pose; those of the other touching whiskers lie in free space."""
    src = sources.open_source(long_log, 1.0)
    clearance = src.context.arena.clearance
    inside = {True: [], False: []}
    for n, st in enumerate(src.steps()):
        pts, _, pressed = shaft_points(st, np.linspace(0.1, 1.0, 10), 3.0)
        for w in np.flatnonzero(st.observation.contact):
            head = pts[w, :-1].reshape(-1, 2)  # every sample before the contact
            world = geometry.compose(
                np.broadcast_to(src.ground_truth[n], (len(head), 3)),
                np.c_[head, np.zeros(len(head))],
            )[:, :2]
            d = clearance(world).reshape(-1, 10).min(axis=1)  # per sample, along the shaft
            inside[bool(pressed[w])].append(np.mean(d < 0.002))
    assert len(inside[True]) > 100 and len(inside[False]) > 1000
    assert np.mean(inside[True]) > 0.8  # at or in the surface: not swept free
    assert np.mean(inside[False]) < 0.05


def test_a_pressed_contact_scores_a_gap_and_not_a_penetration(long_log):
    """With ``pressed_deg`` a pressed whisker's contact scores only a gap between its shaft and
    the surface (and its samples nothing). At the true pose, where such a shaft is in the
    surface, the setting never lowers the likelihood, leaves it unchanged at whisks without a
    pressed whisker, and raises it where there is one."""
    src = sources.open_source(long_log, 1.0)
    on, off = (
        ParticleFilter(
            src.context, np.random.default_rng(0), mode="localisation", n_particles=1,
            localisation_model="clearance", clearance_resolution_m=0.01, free_weight=1.0,
            pressed_deg=deg,
        )
        for deg in (3.0, 0.0)
    )  # fmt: skip
    gained, checked = [], 0
    for n, st in enumerate(src.steps()):
        if n == 0 or not st.observation.contact.any():
            continue
        _, _, pressed = shaft_points(st, (1.0,), 3.0)
        for pf in (on, off):
            pf.poses = src.ground_truth[n][None].copy()
        a, b = on._clearance_log_likelihood(st)[0], off._clearance_log_likelihood(st)[0]
        assert a >= b - 1e-9  # dropping terms that are log(<= 1) and clipping can only raise
        if pressed.any():
            gained.append(a - b)
        else:
            assert a == pytest.approx(b)  # no pressed whisker: the same model
            checked += 1
    assert checked > 50 and len(gained) > 50
    assert np.median(gained) > 5.0  # nats: the truth was penalised by its pressed whiskers


def test_the_clearance_model_finds_the_true_heading_where_the_feathered_map_does_not(long_log):
    """The paper's model puts a contact at the tip, beyond a corner that the shaft touches, and
    reads free tips beside surfaces in the feathered band: at the true position its best
    heading is off (measured: within 0.05 rad at 14 % of the whisks, median 0.15 rad). Scoring
    the shafts against the true geometry's distance finds it (70 %, median 0)."""
    offsets = np.linspace(-0.3, 0.3, 13)
    feathered = heading_profile(long_log, {}, offsets)
    clearance = heading_profile(
        long_log,
        {"localisation_model": "clearance", "free_weight": 0.05, "clearance_resolution_m": 0.01},
        offsets,
    )
    assert len(clearance) > 200
    assert np.mean(clearance <= 0.05) > 0.6
    assert np.mean(clearance <= 0.05) > 3 * np.mean(feathered <= 0.05)
    assert np.median(clearance) < np.median(feathered)


def test_the_clearance_model_needs_whisker_sweeps():
    from tslam.robot.arena import load_arena

    ctx = RunContext(
        "laser", np.zeros(3), 2, 1.0, np.full(3, 0.01), arena=load_arena("shrewbot-arena")
    )
    with pytest.raises(TslamError, match="whisker array"):
        ParticleFilter(ctx, np.random.default_rng(0), mode="localisation",
                       localisation_model="clearance")  # fmt: skip


def test_the_kernels_log_ndtr_matches_scipys():
    """The clearance kernel's ``log Phi``: erfc in the middle, log1p of the upper tail, the
    asymptotic series far below (where erfc underflows), against scipy's ``log_ndtr``."""
    from scipy.special import log_ndtr

    from tslam.backends.particle_filter import _log_ndtr

    x = np.r_[np.linspace(-60, 12, 4001), -20.0, -19.999999, 0.0, 37.0]
    ours = np.array([_log_ndtr(v) for v in x])
    np.testing.assert_allclose(ours, log_ndtr(x), rtol=1e-12, atol=1e-300)


def one_step_posterior(src, steps, n, k, seed, start):
    """A filter of ``n`` particles all at ``start`` (before ``steps[1]``), moved and weighed
    once: its weighted mean pose and N_eff."""
    pf = ParticleFilter(
        src.context, np.random.default_rng(seed), mode="localisation", n_particles=n,
        localisation_model="clearance", likelihood_gain=1.0, proposal_samples=k,
        smoothed_output=False, resample="neff", neff_threshold=1e-9,
    )  # fmt: skip
    pf.poses[:] = start
    pf._started = True
    pf.step(steps[1])
    w = pf.last_weights
    return np.r_[w @ pf.poses[:, :2], w @ pf.poses[:, 2]], 1.0 / np.sum(w * w)


def test_the_sampled_proposal_weighs_to_the_same_posterior_with_fewer_wasted_particles(long_log):
    """Importance sampling's invariant: moving by K samples kept in proportion to the
    likelihood and weighing by their mean targets the same posterior as the plain motion
    update (same weighted mean, to Monte Carlo error), with a larger effective sample size.
    Kept without the weights (a bug this catches), the estimate would be biased."""
    src = sources.open_source(long_log, 1.0)
    all_steps = list(src.steps())
    truth = long_log.pose_gt
    # the whisk with the most contacts: a posterior much narrower than the motion noise
    n_hit = [int(np.sum(st.observation.contact)) for st in all_steps]
    i = int(np.argmax(n_hit[1:])) + 1
    steps = [all_steps[i - 1], all_steps[i]]
    start = truth[i - 1]
    means, neffs = {}, {}
    for k, n in ((1, 40000), (4, 10000)):
        est = [one_step_posterior(src, steps, n, k, seed, start) for seed in range(4)]
        means[k] = np.array([e[0] for e in est])
        neffs[k] = np.mean([e[1] / n for e in est])
    spread = np.std(means[1], axis=0, ddof=1) + np.std(means[4], axis=0, ddof=1)
    diff = np.abs(means[1].mean(axis=0) - means[4].mean(axis=0))
    assert np.all(diff < 4 * spread + 1e-5), (diff, spread)
    # the proposal is worth it only if the likelihood is sharp against the motion noise
    assert neffs[1] < 0.05
    assert neffs[4] > 2 * neffs[1]
    # and the posterior is not the prior: the plain update's mean moved off the prediction
    predicted = geometry.compose(start, np.asarray(steps[1].odometry, float))
    assert np.hypot(*(means[1].mean(axis=0)[:2] - predicted[:2])) > 3 * np.max(spread[:2])


def test_proposal_samples_needs_the_shaft_model(short_log):
    src = sources.open_source(short_log, 1.0)
    with pytest.raises(Exception, match="proposal_samples"):
        ParticleFilter(src.context, np.random.default_rng(0), mode="localisation",
                       proposal_samples=4)  # fmt: skip


def test_the_filters_covariance_is_its_clouds_spread_about_the_output(long_log):
    """Where every particle scores the same (full SLAM's first motion: each map is still the
    prior, and only contacts score), the cloud is the motion noise itself: its covariance is
    the odometry's sigmas turned into the world frame. And in general it is the weighted
    second moment about the output pose (heading wrapped)."""
    src = sources.open_source(long_log, 1.0)
    steps = list(src.steps())
    pf = ParticleFilter(src.context, np.random.default_rng(2), n_particles=20000, output="mean",
                        resample="neff", neff_threshold=1e-9, smoothed_output=False)  # fmt: skip
    pf.step(steps[0])
    assert np.allclose(pf.covariance(), 0.0)  # every particle at the initial pose
    pose = pf.step(steps[1])
    assert np.allclose(pf.last_weights, 1.0 / pf.n)
    sigma = np.asarray(steps[1].odometry_sigma, float)
    start = np.asarray(src.context.initial_pose, float)
    c, s = np.cos(start[2]), np.sin(start[2])  # x, y noise: in the frame it moves from
    r = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    expected = r @ np.diag(sigma**2) @ r.T
    # standardised by the expected sigmas, each entry's sampling error is about 1/sqrt(N)
    # (sqrt(2/N) on the diagonal): allow 5 of those
    scale = np.sqrt(np.diag(expected))
    z = (pf.covariance() - expected) / np.outer(scale, scale)
    assert np.all(np.abs(z) < 5 * np.sqrt(2.0 / pf.n)), z
    # a weighted cloud: the second moment about the output, by hand
    loc = ParticleFilter(src.context, np.random.default_rng(4), mode="localisation",
                         n_particles=50, output="mean", resample="neff", neff_threshold=1e-9,
                         smoothed_output=False)  # fmt: skip
    for st in steps[:30]:
        pose = loc.step(st)
    d = loc.poses - pose
    d[:, 2] = geometry.wrap_angle(d[:, 2])
    by_hand = sum(w * np.outer(x, x) for w, x in zip(loc.last_weights, d, strict=True))
    np.testing.assert_allclose(loc.covariance(), by_hand, rtol=1e-10, atol=1e-15)
    assert not np.allclose(loc.last_weights, 1.0 / loc.n)


def test_regularising_keeps_the_weighted_clouds_mean_and_covariance():
    """Step 6 on a known cloud: poses drawn around a heading near +-pi (so the wrap matters),
    weighted, resampled, then regularised. The result's mean and covariance are those of the
    weighted cloud (to the sampling error of 200,000 particles), while the copies of one
    parent are spread apart; without the shrinkage (a = 1) the covariance would be
    (1 + h^2) times as large, which the same check refuses."""
    rng = np.random.default_rng(7)
    n, h = 200_000, 0.4
    cov = np.array([[0.04, 0.01, 0.002], [0.01, 0.02, -0.001], [0.002, -0.001, 0.01]])
    before = rng.multivariate_normal([1.0, -2.0, np.pi - 0.05], cov, size=n)
    before[:, 2] = geometry.wrap_angle(before[:, 2])
    w = np.exp(-0.5 * ((before[:, 0] - 1.1) / 0.15) ** 2)
    w /= w.sum()
    mean = weighted_mean_pose(before, w)
    target = spread_about(before, w, mean)
    idx = np.sort(rng.choice(n, size=n, p=w))
    out = regularise(before[idx], before, w, h, np.random.default_rng(8))
    got_mean = weighted_mean_pose(out, np.full(n, 1.0 / n))
    d = out - got_mean
    d[:, 2] = geometry.wrap_angle(d[:, 2])
    assert np.all(np.abs(out[:, 2]) <= np.pi)
    scale = np.sqrt(np.diag(target))
    # the mean's sampling error is about scale / sqrt(n) = 0.002 scale
    assert np.all(np.abs(geometry.wrap_angle(got_mean - mean)) < 0.01 * scale)
    got = d.T @ d / n
    z = (got - target) / np.outer(scale, scale)
    assert np.all(np.abs(z) < 0.03), z
    # the copies of one parent now differ
    assert len(np.unique(out[:, 0])) == n
    # the same jitter without the shrinkage overshoots by h^2, and the check above sees it
    root = np.linalg.cholesky(target)
    loose = before[idx] + h * np.random.default_rng(8).standard_normal((n, 3)) @ root.T
    dl = loose - weighted_mean_pose(loose, np.full(n, 1.0 / n))
    dl[:, 2] = geometry.wrap_angle(dl[:, 2])
    zl = (dl.T @ dl / n - target) / np.outer(scale, scale)
    assert np.max(np.abs(np.diag(zl))) > 0.1


def test_regularising_spreads_the_copies_of_a_parent(long_log):
    """With every-step resampling the plain filter's copies of one parent share its pose until
    the next motion; regularised, no two particles share a pose after a resampling, and an
    unregularised run from the same seed differs."""
    src = sources.open_source(long_log, 1.0)
    runs = {}
    for h in (0.0, 0.3):
        pf = ParticleFilter(src.context, np.random.default_rng(3), mode="localisation",
                            n_particles=40, regularise_bandwidth=h)  # fmt: skip
        for k, st in enumerate(src.steps()):
            runs[h] = pf.step(st)
            if k == 20:
                break
        assert pf.last_indexes is not None
        distinct = len(np.unique(pf.poses[:, 0]))
        if h == 0.0:
            assert distinct < pf.n  # some parent was copied
        else:
            assert distinct == pf.n
    assert not np.allclose(runs[0.0], runs[0.3])


@pytest.mark.parametrize(
    ("sigma", "floor"), [(0.02, 0.1), (0.005, 0.5), (0.05, 0.01), (0.02, 0.001)]
)
def test_the_tabulated_swept_term_is_the_exact_one_to_a_micronat(sigma, floor):
    """The kernels read ``log(floor + (1 - floor) Phi(d / sigma))`` from a table: at 20,000
    distances spread over +-12 sigma (beyond the table too) it is the formula to 1e-6 nats
    (measured: 8e-8 at the shaft model's floor 0.1, 3e-7 at 0.001, where the step from
    log(floor) to 0 is sharpest), and
    the table has no lower limit to give when the floor is 0 (then the exact log Phi is used)."""
    from scipy.special import ndtr

    from tslam.backends.particle_filter import free_term, free_term_table

    table, start, step = free_term_table(sigma, floor)
    d = np.random.default_rng(1).uniform(-12 * sigma, 12 * sigma, 20_000)
    exact = np.log(floor + (1 - floor) * ndtr(d / sigma))
    got = np.array([free_term(x, table, start, step) for x in d])
    assert np.max(np.abs(got - exact)) < 1e-6
    # beyond the table: Phi(-8.5) ~ 1e-17, so the lower end is log(floor) to 1e-14 relative
    assert free_term(-1.0, table, start, step) == pytest.approx(np.log(floor), rel=1e-13)
    assert free_term(1.0, table, start, step) == 0.0
    assert len(free_term_table(sigma, 0.0)[0]) == 0
