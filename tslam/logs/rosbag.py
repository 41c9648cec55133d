"""ROS bags, read and written with the ``rosbags`` library (no ROS installation needed).

A bag is a ROS 1 ``.bag`` file, or a ROS 2 bag: its folder (``metadata.yaml`` beside the storage
files) or one storage file, ``.db3`` (SQLite) or ``.mcap``. The layouts and conventions are in
``docs/rosbags.md``; in short:

**Laser bags.** :func:`read_laser_bag` reads ``sensor_msgs/msg/LaserScan`` messages on one topic
and the robot's odometry on another, ``nav_msgs/msg/Odometry`` or ``tf2_msgs/msg/TFMessage``
(the ``odom_frame -> base_frame`` transforms), into the same
:class:`~tslam.logs.carmen.CarmenLog` a CARMEN file gives, so a bag becomes a laser source
exactly as a CARMEN log does (``tslam.sources.laser_source``). Each scan is paired with the
odometry interpolated at its header stamp (linear in x, y and along the shorter arc in heading;
a sample at the very stamp is taken as it is). Scans stamped outside the odometry's time span
are dropped (``meta["n_scans_without_odometry"]``). The laser's mount on the base comes from the
static transforms (``/tf_static``, chained) from the odometry's child frame to the scan's frame;
without one the laser sits at the base's origin (``meta["laser_mount"]`` says which).

Values: a scan's ranges and angles are float32 in a LaserScan; they are widened to float64 as
they are. ROS marks a reading with no return as ``+inf`` (REP 117): it becomes ``range_max``, a
no-return as in CARMEN; ``-inf``, NaN and finite readings below ``range_min`` become NaN (no
reading). Scans keep the bag's order (its record times; ``order="time"`` sorts them by header
stamp). Times: a stamp ``(sec, nanosec)`` is ``ns = sec * 10**9 + nanosec`` integer
nanoseconds, and ``t = ns / 10**9`` rounded once to float64; for stamps since the epoch, where
float64 seconds are coarser than 1 ns, ``seconds_to_ns`` then ``ns_to_seconds`` gives back the
same float.

**Whisker bags.** :func:`write_whisker_bag` writes tslam's whisker log (:mod:`tslam.logs.whisker`)
in a layout of standard messages only (whisker bases as a ``geometry_msgs/msg/PoseArray``,
contacts and swept tips as ``sensor_msgs/msg/PointCloud2`` with float64 fields, odometry as
``nav_msgs/msg/Odometry``), and :func:`read_whisker_bag` reads it back.
"""

from __future__ import annotations

import json
import logging
import math
from fractions import Fraction
from pathlib import Path

import numpy as np

from tslam import geometry
from tslam.errors import FormatError, UsageError
from tslam.logs.carmen import CarmenLog, CarmenOdometry

log = logging.getLogger(__name__)

__all__ = [
    "BAG_SUFFIXES",
    "LASER_SCAN",
    "ODOMETRY",
    "TF_MESSAGE",
    "WHISKER_TOPICS",
    "bag_topics",
    "has_whisker_layout",
    "is_rosbag",
    "ns_to_seconds",
    "read_laser_bag",
    "read_whisker_bag",
    "seconds_to_ns",
    "write_whisker_bag",
]

BAG_SUFFIXES = (".bag", ".db3", ".mcap")
LASER_SCAN = "sensor_msgs/msg/LaserScan"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
_TF_TYPES = (TF_MESSAGE, "tf/msg/tfMessage")
_STATIC_TF_TOPIC = "/tf_static"
ORDERS = ("bag", "time")
_NS = 1_000_000_000


def is_rosbag(path) -> bool:
    """A ``.bag``, ``.db3`` or ``.mcap`` file, or a ROS 2 bag folder (with ``metadata.yaml``)."""
    path = Path(path)
    return path.suffix in BAG_SUFFIXES or (path.is_dir() and (path / "metadata.yaml").is_file())


