"""tslam view: a rerun recording of a saved run, read back; a clear error without rerun-sdk."""

from __future__ import annotations

import sys

import pytest

from tslam.cli import main
from tslam.errors import UsageError
from tslam.report import viewer
from tslam.robot.simulator import simulate_to_file
from tslam.run import run


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("view")
    log = simulate_to_file(n_whisks=25, seed=8, out=root / "log.npz")
    return run(log, "pf", {"n_particles": 5, "extent_m": 4.0}).save(root / "run")


def test_the_recording_holds_the_runs_poses_paths_contacts_map_and_error(run_folder, capsys):
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    assert main(["view", str(run_folder)]) == 0
    path = run_folder / "run.rrd"
    assert f"wrote {path}" in capsys.readouterr().out
    reader = RrdReader(path)
    (entry,) = reader.recordings()
    schema = str(reader.stream().collect().schema())
    for entity in (
        "/world/map", "/world/truth/pose", "/world/estimate/pose", "/world/input/pose",
        "/world/estimate/path", "/world/contacts/now", "/world/contacts/all", "/errors/position",
    ):  # fmt: skip
        assert f"Entity path: {entity}\n" in schema, entity
    assert "Index(timeline:step)" in schema and "Index(timeline:time)" in schema


def test_view_refuses_another_suffix_and_says_what_to_install(run_folder, tmp_path, monkeypatch):
    pytest.importorskip("rerun")
    with pytest.raises(UsageError, match=r"an \.rrd file"):
        viewer.record(run_folder, tmp_path / "run.gif")
    monkeypatch.setitem(sys.modules, "rerun", None)  # as if rerun-sdk were not installed
    with pytest.raises(UsageError, match=r"pip install 'tslam\[view\]'"):
        viewer.record(run_folder, tmp_path / "run.rrd")


def test_a_graph_run_records_its_keyframes_and_loops(tmp_path):
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    from tslam.run import RunResult

    log = simulate_to_file(n_whisks=300, seed=8, out=tmp_path / "log.npz")
    folder = run(log, "graph", {}).save(tmp_path / "run")
    loops = RunResult.load(folder).diagnostics["loops"]
    assert loops, "the log should give the graph some loop to draw"
    path = viewer.record(folder, tmp_path / "run.rrd", with_contacts=False)
    schema = str(RrdReader(path).stream().collect().schema())
    assert "Entity path: /world/graph/keyframes\n" in schema
    added = any(lp["status"] == "added" for lp in loops)
    others = any(lp["status"] != "added" for lp in loops)
    assert ("Entity path: /world/graph/loops/added\n" in schema) == added
    assert ("Entity path: /world/graph/loops/rejected\n" in schema) == others
