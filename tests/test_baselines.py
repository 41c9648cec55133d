"""The example back-ends in baselines/: public API only, correct answers, run beside ours."""

import ast
import json
from pathlib import Path

import numpy as np
import pytest

from tslam import cli, sweep
from tslam.geometry import transform_points
from tslam.robot.simulator import simulate_to_file
from tslam.run import run
from tslam.sources import open_source

BASELINES = Path(__file__).resolve().parents[1] / "baselines"
PUBLIC = {"tslam.geometry", "tslam.backends.base"}
ICP = "baselines.icp_odometry:Backend"


@pytest.fixture(scope="module")
def short_log(tmp_path_factory):
    out = tmp_path_factory.mktemp("baselines") / "short.npz"
    return simulate_to_file(n_whisks=150, seed=5, out=out)


@pytest.mark.parametrize("path", sorted(BASELINES.glob("*.py")), ids=lambda p: p.name)
def test_baselines_use_only_the_public_api(path):
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            names = [node.module]
        for name in names:
            if name.split(".")[0] == "tslam":
                assert name in PUBLIC, f"{path.name} imports {name}"


def test_the_dead_reckoning_example_is_the_builtin_dead_reckoning(short_log):
    ours = run(short_log, "dead-reckoning", noise_level=0.8)
    theirs = run(short_log, "baselines.dead_reckoning:Backend", noise_level=0.8)
    np.testing.assert_array_equal(ours.poses, theirs.poses)
    assert theirs.metrics["omega"] == pytest.approx(1.0, abs=1e-12)


def test_icp_with_a_perfect_input_stays_near_the_truth(short_log):
    res = run(short_log, ICP, noise_level=0.0)
    assert res.metrics["E_in_m"] < 1e-9  # lambda = 0: the input is the true motion
    # contact noise moves a perfect input a little, not away: within 3 cm over 150 whisks
    assert res.metrics["E_m"] < 0.03
    assert res.diagnostics["steps_corrected"] > 10


def test_icp_map_holds_exactly_the_cells_its_contacts_fell_in(short_log):
    # gain 0 and lambda 0: the poses are the truth, so the contacts are placed from it
    res = run(short_log, ICP, noise_level=0.0, settings={"gain": 0.0, "resolution": 0.02})
    src = open_source(short_log, 0.0)
    placed = np.concatenate(
        [transform_points(src.ground_truth[s.index], s.contacts) for s in src.steps()]
    )
    grid = res.map
    cells = np.floor((placed - grid.origin) / grid.resolution).astype(int)
    touched = np.zeros(grid.probability.shape, bool)
    touched[cells[:, 1], cells[:, 0]] = True
    np.testing.assert_array_equal(grid.probability > 0, touched)
    once = np.unique(cells, axis=0, return_counts=True)
    single = once[0][once[1] == 1]
    assert np.all(grid.probability[single[:, 1], single[:, 0]] == 0.5)
    assert grid.probability.max() <= 1.0


def test_icp_with_no_gain_is_dead_reckoning(short_log):
    ours = run(short_log, "dead-reckoning", noise_level=1.0)
    icp = run(short_log, ICP, noise_level=1.0, settings={"gain": 0.0})
    np.testing.assert_allclose(icp.poses, ours.poses, rtol=0, atol=1e-12)


def test_icp_settings_are_checked(short_log):
    from tslam.errors import UsageError

    with pytest.raises(UsageError, match="has no setting 'windw'"):
        run(short_log, ICP, settings={"windw": 3})
    with pytest.raises(UsageError, match="setting 'gain'"):
        run(short_log, ICP, settings={"gain": 2})


def test_tslam_bench_runs_the_baselines_beside_ours(short_log, tmp_path, capsys):
    out = tmp_path / "bench"
    argv = ["bench", "--log", str(short_log), "--methods",
            f"dead-reckoning,pf,{ICP},baselines.dead_reckoning:Backend",
            "--grid", "window=10,50", "--grid", "particles=8", "--max-steps", "60",
            "--realisations", "2", "--out", str(out), "--workers", "2", "--quiet"]  # fmt: skip
    assert cli.main(argv) == 0, capsys.readouterr().err
    records = sweep.read_store(out)
    counts = {}
    for r in records:
        counts[r["method"]] = counts.get(r["method"], 0) + 1
        assert r["status"] == "ok", r.get("error")
    # the two dead reckonings are deterministic: one realisation each
    assert counts == {"dead-reckoning": 1, "pf": 2, ICP: 4, "baselines.dead_reckoning:Backend": 1}
    icp = [r for r in records if r["method"] == ICP]
    assert sorted(r["result"]["settings"]["window"] for r in icp) == [10, 10, 50, 50]
    assert all(json.loads((out / r["folder"] / "result.json").read_text()) for r in records)