def seconds_to_ns(t: float) -> int:
    """Float seconds to the nearest integer nanosecond (exact arithmetic, no float rounding)."""
    return round(Fraction(float(t)) * _NS)


def ns_to_seconds(ns: int) -> float:
    """Integer nanoseconds to float seconds, rounded once (Python's int division is exact)."""
    return int(ns) / _NS


def _stamp_ns(stamp) -> int:
    return int(stamp.sec) * _NS + int(stamp.nanosec)


def _yaw(q) -> float:
    """Heading of a quaternion about +z (roll and pitch dropped), as ``tslam.geometry`` does."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


class _Bag:
    """An open bag: its topics, and its messages deserialised; rosbags' errors as FormatError."""

    def __init__(self, path):
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        self.path = Path(path)
        if not self.path.exists():
            raise FormatError(self.path, "no such bag")
        store = Stores.ROS1_NOETIC if self.path.suffix == ".bag" else Stores.LATEST
        try:
            self.reader = AnyReader([self.path], default_typestore=get_typestore(store))
            self.reader.open()
        except Exception as exc:  # rosbags raises several types, all meaning "not a bag"
            raise FormatError(self.path, f"not a readable ROS bag: {exc}") from None
        self.topics = {name: info.msgtype for name, info in self.reader.topics.items()}

    def close(self):
        self.reader.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def listing(self) -> str:
        if not self.topics:
            return "the bag has no topics"
        return "the bag has: " + ", ".join(f"{k} ({v})" for k, v in sorted(self.topics.items()))

    def require(self, topic: str, types, what: str) -> str:
        """The message type on ``topic``; UsageError naming the bag's topics if it is wrong."""
        types = (types,) if isinstance(types, str) else tuple(types)
        if topic not in self.topics:
            raise UsageError(f"{self.path}: no {what} topic {topic!r}; {self.listing()}")
        if self.topics[topic] not in types:
            raise UsageError(
                f"{self.path}: topic {topic!r} holds {self.topics[topic]}, not "
                f"{' or '.join(types)}; {self.listing()}"
            )
        return self.topics[topic]

    def messages(self, topics):
        """``(topic, record time ns, message)`` on ``topics``, in the bag's (record) order."""
        conns = [c for c in self.reader.connections if c.topic in set(topics)]
        if not conns:
            return
        try:
            for conn, record_ns, raw in self.reader.messages(connections=conns):
                yield conn.topic, int(record_ns), self.reader.deserialize(raw, conn.msgtype)
        except Exception as exc:
            raise FormatError(self.path, f"cannot read a message: {exc}") from None


def bag_topics(path) -> dict[str, str]:
    """``{topic: message type}`` of a bag (types as rosbags names them, ``pkg/msg/Type``)."""
    with _Bag(path) as bag:
        return dict(bag.topics)


# ---------------------------------------------------------------- laser bags
def _interpolate_poses(t_ns: np.ndarray, poses: np.ndarray, at_ns: np.ndarray):
    """Poses ``(M, 3)`` at integer times ``at_ns``, from samples ``(t_ns, poses)`` sorted by time.

    Returns ``(poses (M, 3), inside (M,) bool)``; rows outside the samples' span are NaN. A
    time equal to a sample's gives that sample exactly; between samples x and y are linear and
    the heading turns along the shorter arc.
    """
    out = np.full((len(at_ns), 3), np.nan)
    if len(t_ns) == 0:
        return out, np.zeros(len(at_ns), bool)
    hi = np.searchsorted(t_ns, at_ns, side="left")
    inside = (at_ns >= t_ns[0]) & (at_ns <= t_ns[-1])
    exact = inside & (hi < len(t_ns)) & (t_ns[np.minimum(hi, len(t_ns) - 1)] == at_ns)
    out[exact] = poses[hi[exact]]
    between = inside & ~exact
    b = hi[between]
    a = b - 1
    # Integer differences first: nanosecond stamps since the epoch exceed float64's 2**53.
    w = (at_ns[between] - t_ns[a]).astype(float) / (t_ns[b] - t_ns[a]).astype(float)
    pa, pb = poses[a], poses[b]
    out[between, :2] = (1.0 - w)[:, None] * pa[:, :2] + w[:, None] * pb[:, :2]
    turn = geometry.wrap_angle(pb[:, 2] - pa[:, 2])
    out[between, 2] = geometry.wrap_angle(pa[:, 2] + w * turn)
    return out, inside


