"""ROS bags (ROS 1 ``.bag``, ROS 2 ``.db3`` / ``.mcap``) read into the records the CARMEN
reader produces (`protocol.carmen.CarmenLog`), so a bag goes through the replay pipeline
unchanged. Reading uses the ``rosbags`` library (AnyReader; message definitions embedded in
the bag, else the ROS 2 Humble typestore).

What is taken from a bag, for one robot:

* scans: ``sensor_msgs/LaserScan`` on the scan topic (default: the bag's only LaserScan
  topic), stamped with ``header.stamp``. A ROS reading that is NaN, +inf or above
  ``range_max`` is a no-hit beam in mrmap (it becomes ``range_max``); one below
  ``range_min`` (or -inf) stays below it (invalid). ``range_max`` is capped by ``max_range``;
* odometry: ``nav_msgs/Odometry`` on the odom topic (default: the bag's only Odometry
  topic), else ``/tf`` transforms odom frame -> base frame; the pose at each scan is the
  odometry stream linearly interpolated at the scan's stamp (angles unwrapped), held at the
  stream's first / last pose outside it;
* the laser's mount on the robot: the chain of ``/tf_static`` transforms from the base frame
  to the scan's ``header.frame_id`` (or ``laser_offset`` given by the user; none when the
  bag has no /tf_static at all). The mapped frame is the laser's: each scan's odometry pose
  is ``odom (+) mount``, as the CARMEN logs store the laser's pose with each scan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .carmen import DEFAULT_MIN_RANGE, CarmenLog
from .errors import FormatError
from .messages import Pose2, Scan
from .ros_messages import LASER_SCAN_TYPE as LASER_SCAN
from .ros_messages import ODOMETRY_TYPE as ODOMETRY
from .ros_messages import TF_TYPE as TF_MESSAGE

BAG_SUFFIXES = (".bag", ".db3", ".mcap")


@dataclass(frozen=True)
class RobotTopics:
    """Which topics of a bag are one robot's (None: found from the bag's topic types)."""

    robot_id: str = "r0"
    scan_topic: str | None = None
    odom_topic: str | None = None


def parse_robot_topics(text: str) -> RobotTopics:
    """``r0=/r0/scan,/r0/odom`` (the odom topic may be left out) -> RobotTopics."""
    rid, sep, rest = text.partition("=")
    topics = [t.strip() for t in rest.split(",")] if sep else []
    if not sep or not rid.strip() or not 1 <= len(topics) <= 2 or not all(topics):
        raise FormatError(f"robot topics {text!r}: expected ROBOT=SCAN_TOPIC[,ODOM_TOPIC], "
                          "e.g. r0=/r0/scan,/r0/odom")
    return RobotTopics(rid.strip(), topics[0], topics[1] if len(topics) == 2 else None)


def is_bag(path: str | Path) -> bool:
    """A ROS 1 bag file, a ROS 2 bag directory (metadata.yaml) or one of its storage files."""
    path = Path(path)
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
    return path.suffix in BAG_SUFFIXES


def bag_paths(path: str | Path) -> Path:
    """The path AnyReader opens: a ROS 1 file as is, a ROS 2 bag as its directory."""
    path = Path(path)
    if not path.exists():
        raise FormatError(f"{path}: no such bag")
    if path.is_file() and path.suffix in (".db3", ".mcap"):
        if not (path.parent / "metadata.yaml").is_file():
            raise FormatError(f"{path}: a ROS 2 bag needs the metadata.yaml beside it; give "
                              "the bag's directory")
        return path.parent
    return path


def yaw_of(q) -> float:
    """Yaw [rad] of a geometry_msgs/Quaternion (rotation about z)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def stamp_of(header) -> float:
    """A std_msgs/Header's stamp [s]."""
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def compose(a: Pose2, b: Pose2) -> Pose2:
    """a (+) b: pose b given in frame a, expressed in a's parent frame."""
    c, s = math.cos(a[2]), math.sin(a[2])
    t = a[2] + b[2]
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1],
            math.atan2(math.sin(t), math.cos(t)))


