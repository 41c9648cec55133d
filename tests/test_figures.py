"""Figures from results alone: the curves' numbers, unity marked, every file a sweep allows."""

import numpy as np
import pytest
from matplotlib.figure import Figure

from tslam import cli, sweep
from tslam.errors import UsageError
from tslam.report import figures, tables
from tslam.robot.simulator import simulate_to_file
from tslam.run import run


def row(omega, x, noise=1.0, r=0, other=0, method="m", status="ok"):
    return {
        "run_id": f"{method}-{x}-{noise}-{other}-{r}",
        "status": status,
        "log": "toy",
        "method": method,
        "estimate": "online",
        "noise_level": noise,
        "realisation": r,
        "settings": {"n_particles": x, "p_prior": other},
        "metrics": {"omega": omega, "omega_last": omega},
    }


def test_error_curves_are_min_median_max_over_realisations_averaged_over_other_keys():
    rows = [
        # n_particles 10: two points (p_prior 0 and 1), three realisations each
        row(1.0, 10, r=0), row(2.0, 10, r=1), row(6.0, 10, r=2),
        row(3.0, 10, other=1, r=0), row(4.0, 10, other=1, r=1), row(5.0, 10, other=1, r=2),
        # n_particles 100: one point; a failed run and a NaN are no values
        row(0.5, 100), row(0.7, 100, r=1), row(None, 100, r=2, status="failed"),
        row(float("nan"), 100, r=3),
    ]  # fmt: skip
    curves = figures.error_curves(rows, "n_particles", "omega")
    assert curves["x"] == [10.0, 100.0]
    assert curves["min"] == [2.0, 0.5]  # mean of 1 and 3
    assert curves["median"] == [3.0, 0.6]  # mean of 2 and 4
    assert curves["max"] == [5.5, 0.7]  # mean of 6 and 5
    assert curves["averaged"] == {"p_prior": ["0", "1"]}  # at n_particles 10; one point at 100
    fig = Figure()
    ax = fig.add_subplot()
    figures.mark_unity(ax)
    assert figures.plot_error_curves(ax, rows, "n_particles", "omega", label="m")
    lines = ax.get_lines()
    unity, drawn = lines[0], lines[1:]
    assert list(unity.get_ydata()) == [1.0, 1.0] and unity.get_linewidth() == 3.0
    assert [list(line.get_ydata()) for line in drawn] == [
        curves["min"],
        curves["median"],
        curves["max"],
    ]
    assert [line.get_linestyle() for line in drawn] == ["-.", "-", "--"]
    assert not figures.plot_error_curves(ax, rows, "n_particles", "zeta_1800s")


def test_histogram_counts_and_unity():
    fig = Figure()
    ax = fig.add_subplot()
    figures.plot_omega_histogram(ax, [0.5, 0.6, 1.5, float("nan")], bins=np.array([0, 1, 2.0]))
    assert [p.get_height() for p in ax.patches] == [2.0, 1.0]
    assert list(ax.get_lines()[0].get_xdata()) == [1.0, 1.0]


def test_a_map_is_drawn_in_its_place_and_through_an_alignment():
    from tslam.backends.base import GridMap

    grid = GridMap(np.eye(4), np.array([1.0, 2.0]), 0.5)
    fig = Figure()
    ax = fig.add_subplot()
    image = figures.plot_map(ax, grid)
    assert image.get_extent() == [1.0, 3.0, 2.0, 4.0]
    x0, x1 = ax.get_xlim()
    assert x0 <= 1.0 and x1 >= 3.0
    # a half turn about the origin: the map's cells go to (-3, -1) x (-4, -2)
    ax2 = fig.add_subplot(2, 1, 2)
    figures.plot_map(ax2, grid, alignment=np.array([0.0, 0.0, np.pi]))
    (a0, a1), (b0, b1) = ax2.get_xlim(), ax2.get_ylim()
    assert a0 <= -3.0 + 1e-9 and a1 >= -1.0 - 1e-9 and b0 <= -4.0 + 1e-9 and b1 >= -2.0 - 1e-9
    assert a1 < 0 and b1 < 0