def _planar(translation, rotation) -> np.ndarray:
    return np.array([float(translation.x), float(translation.y), _yaw(rotation)])


def _mount(static: dict, base_frame: str, laser_frame: str) -> np.ndarray | None:
    """The laser frame's pose in the base frame through a chain of static transforms, or None.

    ``static`` maps a child frame to ``(parent frame, planar pose in the parent)``.
    """
    pose = np.zeros(3)
    frame, seen = laser_frame, set()
    while frame != base_frame:
        if frame not in static or frame in seen:
            return None
        seen.add(frame)
        parent, in_parent = static[frame]
        pose = geometry.compose(in_parent, pose)
        frame = parent
    return pose


def read_laser_bag(
    path,
    scan_topic: str = "/scan",
    odom_topic: str = "/odom",
    order: str = "bag",
    odom_frame: str = "odom",
    base_frame: str | None = None,
) -> CarmenLog:
    """Read the laser scans and odometry of a ROS bag into a :class:`CarmenLog`.

    ``scan_topic`` carries ``sensor_msgs/msg/LaserScan``; ``odom_topic`` carries
    ``nav_msgs/msg/Odometry`` (the pose of its ``child_frame_id``), or tf messages, of which the
    ``odom_frame -> base_frame`` transforms are the odometry (``base_frame`` defaults to
    ``base_link`` there; for an Odometry topic it defaults to the messages' child frame).
    ``order``: ``"bag"`` (the bag's record order) or ``"time"`` (sorted by header stamp).

    Raises :class:`UsageError` naming the bag's topics when a topic is missing or of another
    type, and :class:`FormatError` for an unreadable bag or one without usable scans.
    """
    if order not in ORDERS:
        raise UsageError(f"unknown order {order!r} (choose from {', '.join(ORDERS)})")
    scans, odom, static = [], [], {}
    with _Bag(path) as bag:
        bag.require(scan_topic, LASER_SCAN, "laser scan")
        odom_type = bag.require(odom_topic, (ODOMETRY, *_TF_TYPES), "odometry")
        odom_is_tf = odom_type != ODOMETRY
        if odom_is_tf and base_frame is None:
            base_frame = "base_link"
        topics = {scan_topic, odom_topic}
        if bag.topics.get(_STATIC_TF_TOPIC) in _TF_TYPES:
            topics.add(_STATIC_TF_TOPIC)
        for topic, record_ns, msg in bag.messages(topics):
            if topic == scan_topic:
                scans.append((record_ns, msg))
            elif topic == odom_topic and not odom_is_tf:
                odom.append((_stamp_ns(msg.header.stamp), record_ns, msg.child_frame_id, msg))
            elif topic == odom_topic:
                for tf in msg.transforms:
                    if tf.header.frame_id == odom_frame and tf.child_frame_id == base_frame:
                        odom.append((_stamp_ns(tf.header.stamp), record_ns, base_frame, tf))
            if topic == _STATIC_TF_TOPIC:
                for tf in msg.transforms:
                    static[tf.child_frame_id] = (
                        tf.header.frame_id,
                        _planar(tf.transform.translation, tf.transform.rotation),
                    )
        where = bag.path
    if not scans:
        raise FormatError(where, f"no messages on the scan topic {scan_topic!r}")
    if not odom:
        what = f"{odom_frame} -> {base_frame} transforms" if odom_is_tf else "messages"
        raise FormatError(where, f"no odometry {what} on {odom_topic!r}")
    if base_frame is None:
        base_frame = odom[0][2]

    # Odometry, sorted by stamp for interpolation (a stable sort: ties keep the bag's order).
    odom.sort(key=lambda row: row[0])
    odom_ns = np.array([row[0] for row in odom], dtype=np.int64)
    if odom_is_tf:
        odom_pose = np.array(
            [_planar(m.transform.translation, m.transform.rotation) for *_, m in odom]
        )
        tv = rv = np.zeros(len(odom))
    else:
        odom_pose = np.array(
            [_planar(m.pose.pose.position, m.pose.pose.orientation) for *_, m in odom]
        )
        tv = np.array([float(m.twist.twist.linear.x) for *_, m in odom])
        rv = np.array([float(m.twist.twist.angular.z) for *_, m in odom])

    stamps = np.array([_stamp_ns(m.header.stamp) for _, m in scans], dtype=np.int64)
    seq = np.arange(len(scans))
    if order == "time":
        seq = np.argsort(stamps, kind="stable")
    at_scan, inside = _interpolate_poses(odom_ns, odom_pose, stamps[seq])
    keep = seq[inside]
    n_dropped = int(len(seq) - len(keep))
    if n_dropped:
        log.info("%s: %d scans stamped outside the odometry's time span dropped", where, n_dropped)
    if len(keep) == 0:
        raise FormatError(where, "no scan is stamped within the odometry's time span")
    at_scan = at_scan[inside]

    laser_frames = {scans[i][1].header.frame_id for i in keep}
    if len(laser_frames) != 1:
        raise FormatError(where, f"scans on {scan_topic!r} come in several frames {laser_frames}")
    laser_frame = laser_frames.pop()
    if laser_frame in ("", base_frame):
        mount, mount_from = np.zeros(3), "the scans' frame is the base frame"
    else:
        mount = _mount(static, base_frame, laser_frame)
        mount_from = f"{_STATIC_TF_TOPIC} {base_frame} -> {laser_frame}"
        if mount is None:
            mount, mount_from = np.zeros(3), f"none found ({base_frame} -> {laser_frame}): zero"
            log.warning(
                "%s: no static transform %s -> %s; the laser sits at the base's origin",
                where,
                base_frame,
                laser_frame,
            )
    # A zero mount leaves the poses as they are: composing would round the heading's wrap.
    laser_pose = at_scan.copy() if not np.any(mount) else geometry.compose(at_scan, mount)

    width = max(len(scans[i][1].ranges) for i in keep)
    ranges = np.full((len(keep), width), np.nan)
    numbers = np.empty((len(keep), 4))
    for row, i in enumerate(keep):
        msg = scans[i][1]
        r = np.asarray(msg.ranges, dtype=np.float32).astype(np.float64)
        r[r == np.inf] = float(msg.range_max)
        with np.errstate(invalid="ignore"):
            r[~np.isfinite(r) | (r < float(msg.range_min))] = np.nan
        ranges[row, : len(r)] = r
        numbers[row] = [msg.angle_min, msg.angle_increment, msg.range_max, len(r)]
    t = np.array([ns_to_seconds(ns) for ns in stamps[keep]])
    t_record = np.array([ns_to_seconds(scans[i][0]) for i in keep])
    step = np.diff(t)
    n_back = int(np.sum(step < 0))
    meta = {
        "path": str(where),
        "format": "rosbag1" if Path(where).suffix == ".bag" else "rosbag2",
        "order": order,
        "scan_topic": scan_topic,
        "odom_topic": odom_topic,
        "odom_type": odom_type,
        "laser_frame": laser_frame,
        "base_frame": base_frame,
        "laser_mount": mount.tolist(),
        "laser_mount_from": mount_from,
        "n_scans": len(keep),
        "n_odom": len(odom),
        "n_scans_without_odometry": n_dropped,
        "n_backward_scans": n_back,
        "max_backward_s": float(-step[step < 0].min()) if n_back else 0.0,
    }
    odometry = CarmenOdometry(
        t=np.array([ns_to_seconds(ns) for ns in odom_ns]),
        t_logger=np.array([ns_to_seconds(row[1]) for row in odom]),
        pose=odom_pose,
        tv=tv,
        rv=rv,
        accel=np.zeros(len(odom)),
        line=np.arange(1, len(odom) + 1, dtype=np.int64),
    )
    return CarmenLog(
        t=t,
        t_logger=t_record,
        odom_pose=at_scan,
        laser_pose=laser_pose,
        ranges=ranges,
        n_beams=numbers[:, 3].astype(np.int64),
        angle_min=numbers[:, 0].copy(),
        angle_increment=numbers[:, 1].copy(),
        max_range=numbers[:, 2].copy(),
        message=np.full(len(keep), "LaserScan", dtype="<U11"),
        line=(keep + 1).astype(np.int64),
        odom=odometry,
        meta=meta,
    )