def _transform_pose(tf) -> Pose2:
    t = tf.transform.translation
    return (float(t.x), float(t.y), yaw_of(tf.transform.rotation))


def _topic_of(reader, msgtype: str, given: str | None, what: str, path: Path,
              required: bool = True) -> str | None:
    topics = sorted({c.topic for c in reader.connections if c.msgtype == msgtype})
    if given is not None:
        if given not in {c.topic for c in reader.connections}:
            raise FormatError(f"{path}: no topic {given!r} (its {what} topics: "
                              f"{', '.join(topics) or 'none'})")
        return given
    if len(topics) == 1:
        return topics[0]
    if not topics and not required:
        return None
    raise FormatError(f"{path}: {len(topics)} {msgtype} topics ({', '.join(topics) or 'none'}):"
                      f" name the {what} topic")


def _messages(reader, topics: set[str]):
    conns = [c for c in reader.connections if c.topic in topics]
    for conn, _t, raw in reader.messages(connections=conns):
        yield conn.topic, reader.deserialize(raw, conn.msgtype)


def _scan(msg, max_range: float | None, min_range: float, path: Path, k: int) -> Scan:
    ranges = np.asarray(msg.ranges, dtype=np.float32)
    rmax = float(msg.range_max) if max_range is None else min(float(msg.range_max), max_range)
    rmin = max(float(msg.range_min), min_range)
    if not (math.isfinite(rmax) and rmax > rmin) or ranges.size < 2:
        raise FormatError(f"{path}: LaserScan {k}: range_max {msg.range_max} / range_min "
                          f"{msg.range_min} / {ranges.size} beams unusable")
    if not (math.isfinite(msg.angle_increment) and msg.angle_increment != 0.0):
        raise FormatError(f"{path}: LaserScan {k}: angle_increment {msg.angle_increment}")
    ranges = np.where(np.isnan(ranges) | (ranges > msg.range_max), np.float32(rmax), ranges)
    ranges = np.where(ranges < 0.0, np.float32(0.0), np.minimum(ranges, np.float32(rmax)))
    return Scan(stamp_of(msg.header), float(msg.angle_min), float(msg.angle_increment),
                rmin, rmax, ranges.astype(np.float32))


def interpolate_poses(stamps: np.ndarray, track: np.ndarray) -> np.ndarray:
    """Poses [n, 3] of a (t, x, y, theta) track [m, 4] at the stamps (linear, theta
    unwrapped; held at the ends)."""
    order = np.argsort(track[:, 0], kind="stable")
    t, x, y, th = track[order].T
    th = np.unwrap(th)
    out = np.stack([np.interp(stamps, t, x), np.interp(stamps, t, y),
                    np.interp(stamps, t, th)], axis=1)
    out[:, 2] = np.arctan2(np.sin(out[:, 2]), np.cos(out[:, 2]))
    return out


def _mount(static: dict[str, tuple[str, Pose2]], base: str, laser: str, path: Path) -> Pose2:
    """The laser frame's pose in the base frame from child -> (parent, pose) transforms."""
    pose: Pose2 = (0.0, 0.0, 0.0)
    frame = laser
    for _ in range(64):  # a tf tree deeper than this is a loop
        if frame == base:
            return pose
        if frame not in static:
            break
        parent, p = static[frame]
        pose = compose(p, pose)
        frame = parent
    raise FormatError(f"{path}: /tf_static does not connect the laser frame {laser!r} to the "
                      f"base frame {base!r}; give --laser-offset x,y,yaw")


@dataclass(frozen=True)
class BagLog(CarmenLog):
    """A CarmenLog read from a bag, plus where its parts came from (for the report)."""

    topics: dict | None = None
    mount: Pose2 = (0.0, 0.0, 0.0)