@pytest.fixture(scope="module")
def sweep_folder(tmp_path_factory):
    """A small sweep, made in this process on a thread cluster (the process one is tested in
    test_sweep): dead reckoning and the ICP example (which has a map) at two noise levels and
    two windows, three realisations."""
    from distributed import Client

    root = tmp_path_factory.mktemp("figures")
    log = simulate_to_file(n_whisks=100, seed=2, out=root / "short.npz")
    spec = sweep.SweepSpec(
        logs=[str(log)],
        methods=["dead-reckoning", "baselines.icp_odometry:Backend"],
        grid={"noise_level": [0.5, 1.0], "window": [5, 20]},
        realisations=3,
        out=str(root / "sweep"),
    )
    with Client(processes=False, n_workers=1, threads_per_worker=2, dashboard_address=None) as c:
        sweep.run_sweep(spec, client=c)
    return root / "sweep"


def test_plot_folder_writes_every_figure_the_sweep_allows(sweep_folder, tmp_path, capsys):
    out = tmp_path / "figs"
    assert cli.main(["plot", str(sweep_folder), "--out", str(out)]) == 0
    written = sorted(p.name for p in out.iterdir())
    assert written == sorted(
        [
            "error_vs_noise_level.png",
            "error_vs_window.png",
            "omega_last_hist.png",
            "trajectories_dead-reckoning.png",
            "trajectories_baselines-icp_odometry-Backend.png",
            "maps_baselines-icp_odometry-Backend.png",  # dead reckoning has no map
        ]
    )
    for name in written:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert capsys.readouterr().out.count("wrote ") == len(written)


def test_error_figure_shows_dead_reckoning_on_unity(sweep_folder):
    rows = tables.run_rows(sweep_folder)
    fig = figures.figure_error_curves(rows, ["dead-reckoning"], "noise_level")
    (ax,) = fig.axes  # zeta is undefined on a 100-whisk log, so omega alone
    assert ax.get_ylabel() == figures.METRIC_LABELS["omega"]
    for line in ax.get_lines()[1:]:
        np.testing.assert_allclose(line.get_ydata(), 1.0, atol=1e-9)
        assert list(line.get_xdata()) == [0.5, 1.0]


def test_trajectory_figure_holds_the_run_in_register(sweep_folder, tmp_path):
    record = next(r for r in sweep.read_store(sweep_folder) if r["method"] != "dead-reckoning")
    result = run(record["log"], record["method"], record["settings"], record["noise_level"])
    fig = figures.figure_run(result, figures._arena_of(record["log"]), n_show=None)
    ax, bar = fig.axes  # the map's colour bar beside it
    assert bar.get_ylabel() == "contact probability"
    by_label = {line.get_label(): line for line in ax.get_lines()}
    np.testing.assert_array_equal(by_label["ground truth"].get_xdata(), result.ground_truth[:, 0])
    np.testing.assert_array_equal(
        by_label[f"{result.method} (online)"].get_ydata(), result.poses[:, 1]
    )
    assert "steps drawn" not in ax.get_title()  # all of them
    assert "true arena" in by_label and len(ax.get_images()) == 1
    # a single run's folder gets its trajectory figure too
    written = figures.plot_folder(result.save(tmp_path / "one"))
    assert [p.name for p in written] == ["trajectories.png"]


def test_plotting_something_that_is_no_result_is_a_clear_error(tmp_path):
    with pytest.raises(UsageError, match="neither a sweep folder nor a run folder"):
        figures.plot_folder(tmp_path)