# ---------------------------------------------------------------- whisker bags
#: The whisker layout's topics (docs/rosbags.md). Every message of a whisk has its stamp.
WHISKER_TOPICS = {
    "base": "/whiskers/base",  # geometry_msgs/msg/PoseArray, head frame: each whisker's base
    "contacts": "/whiskers/contacts",  # sensor_msgs/msg/PointCloud2, head frame, one per whisker
    "sweep": "/whiskers/sweep",  # sensor_msgs/msg/PointCloud2, head frame, S per whisker
    "contacts_true": "/whiskers/contacts_true",  # PointCloud2 like contacts (optional)
    "odom": "/odom",  # nav_msgs/msg/Odometry, odom -> head: the raw odometry, dead-reckoned
    "ground_truth": "/ground_truth",  # nav_msgs/msg/Odometry, map -> head (optional)
    "log": "/tslam/whisker_log",  # std_msgs/msg/String, once: JSON of the array and meta
}
WHISKER_BAG_FORMAT = "tslam-whisker-bag"
WHISKER_BAG_VERSION = 1
HEAD_FRAME = "head"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"
POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"
STRING = "std_msgs/msg/String"
#: PointField datatypes (sensor_msgs/msg/PointField) and their numpy types.
_POINT_FIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_CONTACT_FIELDS = (("x", 8), ("y", 8), ("z", 8), ("whisker", 6), ("contact", 2), ("deflection", 8))
_SWEEP_FIELDS = (("x", 8), ("y", 8), ("z", 8), ("whisker", 6), ("sample", 6))


