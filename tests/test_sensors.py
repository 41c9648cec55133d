"""tslam.sensors: the whisker sweep's geometry by hand, each sensor's typed observations and
source, the registry's choice of sensor, and scan odometry reading the scan it is given."""

import math

import numpy as np
import pytest

from tslam import datasets, sensors, sources
from tslam.backends.base import Step
from tslam.errors import UsageError
from tslam.logs import carmen
from tslam.matching import scan_odometry
from tslam.robot.simulator import simulate
from tslam.sensors import laser, whisker


def _sweep(tips, contact, bases=((0.0, 0.0),), lengths=(0.2,)):
    return whisker.WhiskerSweep(
        np.asarray(tips, float), np.asarray(contact, bool), np.asarray(bases, float),
        np.asarray(lengths, float),
    )  # fmt: skip


def test_shaft_points_swept_and_pressed_by_hand():
    # one whisker based at (0.1, 0), its tip swept through (0.3, 0), (0.3, 0.1), (0.3, 0.2)
    sweep = _sweep([[[0.3, 0.0], [0.3, 0.1], [0.3, 0.2]]], [True], bases=[[0.1, 0.0]])
    pts, swept, pressed = whisker.shaft_points(sweep, (0.5, 1.0), pressed_deg=3.0)
    assert pts.shape == (1, 3, 2, 2)
    np.testing.assert_allclose(pts[0, 1], [[0.2, 0.05], [0.3, 0.1]])
    np.testing.assert_array_equal(swept, [[True, True, False]])  # the last sample is the contact
    assert not pressed[0]  # it turned by atan(0.2 / 0.2) = 45 degrees
    # a sweep of 0.5 degrees: pressed from the start, no sample swept free
    a = math.radians(0.5)
    still = _sweep([[[0.2, 0.0], [0.2 * math.cos(a), 0.2 * math.sin(a)]]], [True])
    _, swept, pressed = whisker.shaft_points(still, (1.0,), pressed_deg=3.0)
    assert pressed[0] and not swept.any()
    untouched = _sweep([[[0.2, 0.0], [0.2 * math.cos(a), 0.2 * math.sin(a)]]], [False])
    _, swept, pressed = whisker.shaft_points(untouched, (1.0,), pressed_deg=3.0)
    assert not pressed[0] and swept.all()


def test_contacts_from_deflection_by_hand():
    # length 0.2, overshoot 0.05 rad: a deflection of 0.1 rad puts the contact at r = 0.1
    sweep = _sweep([[[0.2, 0.0], [0.2, 0.0]]], [True])
    moved = whisker.contacts_from_deflection(sweep, np.array([[0.2, 0.0]]), [0.1], 0.05)
    np.testing.assert_allclose(moved, [[0.1, 0.0]], atol=1e-15)
    # no deflection: the tip; counts that disagree: unchanged
    tip = whisker.contacts_from_deflection(sweep, np.array([[0.2, 0.0]]), [0.0], 0.05)
    np.testing.assert_allclose(tip, [[0.2, 0.0]])
    two = np.array([[0.2, 0.0], [0.1, 0.1]])
    assert whisker.contacts_from_deflection(sweep, two, [0.1, 0.1], 0.05) is two


def test_contact_origins_are_the_bases_or_the_last_free_sample():
    sweep = _sweep(
        [[[0.2, 0.0], [0.2, 0.1]], [[0.0, 0.3], [0.1, 0.3]]], [False, True],
        bases=[[0.0, 0.0], [0.0, 0.1]], lengths=[0.2, 0.2],
    )  # fmt: skip
    np.testing.assert_array_equal(whisker.contact_origins(sweep, 1, "beyond"), [[0.0, 0.1]])
    np.testing.assert_array_equal(whisker.contact_origins(sweep, 1, "ahead"), [[0.0, 0.3]])
    np.testing.assert_array_equal(whisker.contact_origins(sweep, 2, "beyond"), np.zeros((2, 2)))


def test_a_whisker_logs_steps_carry_its_sweeps():
    log = simulate(n_whisks=8, seed=1)
    src = sources.open_source(log)
    assert src.sensor == "whisker" == src.context.sensor
    for i, st in enumerate(src.steps()):
        sweep = st.observation
        assert isinstance(sweep, whisker.WhiskerSweep)
        np.testing.assert_array_equal(sweep.tips, log.sweep_tips[i])
        np.testing.assert_array_equal(sweep.contact, log.contact[i])
        np.testing.assert_array_equal(sweep.bases, log.array.base[:, :2])
        np.testing.assert_array_equal(sweep.lengths, log.array.floor_length)
        # the contacts are the touching whiskers' estimates, in the sweep's order
        np.testing.assert_array_equal(st.contacts, log.contact_est[i][sweep.contact])
        with pytest.raises(AttributeError):
            sweep.tips = None  # frozen


