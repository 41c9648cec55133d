"""Tests of the ROS bag reader and writer (tslam.logs.rosbag).

The Intel log is written to ROS 1 and ROS 2 bags by this file's own writer (rosbags' Writer and
typestores, not tslam's code), read back, and run through ``graph`` and ``pf``. A LaserScan holds
ranges and angles as float32, and CARMEN's beam geometry for the Intel log (-pi/2, pi/180) is not
a float32: the reference the bag runs must match to 1e-9 is the CARMEN log with those fields
rounded to float32, which is what any bag of this log holds. (The runs are chaotic in those
roundings: rounding the angles alone moves the 400-scan graph and pf poses by 1.7 and 5 cm.)
"""

import copy
import json
import math
from decimal import Decimal
from pathlib import Path

import numpy as np
import pytest

from tslam import run as run_mod
from tslam import sources
from tslam.errors import FormatError, UsageError
from tslam.logs import rosbag
from tslam.logs.carmen import read_carmen

DATASETS = Path(__file__).resolve().parents[1] / "datasets"
INTEL = DATASETS / "intel.clf.bz2"
INTEL_RELATIONS = DATASETS / "intel.relations"
N_SCANS = 300


# ---------------------------------------------------------------- the test's own writer
def _typestore(ros: int):
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
    if ros == 1 and "tf2_msgs/msg/TFMessage" not in store.types:
        store.register(
            get_types_from_msg(
                "geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"
            )
        )
    return store


def _ns(t: float) -> int:
    """Exact nearest nanosecond of a float, independently of tslam's helper."""
    return int((Decimal(t) * 10**9).to_integral_value())


class _Writer:
    """Messages built from plain arrays, written to a ROS 1 or ROS 2 bag with rosbags."""

    def __init__(self, path: Path, ros: int, storage: str = "sqlite3"):
        from rosbags.rosbag1 import Writer as Writer1
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2

        self.ros, self.ts = ros, _typestore(ros)
        if ros == 1:
            self.writer = Writer1(path)
        else:
            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            self.writer = Writer2(path, version=9, storage_plugin=plugin)
        self.writer.open()
        self.conns = {}

    def close(self):
        self.writer.close()

    def header(self, ns: int, frame: str):
        T = self.ts.types
        stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        if self.ros == 1:
            return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def pose(self, x, y, yaw):
        T = self.ts.types
        return T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](
                x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
            ),
        )

    def write(self, topic: str, msgtype: str, msg, record_ns: int):
        if topic not in self.conns:
            self.conns[topic] = self.writer.add_connection(topic, msgtype, typestore=self.ts)
        ser = self.ts.serialize_ros1 if self.ros == 1 else self.ts.serialize_cdr
        self.writer.write(self.conns[topic], record_ns, ser(msg, msgtype))

    def scan(self, topic, ns, record_ns, frame, ranges, angle_min, increment, range_min, range_max):
        T = self.ts.types
        r = np.asarray(ranges, dtype=np.float32)
        msg = T["sensor_msgs/msg/LaserScan"](
            header=self.header(ns, frame),
            angle_min=angle_min,
            angle_max=angle_min + increment * (len(r) - 1),
            angle_increment=increment,
            time_increment=0.0,
            scan_time=0.0,
            range_min=range_min,
            range_max=range_max,
            ranges=r,
            intensities=np.zeros(0, dtype=np.float32),
        )
        self.write(topic, "sensor_msgs/msg/LaserScan", msg, record_ns)

    def odometry(self, topic, ns, record_ns, x, y, yaw, child="base_link"):
        T = self.ts.types
        zero6 = np.zeros(36)
        twist = T["geometry_msgs/msg/Twist"](
            linear=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
            angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
        )
        msg = T["nav_msgs/msg/Odometry"](
            header=self.header(ns, "odom"),
            child_frame_id=child,
            pose=T["geometry_msgs/msg/PoseWithCovariance"](
                pose=self.pose(x, y, yaw), covariance=zero6
            ),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=zero6),
        )
        self.write(topic, "nav_msgs/msg/Odometry", msg, record_ns)

    def transforms(self, topic, ns, record_ns, edges):
        """``edges``: ``(parent, child, x, y, yaw)`` rows in one tf message."""
        T = self.ts.types
        tfs = []
        for parent, child, x, y, yaw in edges:
            p = self.pose(x, y, yaw)
            tfs.append(
                T["geometry_msgs/msg/TransformStamped"](
                    header=self.header(ns, parent),
                    child_frame_id=child,
                    transform=T["geometry_msgs/msg/Transform"](
                        translation=T["geometry_msgs/msg/Vector3"](x=x, y=y, z=0.0),
                        rotation=p.orientation,
                    ),
                )
            )
        self.write(
            topic, "tf2_msgs/msg/TFMessage", T["tf2_msgs/msg/TFMessage"](transforms=tfs), record_ns
        )