class _MessageWriter:
    """Builds standard messages and writes them to a new ROS 1 (``.bag``) or ROS 2 bag."""

    def __init__(self, path: Path, storage: str):
        from rosbags.rosbag1 import Writer as Writer1
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2
        from rosbags.typesys import Stores, get_typestore

        self.ros1 = path.suffix == ".bag"
        self.ts = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.LATEST)
        self.types = self.ts.types
        if path.exists():
            raise UsageError(f"{path} exists; a bag is never overwritten")
        if self.ros1:
            self.writer = Writer1(path)
        else:
            plugins = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
            if storage not in plugins:
                raise UsageError(f"unknown ROS 2 storage {storage!r} (choose sqlite3 or mcap)")
            self.writer = Writer2(path, version=9, storage_plugin=plugins[storage])
        self.writer.open()
        self.connections = {}

    def header(self, ns: int, frame: str):
        stamp = self.types["builtin_interfaces/msg/Time"](sec=ns // _NS, nanosec=ns % _NS)
        extra = {"seq": 0} if self.ros1 else {}
        return self.types["std_msgs/msg/Header"](**extra, stamp=stamp, frame_id=frame)

    def pose(self, position, yaw: float, pitch: float = 0.0):
        T = self.types
        cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
        cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
        x, y, z = (float(v) for v in position)
        return T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=x, y=y, z=z),
            orientation=T["geometry_msgs/msg/Quaternion"](
                x=-sp * sy, y=sp * cy, z=cp * sy, w=cp * cy
            ),
        )

    def odometry(self, ns: int, frame: str, pose):
        T = self.types
        zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        return T[ODOMETRY](
            header=self.header(ns, frame),
            child_frame_id=HEAD_FRAME,
            pose=T["geometry_msgs/msg/PoseWithCovariance"](
                pose=self.pose((pose[0], pose[1], 0.0), pose[2]), covariance=np.zeros(36)
            ),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=zero, angular=zero),
                covariance=np.zeros(36),
            ),
        )

    def cloud(self, ns: int, fields, columns: dict):
        """A PointCloud2 of little-endian packed ``fields`` (name, PointField datatype)."""
        T = self.types
        formats = [np.dtype(_POINT_FIELD_TYPES[k]).newbyteorder("<") for _, k in fields]
        dtype = np.dtype({"names": [n for n, _ in fields], "formats": formats})
        n = len(next(iter(columns.values())))
        packed = np.zeros(n, dtype)
        for name, _ in fields:
            packed[name] = columns[name]
        return T[POINT_CLOUD2](
            header=self.header(ns, HEAD_FRAME),
            height=1,
            width=n,
            fields=[
                T["sensor_msgs/msg/PointField"](
                    name=name, offset=dtype.fields[name][1], datatype=kind, count=1
                )
                for name, kind in fields
            ],
            is_bigendian=False,
            point_step=dtype.itemsize,
            row_step=dtype.itemsize * n,
            data=np.frombuffer(packed.tobytes(), dtype=np.uint8),
            is_dense=False,
        )

    def write(self, topic: str, msgtype: str, msg, ns: int):
        if topic not in self.connections:
            self.connections[topic] = self.writer.add_connection(topic, msgtype, typestore=self.ts)
        data = (self.ts.serialize_ros1 if self.ros1 else self.ts.serialize_cdr)(msg, msgtype)
        self.writer.write(self.connections[topic], ns, data)

    def close(self):
        self.writer.close()