def read_bag(path: str | Path, topics: RobotTopics | None = None, *,
             max_range: float | None = None, min_range: float = DEFAULT_MIN_RANGE,
             laser_offset: Pose2 | None = None, odom_frame: str = "odom") -> BagLog:
    """One robot's scans and odometry of a bag as a CarmenLog (see the module docstring).

    max_range: usable-range cutoff [m] (None: each scan's range_max); min_range [m];
    laser_offset (x [m], y [m], yaw [rad]): the mount, overriding /tf_static.
    """
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    topics = topics or RobotTopics()
    try:
        with AnyReader([bag_paths(path)],
                       default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
            scan_topic = _topic_of(reader, LASER_SCAN, topics.scan_topic, "scan", path)
            odom_topic = _topic_of(reader, ODOMETRY, topics.odom_topic, "odom", path,
                                   required=False)
            tf_topics = {c.topic for c in reader.connections if c.msgtype == TF_MESSAGE}
            wanted = {scan_topic} | ({odom_topic} if odom_topic else set()) | tf_topics
            return _collect(reader, path, wanted, scan_topic, odom_topic, max_range,
                            min_range, laser_offset, odom_frame)
    except AnyReaderError as exc:
        raise FormatError(f"{path}: cannot read bag: {exc}") from None


def _collect(reader, path, wanted, scan_topic, odom_topic, max_range, min_range,
             laser_offset, odom_frame) -> BagLog:
    scans: list[Scan] = []
    laser_frames: set[str] = set()
    odom_rows: list[tuple] = []
    base_frames: set[str] = set()
    tf_rows: dict[str, list[tuple]] = {}  # child of odom_frame -> (t, x, y, theta)
    static: dict[str, tuple[str, Pose2]] = {}
    has_static = False
    for topic, msg in _messages(reader, wanted):
        if topic == scan_topic:
            scans.append(_scan(msg, max_range, min_range, path, len(scans)))
            laser_frames.add(msg.header.frame_id)
        elif topic == odom_topic:
            p = msg.pose.pose
            odom_rows.append((stamp_of(msg.header), p.position.x, p.position.y,
                              yaw_of(p.orientation)))
            base_frames.add(msg.child_frame_id)
        elif topic == "/tf_static":
            has_static = True
            for tf in msg.transforms:
                static[tf.child_frame_id.lstrip("/")] = (tf.header.frame_id.lstrip("/"),
                                                         _transform_pose(tf))
        else:
            for tf in msg.transforms:
                if tf.header.frame_id.lstrip("/") == odom_frame:
                    tf_rows.setdefault(tf.child_frame_id.lstrip("/"), []).append(
                        (stamp_of(tf.header), *_transform_pose(tf)))
    if not scans:
        raise FormatError(f"{path}: no LaserScan messages on {scan_topic}")
    if odom_rows:
        track, odom_source = np.array(odom_rows), odom_topic
        base = next(iter(base_frames)).lstrip("/") if base_frames else "base_link"
    elif len(tf_rows) == 1:
        base, rows = next(iter(tf_rows.items()))
        track, odom_source = np.array(rows), f"/tf {odom_frame}->{base}"
    else:
        raise FormatError(f"{path}: no nav_msgs/Odometry topic and no single /tf transform "
                          f"{odom_frame} -> base frame (found children: "
                          f"{', '.join(sorted(tf_rows)) or 'none'}); name --odom-topic")
    laser = next(iter(laser_frames)).lstrip("/")
    if laser_offset is not None:
        mount, mount_source = tuple(float(v) for v in laser_offset), "--laser-offset"
    elif has_static:
        mount, mount_source = _mount(static, base, laser, path), "/tf_static"
    else:
        mount, mount_source = (0.0, 0.0, 0.0), "assumed at the base (no /tf_static)"
    stamps = np.array([s.stamp for s in scans], dtype=np.float64)
    base_odom = interpolate_poses(stamps, track)
    laser_odom = np.array([compose(tuple(p), mount) for p in base_odom.tolist()],
                          dtype=np.float64).reshape(-1, 3)
    return BagLog(path=path, scans=scans, scan_odom=laser_odom, scan_pose=base_odom,
                  odom=track, mount=mount,
                  topics={"scan": scan_topic, "odometry": odom_source, "base_frame": base,
                          "laser_frame": laser, "mount": list(mount),
                          "mount_from": mount_source})