def write_carmen_as_bag(log, path: Path, ros: int, storage: str = "sqlite3", n: int = N_SCANS):
    """The first ``n`` scans of a CARMEN log as a bag: /scan, /odom at each scan's stamp (the
    odometry pose the scan line carries), for ROS 2 a /tf_static identity base_link -> laser.

    Stamps are the scans' ipc timestamps, which go backwards at times; a recorder's clock does
    not, so a message's record time is the larger of its stamp and 1 ns after the last one.
    """
    w = _Writer(path, ros, storage)
    frame = "base_link" if ros == 1 else "laser"
    last = -1
    if ros == 2:
        first = _ns(log.t[0])
        w.transforms("/tf_static", first, first, [("base_link", "laser", 0.0, 0.0, 0.0)])
    for i in range(n):
        ns = _ns(log.t[i])
        record = max(ns, last + 1)
        last = record
        x, y, yaw = log.odom_pose[i]
        w.odometry("/odom", ns, record, x, y, yaw)
        w.scan(
            "/scan",
            ns,
            record,
            frame,
            log.ranges[i, : log.n_beams[i]],
            log.angle_min[i],
            log.angle_increment[i],
            0.0,
            log.max_range[i],
        )
    w.close()
    return path


def as_laserscan_holds_it(log, n: int = N_SCANS):
    """The CARMEN log's first ``n`` scans with the fields a LaserScan stores as float32 rounded."""
    q = copy.deepcopy(log)
    for name in ("ranges", "angle_min", "angle_increment", "max_range"):
        setattr(q, name, getattr(q, name).astype(np.float32).astype(np.float64))
    for name in (
        "t",
        "t_logger",
        "odom_pose",
        "laser_pose",
        "ranges",
        "n_beams",
        "angle_min",
        "angle_increment",
        "max_range",
        "message",
        "line",
    ):
        setattr(q, name, getattr(q, name)[:n])
    return q


@pytest.fixture(scope="module")
def intel():
    return read_carmen(INTEL)


BAG_KINDS = {
    "ros1": (1, "sqlite3", "intel.bag", None),
    "ros2-sqlite3": (2, "sqlite3", "intel_db3", None),
    "ros2-mcap": (2, "mcap", "intel_mcap", None),
    "ros2-db3-file": (2, "sqlite3", "intel_db3_file", ".db3"),
    "ros2-mcap-file": (2, "mcap", "intel_mcap_file", ".mcap"),
}


@pytest.fixture(scope="module")
def intel_bags(intel, tmp_path_factory):
    """Every kind of bag of the Intel log's first scans: kind -> the path to open."""
    root = tmp_path_factory.mktemp("bags")
    out = {}
    for kind, (ros, storage, name, storage_file) in BAG_KINDS.items():
        path = write_carmen_as_bag(intel, root / name, ros, storage)
        if storage_file is not None:
            (path_file,) = path.glob(f"*{storage_file}")
            path = path_file
        out[kind] = path
    return out