def write_whisker_bag(whisker_log, path, storage: str = "sqlite3") -> Path:
    """Write a whisker log (:class:`tslam.logs.whisker.WhiskerLog`) to a bag in the whisker
    layout (``WHISKER_TOPICS``, ``docs/rosbags.md``).

    ``path`` ending in ``.bag`` makes a ROS 1 bag; anything else a ROS 2 bag folder with
    ``storage`` ``"sqlite3"`` (``.db3``) or ``"mcap"``. The raw odometry increments go out as
    their dead reckoning from the origin (odometry poses, as a robot publishes them). Times go
    out as integer nanoseconds (:func:`seconds_to_ns`).
    """
    path = Path(path)
    array = whisker_log.array
    writer = _MessageWriter(path, storage)
    try:
        stamps = [seconds_to_ns(t) for t in whisker_log.t]
        odom = np.zeros((whisker_log.n_whisks, 3))
        for i in range(1, whisker_log.n_whisks):
            odom[i] = geometry.compose(odom[i - 1], whisker_log.odom_raw[i])
        document = {
            "format": WHISKER_BAG_FORMAT,
            "version": WHISKER_BAG_VERSION,
            "array": array.to_dict(),
            "meta": whisker_log.meta,
        }
        text = json.dumps(document, sort_keys=True, default=float)
        writer.write(WHISKER_TOPICS["log"], STRING, writer.types[STRING](data=text), stamps[0])
        bases = [
            writer.pose(array.base[k], array.rest_yaw[k], -array.elevation[k])
            for k in range(array.n_whiskers)
        ]
        w, s = array.n_whiskers, whisker_log.sweep_tips.shape[2]
        whisker = np.arange(w)
        for i, ns in enumerate(stamps):
            base = writer.types[POSE_ARRAY](header=writer.header(ns, HEAD_FRAME), poses=bases)
            writer.write(WHISKER_TOPICS["base"], POSE_ARRAY, base, ns)
            for key, points in (
                ("contacts", whisker_log.contact_est),
                ("contacts_true", whisker_log.contact_true),
            ):
                if points is None:
                    continue
                columns = {
                    "x": points[i, :, 0],
                    "y": points[i, :, 1],
                    "z": np.where(whisker_log.contact[i], 0.0, np.nan),
                    "whisker": whisker,
                    "contact": whisker_log.contact[i],
                    "deflection": whisker_log.deflection[i],
                }
                cloud = writer.cloud(ns, _CONTACT_FIELDS, columns)
                writer.write(WHISKER_TOPICS[key], POINT_CLOUD2, cloud, ns)
            tips = whisker_log.sweep_tips[i].reshape(-1, 2)
            columns = {
                "x": tips[:, 0],
                "y": tips[:, 1],
                "z": np.zeros(w * s),
                "whisker": np.repeat(whisker, s),
                "sample": np.tile(np.arange(s), w),
            }
            writer.write(
                WHISKER_TOPICS["sweep"], POINT_CLOUD2, writer.cloud(ns, _SWEEP_FIELDS, columns), ns
            )
            writer.write(WHISKER_TOPICS["odom"], ODOMETRY, writer.odometry(ns, "odom", odom[i]), ns)
            if whisker_log.pose_gt is not None:
                gt = writer.odometry(ns, "map", whisker_log.pose_gt[i])
                writer.write(WHISKER_TOPICS["ground_truth"], ODOMETRY, gt, ns)
    except BaseException:
        writer.writer.abort()
        raise
    writer.close()
    return path


