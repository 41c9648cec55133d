"""docs/adding_a_sensor.md followed once: the toy range sensor of tests/toy_range_sensor.py,
added in that one module plus its line in tslam.sensors.SENSORS, checked step by step and run
through tslam's pipeline and its command line."""

import math

import numpy as np
import pytest
import toy_range_sensor as toy

from tslam import geometry, run, sensors, sources
from tslam.backends.base import Step
from tslam.cli import main
from tslam.errors import FormatError, UsageError
from tslam.sensors.laser import LaserScan


def _distance_to_walls(points: np.ndarray) -> np.ndarray:
    a, b = toy.WALLS[:, 0], toy.WALLS[:, 1]
    ab = b - a
    rel = points[:, None, :] - a[None]
    u = np.clip((rel * ab[None]).sum(-1) / (ab * ab).sum(-1)[None], 0.0, 1.0)
    nearest = a[None] + u[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - nearest, axis=-1).min(axis=1)


@pytest.fixture(scope="module")
def log():
    return toy.simulate(seed=0)


def test_ray_cast_known_distances():
    directions = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    np.testing.assert_allclose(toy.ray_cast([0.0, 0.0], directions), [0.8, 3.0, 2.0, 2.0])
    diagonal = np.array([[math.sqrt(0.5), math.sqrt(0.5)]])
    np.testing.assert_allclose(toy.ray_cast([0.0, 0.0], diagonal), [2.0 * math.sqrt(2.0)])
    assert toy.ray_cast([0.0, 0.0], directions[:1], max_range=0.5)[0] == np.inf


def test_contacts_placed_by_the_true_pose_lie_on_the_walls(log):
    for i in range(0, len(log.t), 20):
        d = _distance_to_walls(toy.contacts_in_world(log, i))
        assert len(d) > 20 and d.max() < 5 * log.range_sigma


def test_the_source_gives_steps_in_the_robot_frame(log):
    src = toy.source(log)
    steps = list(src.steps())
    assert len(steps) == src.n_steps == len(log.t) and all(isinstance(s, Step) for s in steps)
    np.testing.assert_array_equal(steps[0].odometry, np.zeros(3))
    for i in (0, 57, 239):
        s = steps[i]
        assert s.contacts.shape[1] == 2 and s.free.shape[1] == 2
        assert isinstance(s.observation, LaserScan)
        np.testing.assert_array_equal(s.observation.points, s.contacts)
        # Free points placed by the true pose: inside the room, outside the pillar, off the walls.
        free = geometry.transform_points(log.pose_gt[i], s.free)
        assert np.all(np.abs(free[:, 0]) < 3.0) and np.all(np.abs(free[:, 1]) < 2.0)
        in_pillar = (np.abs(free[:, 0] - 1.1) < 0.3) & (np.abs(free[:, 1]) < 0.3)
        assert not in_pillar.any() and _distance_to_walls(free).min() > 0.05


def test_dead_reckoning_on_the_source_is_its_input(log):
    src = toy.source(log)
    result = run.run(src, "dead-reckoning")
    np.testing.assert_allclose(result.poses, src.input_poses, rtol=0, atol=1e-12)
    # Scored against the source's ground truth and input: dead reckoning is its own input.
    assert result.metrics["E_m"] == pytest.approx(result.metrics["E_in_m"], rel=1e-12)
    assert result.metrics["omega"] == pytest.approx(1.0, rel=1e-12)
    assert result.metrics["E_m"] > 0.3  # the drift the test below expects the filter to remove


def test_the_particle_filter_maps_and_localises_with_the_new_sensor(log):
    src = toy.source(log)
    dr = run.run(src, "dead-reckoning").metrics["E_m"]
    pf = run.run(src, "pf", seed=0)
    assert pf.settings["free_weight"] == 1.0  # the sensor's own defaults reached the back-end
    # Measured: 0.080 m against 0.36 m for dead reckoning (seeds 1, 2: 0.069 m).
    assert dr > 0.3 and pf.metrics["E_m"] < 0.1


@pytest.fixture()
def registered(monkeypatch):
    """Step 5's one line: the toy's module in the registry, ahead of the laser's."""
    monkeypatch.setattr(sensors, "SENSORS", {"range-ring": "toy_range_sensor", **sensors.SENSORS})


def test_a_ring_file_is_read_by_the_laser_until_the_sensor_is_registered(log, tmp_path):
    path = tmp_path / "room.ring"
    toy.save(log, path)
    with pytest.raises(FormatError):
        sources.open_source(path)


def test_the_registered_sensor_opens_its_files_and_runs_from_the_command_line(
    log, tmp_path, registered
):
    path = tmp_path / "room.ring"
    toy.save(log, path)
    src = sources.open_source(path)
    assert src.sensor == "range-ring" and src.n_steps == len(log.t)
    np.testing.assert_array_equal(src.input_poses, toy.source(log).input_poses)
    assert sources.open_source(path, max_steps=50).n_steps == 50
    with pytest.raises(UsageError, match="noise level"):
        sources.open_source(path, noise_level=0.5)
    out = tmp_path / "pf"
    assert main(["run", "--method", "pf", "--log", str(path), "--out", str(out), "--quiet"]) == 0
    from_cli = run.RunResult.load(out)
    direct = run.run(toy.source(log), "pf", seed=0)
    np.testing.assert_allclose(from_cli.poses, direct.poses, rtol=0, atol=1e-12)
    assert from_cli.settings["free_weight"] == 1.0  # the sensor's defaults, through the CLI