# ---------------------------------------------------------------- the reader
@pytest.mark.parametrize("kind", list(BAG_KINDS))
def test_a_bag_of_the_intel_log_reads_back_as_the_carmen_log(intel, intel_bags, kind):
    bag = rosbag.read_laser_bag(intel_bags[kind])
    ref = as_laserscan_holds_it(intel)
    assert len(bag) == N_SCANS and bag.meta["n_scans_without_odometry"] == 0
    # The ipc timestamps go backwards within these scans; the bag's order is the file's.
    assert bag.meta["n_backward_scans"] > 0
    np.testing.assert_array_equal(bag.t, ref.t)  # float -> ns -> float is exact at epoch scale
    np.testing.assert_array_equal(bag.ranges, ref.ranges)
    np.testing.assert_array_equal(bag.n_beams, ref.n_beams)
    np.testing.assert_array_equal(bag.angle_min, ref.angle_min)
    np.testing.assert_array_equal(bag.angle_increment, ref.angle_increment)
    np.testing.assert_array_equal(bag.max_range, ref.max_range)
    np.testing.assert_array_equal(bag.odom_pose[:, :2], ref.odom_pose[:, :2])
    # Heading through a quaternion and back: within an ulp or two.
    np.testing.assert_allclose(bag.odom_pose[:, 2], ref.odom_pose[:, 2], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(bag.laser_pose, bag.odom_pose)
    # And the float32 rounding itself is within a float32 ulp of the CARMEN text.
    raw = intel.ranges[:N_SCANS]
    np.testing.assert_allclose(bag.ranges, raw, rtol=2**-24, atol=0)


def test_the_time_order_sorts_by_stamp(intel_bags):
    bag = rosbag.read_laser_bag(intel_bags["ros2-sqlite3"], order="time")
    assert np.all(np.diff(bag.t) >= 0) and bag.meta["n_backward_scans"] == 0


def test_nanosecond_round_trip_of_epoch_stamps(intel):
    assert all(rosbag.ns_to_seconds(rosbag.seconds_to_ns(t)) == t for t in intel.t)
    assert rosbag.seconds_to_ns(1.5) == 1_500_000_000
    assert rosbag.ns_to_seconds(1_054_849_091_385_089_000) == 1054849091.385089


def _tiny_bag(path, ros=2, mount=None, scan_frame="laser", odom_rate=2, ranges=None, n=6):
    """A robot driving at 1 m/s along x and turning at 0.5 rad/s through +-pi; odometry at
    ``odom_rate`` times the scans' rate (one a second), each scan 0.3 s after a whole second."""
    w = _Writer(path, ros)
    t0 = 1_700_000_000 * 10**9
    if mount is not None:
        w.transforms("/tf_static", t0, t0, mount)
    for k in range(n * odom_rate + 1):
        ns = t0 + k * 10**9 // odom_rate
        s = k / odom_rate
        w.odometry("/odom", ns, ns, 1.0 * s, 0.0, math.remainder(3.0 + 0.5 * s, 2 * math.pi))
    for i in range(n):
        ns = t0 + i * 10**9 + 300_000_000
        r = ranges if ranges is not None else [1.0, 2.0, 3.0]
        w.scan("/scan", ns, ns, scan_frame, r, -0.5, 0.5, 0.1, 10.0)
    w.close()
    return path, t0


def test_odometry_is_interpolated_at_each_scan_stamp(tmp_path):
    path, t0 = _tiny_bag(tmp_path / "tiny", odom_rate=2)
    log = rosbag.read_laser_bag(path)
    s = np.arange(6) + 0.3
    np.testing.assert_allclose(log.t - t0 / 1e9, s, atol=1e-6)
    np.testing.assert_allclose(log.odom_pose[:, 0], s, atol=1e-12)
    np.testing.assert_allclose(log.odom_pose[:, 1], 0.0, atol=0)
    # The heading crosses +-pi between samples: interpolated along the shorter arc.
    expected = np.remainder(3.0 + 0.5 * s + np.pi, 2 * np.pi) - np.pi
    np.testing.assert_allclose(
        np.angle(np.exp(1j * (log.odom_pose[:, 2] - expected))), 0, atol=1e-12
    )
    assert log.meta["laser_mount_from"].startswith("none found")


def test_scans_outside_the_odometry_span_are_dropped(tmp_path):
    w = _Writer(tmp_path / "span", 2)
    t0 = 1_700_000_000 * 10**9
    for k in range(3):
        w.odometry("/odom", t0 + k * 10**9, t0 + k * 10**9, float(k), 0.0, 0.0)
    for ns in (t0 - 1, t0, t0 + 1_500_000_000, t0 + 2 * 10**9, t0 + 2 * 10**9 + 1):
        w.scan("/scan", ns, max(ns, t0), "base_link", [1.0], 0.0, 0.0, 0.0, 5.0)
    w.close()
    log = rosbag.read_laser_bag(tmp_path / "span")
    assert len(log) == 3 and log.meta["n_scans_without_odometry"] == 2
    np.testing.assert_array_equal(log.odom_pose[:, 0], [0.0, 1.5, 2.0])


def test_the_laser_mount_comes_from_chained_static_transforms(tmp_path):
    mount = [("base_link", "mast", 0.2, 0.1, 0.5), ("mast", "laser", 0.1, 0.0, -0.2)]
    path, _ = _tiny_bag(tmp_path / "mounted.bag", mount=mount, ros=1)
    log = rosbag.read_laser_bag(path)
    # base -> mast -> laser: (0.2, 0.1, 0.5) composed with (0.1, 0, -0.2).
    expected = [0.2 + 0.1 * math.cos(0.5), 0.1 + 0.1 * math.sin(0.5), 0.3]
    np.testing.assert_allclose(log.meta["laser_mount"], expected, atol=1e-12)
    from tslam import geometry

    np.testing.assert_allclose(
        geometry.ominus(log.laser_pose, log.odom_pose), np.tile(expected, (len(log), 1)), atol=1e-12
    )


def test_ros_range_conventions(tmp_path):
    """+inf is a no-return (range_max), -inf, NaN and readings under range_min no reading."""
    r = [np.inf, -np.inf, np.nan, 0.05, 2.5, 12.0]
    path, _ = _tiny_bag(tmp_path / "conv", ranges=r, scan_frame="base_link")
    log = rosbag.read_laser_bag(path)
    np.testing.assert_array_equal(log.ranges[0], [10.0, np.nan, np.nan, np.nan, 2.5, 12.0])
    np.testing.assert_array_equal(log.returns()[0], [False, False, False, False, True, False])


def test_odometry_from_tf_messages(tmp_path):
    w = _Writer(tmp_path / "tf", 2)
    t0 = 1_700_000_000 * 10**9
    for k in range(3):
        ns = t0 + k * 10**9
        w.transforms(
            "/tf",
            ns,
            ns,
            [
                ("odom", "base_link", float(k), 2.0 * k, 0.1 * k),
                ("base_link", "wheel", 9.0, 9.0, 0.0),
            ],
        )
        w.scan("/scan", ns, ns, "base_link", [1.0], 0.0, 0.0, 0.0, 5.0)
    w.close()
    log = rosbag.read_laser_bag(tmp_path / "tf", odom_topic="/tf")
    np.testing.assert_allclose(log.odom_pose, [[0, 0, 0], [1, 2, 0.1], [2, 4, 0.2]], atol=1e-15)
    with pytest.raises(FormatError, match="odom -> robot transforms"):
        rosbag.read_laser_bag(tmp_path / "tf", odom_topic="/tf", base_frame="robot")


def test_wrong_topics_name_the_topics_the_bag_has(intel_bags):
    path = intel_bags["ros1"]
    with pytest.raises(UsageError) as err:
        rosbag.read_laser_bag(path, scan_topic="/base_scan")
    text = str(err.value)
    assert "'/base_scan'" in text and "/odom (nav_msgs/msg/Odometry)" in text
    assert "/scan (sensor_msgs/msg/LaserScan)" in text and "\n" not in text
    with pytest.raises(UsageError, match="holds sensor_msgs/msg/LaserScan, not nav_msgs"):
        rosbag.read_laser_bag(path, odom_topic="/scan")


def test_not_a_bag(tmp_path):
    bad = tmp_path / "broken.bag"
    bad.write_bytes(b"#ROSBAG V2.0\nnot really")
    with pytest.raises(FormatError, match="not a readable ROS bag"):
        rosbag.read_laser_bag(bad)
    with pytest.raises(FormatError, match="no such bag"):
        rosbag.read_laser_bag(tmp_path / "missing.bag")


# ---------------------------------------------------------------- runs on bags
@pytest.fixture(scope="module")
def reference_runs(intel):
    """graph and pf on the CARMEN scans as a LaserScan holds them, with the Intel relations."""
    from tslam.logs.relations import read_relations

    rel = read_relations(INTEL_RELATIONS)
    ref = as_laserscan_holds_it(intel)
    return {
        m: run_mod.run(sources.laser_source(ref, "intel", rel), m, seed=3) for m in ("graph", "pf")
    }


@pytest.mark.parametrize("kind", ["ros1", "ros2-sqlite3", "ros2-mcap"])
@pytest.mark.parametrize("method", ["graph", "pf"])
def test_graph_and_pf_on_a_bag_give_the_carmen_runs_poses(intel_bags, reference_runs, kind, method):
    ref = reference_runs[method]
    got = run_mod.run(
        sources.open_source(intel_bags[kind], relations=INTEL_RELATIONS), method, seed=3
    )
    assert got.settings == ref.settings  # laser.yaml's settings for the method, as for CARMEN
    np.testing.assert_array_equal(got.t, ref.t)
    np.testing.assert_allclose(got.poses, ref.poses, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got.poses_smoothed, ref.poses_smoothed, rtol=0, atol=1e-9)
    # The relations score the bag run as they score the CARMEN run (some relations fall inside).
    assert ref.metrics["relations_n"] > 0
    for key, value in ref.metrics.items():
        assert got.metrics[key] == pytest.approx(value, rel=1e-9, abs=1e-12, nan_ok=True), key


def _carmen_prefix(path: Path, n: int = N_SCANS) -> Path:
    """The Intel file's lines up to its ``n``-th FLASER line: a CARMEN log of ``n`` scans."""
    import bz2

    out, seen = [], 0
    with bz2.open(INTEL, "rt", encoding="latin-1") as f:
        for line in f:
            out.append(line)
            seen += line.startswith("FLASER ")
            if seen == n:
                break
    path.write_text("".join(out), encoding="latin-1")
    return path


def test_cli_run_on_a_bag_is_scored_like_the_carmen_run(intel_bags, tmp_path, capsys):
    from tslam import cli

    clf = _carmen_prefix(tmp_path / "intel300.clf")
    bag = intel_bags["ros2-mcap"]
    for name, log, extra in (
        ("carmen", clf, []),
        ("bag", bag, ["--scan-topic", "/scan", "--odom-topic", "/odom"]),
    ):
        argv = ["run", "--method", "dead-reckoning", "--log", str(log), *extra, "--quiet"]
        argv += ["--relations", str(INTEL_RELATIONS), "--out", str(tmp_path / name)]
        assert cli.main(argv) == 0
    capsys.readouterr()
    scores = {}
    for name in ("carmen", "bag"):
        est = tmp_path / name / "poses.tum"
        assert (
            cli.main(["metrics", "--est", str(est), "--relations", str(INTEL_RELATIONS), "--json"])
            == 0
        )
        scores[name] = json.loads(capsys.readouterr().out)
    assert scores["carmen"]["relations_n"] > 0
    assert scores["bag"].keys() == scores["carmen"].keys()
    for key, value in scores["carmen"].items():
        assert scores["bag"][key] == pytest.approx(value, rel=1e-9, abs=1e-12, nan_ok=True), key
    # And result.json holds the same relation metrics the TUM file gives.
    stored = json.loads((tmp_path / "bag" / "result.json").read_text())["metrics"]
    assert stored["relations_n"] == scores["bag"]["relations_n"]


def test_cli_wrong_topic_is_one_line_naming_the_bags_topics(intel_bags, tmp_path, capsys):
    from tslam import cli

    argv = ["run", "--method", "dead-reckoning", "--log", str(intel_bags["ros1"])]
    argv += ["--scan-topic", "/base_scan", "--out", str(tmp_path / "x"), "--quiet"]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("tslam: error:")
    assert "/base_scan" in err and "/scan (sensor_msgs/msg/LaserScan)" in err and "/odom" in err


def test_topics_on_a_log_that_is_not_a_bag_are_refused(tmp_path):
    clf = _carmen_prefix(tmp_path / "short.clf", n=3)
    with pytest.raises(UsageError, match="not a ROS bag"):
        sources.open_source(clf, topics={"scan_topic": "/scan"})


# ---------------------------------------------------------------- whisker bags
@pytest.fixture(scope="module")
def short_whisker_log():
    from tslam.robot import simulator

    return simulator.simulate(n_whisks=40, seed=5)


@pytest.mark.parametrize("name,storage", [("w.bag", "sqlite3"), ("w2", "sqlite3"), ("w2m", "mcap")])
def test_a_whisker_log_round_trips_through_a_bag(short_whisker_log, tmp_path, name, storage):
    log = short_whisker_log
    assert log.contact.sum() > 10 and log.pose_gt is not None  # something to carry
    path = rosbag.write_whisker_bag(log, tmp_path / name, storage=storage)
    topics = rosbag.bag_topics(path)
    assert topics["/whiskers/contacts"] == "sensor_msgs/msg/PointCloud2"
    assert topics["/whiskers/base"] == "geometry_msgs/msg/PoseArray"
    back = rosbag.read_whisker_bag(path)
    # Times go through integer nanoseconds: exact to the nanosecond, not to float64's last bit.
    np.testing.assert_allclose(back.t, log.t, rtol=0, atol=1e-9)
    for key in ("contact", "contact_est", "contact_true", "sweep_tips", "deflection"):
        np.testing.assert_array_equal(getattr(back, key), getattr(log, key), err_msg=key)
    np.testing.assert_array_equal(back.pose_gt[:, :2], log.pose_gt[:, :2])
    np.testing.assert_allclose(back.pose_gt[:, 2], log.pose_gt[:, 2], rtol=0, atol=1e-15)
    # Increments out as dead-reckoned poses, back as their differences: rounding only.
    np.testing.assert_allclose(back.odom_raw, log.odom_raw, rtol=0, atol=1e-12)
    assert back.array.to_dict() == log.array.to_dict() and back.meta == log.meta


def test_the_whisker_bases_are_the_arrays_base_poses(short_whisker_log, tmp_path):
    from tslam.logs.rosbag import _Bag

    array = short_whisker_log.array
    path = rosbag.write_whisker_bag(short_whisker_log.slice(2), tmp_path / "b")
    with _Bag(path) as bag:
        (msg, _) = [m for _, _, m in bag.messages({"/whiskers/base"})]
    assert msg.header.frame_id == "head" and len(msg.poses) == array.n_whiskers
    for k, p in enumerate(msg.poses):
        np.testing.assert_allclose([p.position.x, p.position.y, p.position.z], array.base[k])
        q = p.orientation
        # The whisker's rest direction: yaw about z, then pitched up by its elevation.
        direction = [
            1 - 2 * (q.y**2 + q.z**2),
            2 * (q.x * q.y + q.w * q.z),
            2 * (q.x * q.z - q.w * q.y),
        ]
        c = math.cos(array.elevation[k])
        expected = [
            c * math.cos(array.rest_yaw[k]),
            c * math.sin(array.rest_yaw[k]),
            math.sin(array.elevation[k]),
        ]
        np.testing.assert_allclose(direction, expected, atol=1e-12)


def test_a_whisker_bag_without_the_document_needs_an_array(short_whisker_log, tmp_path):
    path = rosbag.write_whisker_bag(short_whisker_log.slice(3), tmp_path / "robot")
    stripped = tmp_path / "robot_only"
    w = _Writer(stripped, 2)
    from tslam.logs.rosbag import _Bag

    with _Bag(path) as bag:
        for topic, record_ns, msg in bag.messages(set(bag.topics) - {"/tslam/whisker_log"}):
            w.write(topic, bag.topics[topic], msg, record_ns)
    w.close()
    with pytest.raises(FormatError, match="give the whisker array"):
        rosbag.read_whisker_bag(stripped)
    back = rosbag.read_whisker_bag(stripped, array=short_whisker_log.array)
    np.testing.assert_array_equal(back.contact, short_whisker_log.contact[:3])
    assert back.meta == {}


def test_cli_convert_then_run_on_the_whisker_bag(short_whisker_log, tmp_path, capsys):
    from tslam import cli
    from tslam.logs import whisker

    npz = whisker.save(short_whisker_log, tmp_path / "short.npz")
    bag = tmp_path / "short.bag"
    assert cli.main(["convert", str(npz), "--out", str(bag)]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {bag}"
    assert cli.main(["convert", str(npz), "--out", str(bag)]) == 2  # never overwritten
    assert "exists" in capsys.readouterr().err
    for method in ("dead-reckoning", "pf"):
        a = run_mod.run(npz, method, seed=1, settings={"n_particles": 20} if method == "pf" else {})
        b = run_mod.run(bag, method, seed=1, settings={"n_particles": 20} if method == "pf" else {})
        np.testing.assert_allclose(b.poses, a.poses, rtol=0, atol=1e-9, err_msg=method)
        assert b.metrics["E_m"] == pytest.approx(a.metrics["E_m"], rel=1e-9)