def _fake_result(n=400, grid=None, method="dead-reckoning", smoothed=False):
    from types import SimpleNamespace

    t = np.linspace(0, 2 * np.pi, n)
    truth = np.stack([np.cos(t), np.sin(t), t], axis=1)
    return SimpleNamespace(
        method=method,
        log="toy.npz",
        noise_level=1.0,
        metrics={"omega": 1.0},
        map=grid,
        ground_truth=truth,
        poses=truth * 1.1,
        odometry=truth * 1.1,  # dead reckoning: the estimate is the input
        poses_smoothed=truth * 1.05 if smoothed else None,
    )


def test_the_input_is_drawn_dashed_above_an_estimate_that_follows_it():
    fig = figures.figure_run(_fake_result(n=50), n_show=None)
    by_label = {line.get_label(): line for line in fig.axes[0].get_lines()}
    estimate, inp = by_label["dead-reckoning (online)"], by_label["input (dead reckoning)"]
    np.testing.assert_array_equal(estimate.get_xydata(), inp.get_xydata())
    assert inp.get_linestyle() == "--" and estimate.get_linestyle() == "-"
    assert inp.get_zorder() > estimate.get_zorder()


def test_a_long_run_says_that_only_its_first_and_last_steps_are_drawn():
    fig = figures.figure_run(_fake_result(n=400, smoothed=True), n_show=100)
    ax = fig.axes[0]
    assert "the first and last 100 of 400 steps drawn" in ax.get_title()
    labels = [line.get_label() for line in ax.get_lines()]
    assert "dead-reckoning (online)" in labels and "dead-reckoning (smoothed)" in labels
    short = figures.figure_run(_fake_result(n=250), n_show=100)  # <= 3 n_show: all drawn
    assert "steps drawn" not in short.axes[0].get_title()


def test_a_large_map_is_viewed_where_it_was_observed_with_a_colour_bar():
    from tslam.backends.base import GridMap

    # a 100 m x 100 m map at 0.1 m, all prior but a 3 m x 3 m patch round the circle's path
    prob = np.full((1000, 1000), 0.3)
    prob[485:515, 485:515] = 0.9
    grid = GridMap(prob, np.array([-50.0, -50.0]), 0.1)
    assert figures.observed_bounds(grid) == pytest.approx((-1.5, 1.5, -1.5, 1.5))
    fig = figures.figure_run(_fake_result(grid=grid), n_show=None)
    ax, bar = fig.axes
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    assert -2.0 < x0 < -1.5 and 1.5 < x1 < 2.0 and -2.0 < y0 < -1.5 and 1.5 < y1 < 2.0
    assert bar.get_ylabel() == "contact probability"


def test_error_figure_has_a_row_per_estimate_and_names_what_it_averaged():
    rows = [row(1.0, 10, other=0), row(3.0, 10, other=1), row(0.5, 100, other=0)]
    rows += [
        {**r, "estimate": "smoothed", "metrics": {"omega": r["metrics"]["omega"] / 2}} for r in rows
    ]
    fig = figures.figure_error_curves(rows, ["m"], "n_particles", metrics=("omega",))
    online, smoothed = fig.axes
    assert (online.get_title(), smoothed.get_title()) == ("online estimate", "smoothed estimate")
    assert list(smoothed.get_lines()[2].get_ydata()) == [1.0, 0.25]  # the medians, halved
    assert fig.get_suptitle() == "each curve the mean over p_prior (0, 1)"
    only_online = figures.figure_error_curves(rows[:3], ["m"], "n_particles", metrics=("omega",))
    assert [ax.get_title() for ax in only_online.axes] == ["online estimate"]


def test_the_legend_says_when_the_drawn_input_runs_off_the_view():
    far = _fake_result(n=50)
    far.odometry = far.odometry * 30  # a drift of tens of metres: the view stays on the rest
    ax = figures.figure_run(far, n_show=None).axes[0]
    assert ax.get_xlim()[1] < 3
    assert "input (dead reckoning), runs off the view" in [ln.get_label() for ln in ax.get_lines()]
    near = figures.figure_run(_fake_result(n=50), n_show=None).axes[0]
    assert "input (dead reckoning)" in [ln.get_label() for ln in near.get_lines()]