def _cloud_columns(msg, where) -> dict[str, np.ndarray]:
    """The fields of a PointCloud2 as arrays of its points (any field order, either endianness)."""
    order = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for f in msg.fields:
        if f.datatype not in _POINT_FIELD_TYPES or f.count != 1:
            raise FormatError(where, f"PointCloud2 field {f.name!r}: unsupported datatype or count")
        names.append(f.name)
        formats.append(np.dtype(_POINT_FIELD_TYPES[f.datatype]).newbyteorder(order))
        offsets.append(f.offset)
    dtype = np.dtype(
        {"names": names, "formats": formats, "offsets": offsets, "itemsize": msg.point_step}
    )
    n = int(msg.width) * int(msg.height)
    packed = np.frombuffer(bytes(msg.data), dtype=dtype, count=n)
    return {name: packed[name].astype(np.float64) for name in names}


def has_whisker_layout(path) -> bool:
    """Whether the bag holds the whisker layout's contact topic."""
    with _Bag(path) as bag:
        return bag.topics.get(WHISKER_TOPICS["contacts"]) == POINT_CLOUD2


def read_whisker_bag(path, array=None):
    """Read a bag in the whisker layout back into a :class:`tslam.logs.whisker.WhiskerLog`.

    The whisker array (lengths and sweep amplitudes, which no standard message holds) comes from
    the bag's ``/tslam/whisker_log`` document, or from ``array`` (a
    :class:`~tslam.robot.array.WhiskerArray`, a packaged array name or a file) for a bag made by
    a robot. Raises FormatError naming the bag and the topic or whisk at fault.
    """
    from tslam.logs import whisker
    from tslam.robot.array import WhiskerArray, load_array

    per_topic: dict[str, list] = {}
    with _Bag(path) as bag:
        for key in ("contacts", "sweep", "odom"):
            bag.require(WHISKER_TOPICS[key], POINT_CLOUD2 if key != "odom" else ODOMETRY, key)
        for topic, _, msg in bag.messages(set(WHISKER_TOPICS.values())):
            per_topic.setdefault(topic, []).append(msg)
        where = bag.path
    meta = {}
    documents = per_topic.get(WHISKER_TOPICS["log"], [])
    if documents:
        try:
            document = json.loads(documents[0].data)
        except json.JSONDecodeError as exc:
            raise FormatError(where, f"{WHISKER_TOPICS['log']}: not JSON ({exc})") from None
        if document.get("format") != WHISKER_BAG_FORMAT:
            raise FormatError(
                where, f"{WHISKER_TOPICS['log']}: not a {WHISKER_BAG_FORMAT} document"
            )
        meta = dict(document.get("meta") or {})
        if array is None:
            array = WhiskerArray.from_dict(document["array"], f"{where}: {WHISKER_TOPICS['log']}")
    if array is None:
        raise FormatError(
            where, f"no {WHISKER_TOPICS['log']} document: give the whisker array (array=...)"
        )
    if not isinstance(array, WhiskerArray):
        array = load_array(array)

    contacts = per_topic[WHISKER_TOPICS["contacts"]]
    n, w = len(contacts), array.n_whiskers
    stamps = [_stamp_ns(m.header.stamp) for m in contacts]
    for key in ("sweep", "odom", "contacts_true", "ground_truth"):
        msgs = per_topic.get(WHISKER_TOPICS[key])
        if msgs is None and key in ("contacts_true", "ground_truth"):
            continue
        if len(msgs) != n or [_stamp_ns(m.header.stamp) for m in msgs] != stamps:
            raise FormatError(where, f"{WHISKER_TOPICS[key]} does not have one message per whisk")

    def contact_arrays(msgs):
        hit = np.zeros((n, w), bool)
        points = np.full((n, w, 2), np.nan)
        bend = np.zeros((n, w))
        for i, msg in enumerate(msgs):
            c = _cloud_columns(msg, where)
            k = c["whisker"].astype(int)
            if len(k) != w or sorted(k) != list(range(w)):
                raise FormatError(
                    where, f"whisk {i}: the contact cloud must hold whiskers 0..{w - 1}"
                )
            hit[i, k] = c["contact"] != 0
            points[i, k] = np.stack([c["x"], c["y"]], -1)
            bend[i, k] = c["deflection"]
        points[~hit] = np.nan
        return hit, points, bend

    contact, contact_est, deflection = contact_arrays(contacts)
    contact_true = None
    if WHISKER_TOPICS["contacts_true"] in per_topic:
        contact_true = contact_arrays(per_topic[WHISKER_TOPICS["contacts_true"]])[1]
    sweep_tips = np.full((n, w, whisker.N_SWEEP_POINTS, 2), np.nan)
    for i, msg in enumerate(per_topic[WHISKER_TOPICS["sweep"]]):
        c = _cloud_columns(msg, where)
        sweep_tips[i, c["whisker"].astype(int), c["sample"].astype(int)] = np.stack(
            [c["x"], c["y"]], -1
        )

    def poses(msgs):
        return np.array([_planar(m.pose.pose.position, m.pose.pose.orientation) for m in msgs])

    odom = poses(per_topic[WHISKER_TOPICS["odom"]])
    odom_raw = np.zeros((n, 3))
    odom_raw[1:] = geometry.ominus(odom[1:], odom[:-1])
    gt = per_topic.get(WHISKER_TOPICS["ground_truth"])
    log = whisker.WhiskerLog.__new__(whisker.WhiskerLog)
    log.t = np.array([ns_to_seconds(ns) for ns in stamps])
    log.odom_raw, log.contact, log.contact_est = odom_raw, contact, contact_est
    log.sweep_tips, log.deflection, log.array, log.meta = sweep_tips, deflection, array, meta
    log.pose_gt = None if gt is None else poses(gt)
    log.contact_true = contact_true
    whisker.validate(log, where)
    return log