def _flaser_log(path):
    """Three FLASER scans of 5 beams (-90 to 90 degrees), the laser 0.1 m ahead of the robot."""
    lines = []
    for k in range(3):
        x = 0.2 * k
        ranges = [1.0, 2.0, 81.0, 0.02, 1.5]
        lines.append(
            f"FLASER 5 {' '.join(map(str, ranges))} {x + 0.1} 0 0 {x} 0 0 {10.0 + k} host 0"
        )
    path.write_text("\n".join(lines) + "\n")
    return path


def test_a_laser_logs_steps_carry_their_scans(tmp_path):
    path = _flaser_log(tmp_path / "three.clf")
    src = sources.open_source(path)
    assert src.sensor == "laser" and src.n_steps == 3
    st = list(src.steps())[1]
    scan = st.observation
    assert isinstance(scan, laser.LaserScan)
    np.testing.assert_allclose(scan.mount, [0.1, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(scan.ranges, [1.0, 2.0, 81.0, 0.02, 1.5])
    np.testing.assert_allclose(scan.angles, np.radians([-90, -45, 0, 45, 90]), atol=1e-12)
    # 81 m is a no-return (beyond FLASER's 80 m), 2 cm is under min_range_m: neither is valid
    np.testing.assert_array_equal(scan.valid, [True, True, False, False, True])
    c, s = math.sqrt(0.5), math.sqrt(0.5)
    np.testing.assert_allclose(
        scan.points, [[0.1, -1.0], [0.1 + 2 * c, -2 * s], [0.1, 1.5]], atol=1e-12
    )


def test_the_registry_picks_the_sensor_of_a_log(tmp_path):
    assert list(sensors.SENSORS)[-1] == "laser"  # the laser takes any file: it is asked last
    clog = carmen.read_carmen(_flaser_log(tmp_path / "three.clf"))
    assert sources.open_source(clog).sensor == "laser"  # a log object in memory
    with pytest.raises(UsageError, match="no sensor reads a dict object"):
        sources.open_source({"t": [0.0]})
    with pytest.raises(UsageError, match="noise-level"):
        sources.open_source(clog, noise_level=0.5)


def test_relations_are_found_beside_any_log_by_its_stem(tmp_path):
    for log_name, rel_name in (
        ("run.ring", "run.relations"),
        ("intel.clf.bz2", "intel.relations"),
        ("bag2", "bag2.relations"),  # a ROS 2 bag folder
    ):
        (tmp_path / log_name).write_text("")
        assert datasets.sibling_relations(tmp_path / log_name) is None
        (tmp_path / rel_name).write_text("")
        assert datasets.sibling_relations(tmp_path / log_name) == tmp_path / rel_name


def test_scan_odometry_matches_the_scans_points_not_the_contacts():
    # a 4 m x 3 m room seen from (2, 1.5): its walls in the robot frame
    u = np.linspace(0.0, 1.0, 120)[:, None]
    corners = np.array([[0, 0], [4, 0], [4, 3], [0, 3], [0, 0]], float)
    walls = np.concatenate(
        [a + u * (b - a) for a, b in zip(corners[:-1], corners[1:], strict=True)]
    )
    points = walls - [2.0, 1.5]
    scan = laser.LaserScan(np.zeros(0), np.zeros(0), np.zeros(0, bool), np.zeros(3), points)
    sigma = np.array([0.05, 0.05, 0.02])
    moved = np.array([0.05, 0.02, 0.03])  # the robot stood still; the odometry says it moved
    so = scan_odometry.ScanOdometry()
    so.refine(Step(0, 0.0, np.zeros(3), sigma, observation=scan))
    second = so.refine(Step(1, 0.1, moved, sigma, observation=scan))
    np.testing.assert_allclose(second.odometry, 0.0, atol=2e-3)
    # without a scan and without contacts the odometry stands
    blind = scan_odometry.ScanOdometry()
    blind.refine(Step(0, 0.0, np.zeros(3), sigma))
    np.testing.assert_allclose(blind.refine(Step(1, 0.1, moved, sigma)).odometry, moved)
