"""`mrmap replay FILE.mcap`: the mapping pipeline re-run from a recording's raw data.

A recording (`--record`, `mrmap record`) holds each robot's raw scans and odometry as the
fleet's own msgpack messages (`/mrmap/robot/<id>/raw/scan`, `/raw/odom`; see
deploy.viewer.raw_record), its poses and, in simulation, its true poses. The replay pairs
every scan with the odometry of its stamp (interpolated between the two nearest odometry
messages), starts each robot at its first recorded pose (the known initial pose an agent
starts from), and runs every scan, in stamp order over all robots, through one SerialMapper
(the serial pipeline: PositionUpdate -> Optimization -> gated RegisterScan on one map).

Outputs in `out`: map.pgm/yaml/png, robot_<id>.tum (+ .truth.tum when recorded) and
report.json (ATE per robot against the recorded truth, the counts, the recording's own
figures: scans, registrations, poses per robot).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mrmap.protocol.codec import decode
from mrmap.protocol.errors import DecodeError, MrmapError
from mrmap.protocol.messages import Odometry, PoseStamped, Scan

from .viewer.raw_record import RECORDING_METADATA_NAME
from .viewer.scan_pack import SCAN_PACK_SCHEMA, unpack_scan

TOPIC = "/mrmap/robot/"


class RecordingError(MrmapError):
    """A recording that cannot be replayed (unreadable, or without raw scans)."""


@dataclass
class RecordedRobot:
    robot_id: str
    scans: list[Scan] = field(default_factory=list)
    odom: list[tuple[float, float, float]] = field(default_factory=list)  # stamp, pose
    odom_stamps: list[float] = field(default_factory=list)
    poses: list[tuple[float, tuple]] = field(default_factory=list)  # (stamp, pose)
    truth: list[tuple[float, tuple]] = field(default_factory=list)
    registrations: int = 0

    def initial_pose(self) -> tuple[float, float, float]:
        """The earliest recorded pose (an agent's known initial pose), else the origin."""
        if not self.poses:
            return (0.0, 0.0, 0.0)
        return min(self.poses, key=lambda p: p[0])[1]

    def odometry_at(self, stamps: np.ndarray) -> np.ndarray:
        """Odometry poses [n, 3] at the stamps: linear between the nearest two messages
        (theta unwrapped first), held beyond the ends."""
        order = np.argsort(self.odom_stamps, kind="stable")
        t = np.asarray(self.odom_stamps, dtype=np.float64)[order]
        p = np.asarray(self.odom, dtype=np.float64).reshape(-1, 3)[order]
        theta = np.unwrap(p[:, 2])
        out = np.stack([np.interp(stamps, t, p[:, 0]), np.interp(stamps, t, p[:, 1]),
                        np.interp(stamps, t, theta)], axis=1)
        out[:, 2] = (out[:, 2] + math.pi) % (2 * math.pi) - math.pi
        return out


def is_recording(path: Path) -> bool:
    """Whether an MCAP file is an mrmap recording (it has mrmap's raw-data topics) rather than
    a ROS 2 bag stored as MCAP (read by protocol.rosbag); an unreadable file counts as a
    recording, so that its reader says what is wrong with it."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:  # noqa: BLE001 - the mcap reader's own errors: let the reader report
        return True
    if summary is None:
        return True
    return any(c.topic.startswith(TOPIC) for c in summary.channels.values())


def recorded_metadata(path: Path) -> dict[str, str]:
    """The recording's metadata record (raw_record.RECORDING_METADATA_NAME; {}: none)."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            records = [m for m in make_reader(f).iter_metadata()
                       if m.name == RECORDING_METADATA_NAME]
    except Exception as e:  # noqa: BLE001 - the mcap reader's own errors
        raise RecordingError(f"{path}: not a readable MCAP file ({type(e).__name__}: "
                             f"{e})") from None
    return dict(records[-1].metadata) if records else {}


def recorded_config(path: Path):
    """The MappingConfig a recording names: its resolved config when written (demo,
    replay LOG), else its preset's, else None (an older recording, `mrmap record` without
    --preset); RecordingError for a config or preset that does not check."""
    from mrmap.mapping.config import MappingConfig
    from mrmap.mapping.config_check import config_from_dict
    from mrmap.mapping.presets import preset

    meta = recorded_metadata(path)
    name, text = recorded_preset(path, meta), meta.get("mapping_config")
    if text is None:
        return None if name is None else preset(name)
    try:
        return config_from_dict(MappingConfig, json.loads(text), "recorded mapping config")
    except (ValueError, MrmapError) as e:
        raise RecordingError(f"{path}: its recorded mapping config does not check ({e})") \
            from None


def recorded_preset(path: Path, meta: dict[str, str] | None = None) -> str | None:
    """The mapping preset written into a recording's metadata, or None (see
    recorded_config); RecordingError for a name that is not a preset."""
    from mrmap.mapping.presets import Preset

    meta = recorded_metadata(path) if meta is None else meta
    name = meta.get("preset")
    if name is not None and name not in {p.value for p in Preset}:
        raise RecordingError(f"{path}: recorded preset {name!r} is not one of "
                             f"{', '.join(p.value for p in Preset)}")
    return name


def read_recording(path: Path) -> dict[str, RecordedRobot]:
    """Every robot's recorded raw data, poses and truth (RecordingError if unreadable)."""
    from mcap.reader import make_reader

    robots: dict[str, RecordedRobot] = {}
    try:
        with open(path, "rb") as f:
            for schema, channel, message in make_reader(f).iter_messages():
                if not channel.topic.startswith(TOPIC):
                    continue
                rid, _, what = channel.topic[len(TOPIC):].partition("/")
                robot = robots.get(rid) or robots.setdefault(rid, RecordedRobot(rid))
                _take(robot, what, message.data, schema.name if schema else "")
    except (OSError, ValueError) as e:
        raise RecordingError(f"{path}: not a readable MCAP file ({e})") from None
    except Exception as e:  # noqa: BLE001 - the mcap reader's own errors
        raise RecordingError(f"{path}: not a readable MCAP file ({type(e).__name__}: "
                             f"{e})") from None
    robots = {rid: r for rid, r in robots.items() if r.scans}
    if not robots:
        raise RecordingError(f"{path} holds no raw scans: record with --record while the "
                             "robots run (a recorder asks simulated robots for them)")
    for r in robots.values():
        if not r.odom:
            raise RecordingError(f"{path}: robot {r.robot_id} has raw scans but no odometry")
    return robots


def _take(robot: RecordedRobot, what: str, data: bytes, schema: str = "") -> None:
    try:
        if what == "raw/scan":  # compact (scan_pack) since session 8, the codec's before
            robot.scans.append(unpack_scan(data) if schema == SCAN_PACK_SCHEMA
                               else decode(data, expected_type=Scan))
        elif what == "raw/odom":
            odom = decode(data, expected_type=Odometry)
            robot.odom_stamps.append(odom.stamp)
            robot.odom.append(odom.pose)
        elif what == "pose":
            msg = decode(data, expected_type=PoseStamped)
            robot.poses.append((msg.stamp, msg.pose))
        elif what == "truth":
            msg = decode(data, expected_type=PoseStamped)
            robot.truth.append((msg.stamp, msg.pose))
        elif what == "register":
            robot.registrations += 1
    except DecodeError:
        return  # a damaged message: skipped, as a live subscriber would


def replay_recording(path: Path, out: Path, matcher: str = "hector",
                     use_odometry: bool = True) -> dict:
    """Re-run the serial pipeline on a recording with the mapping config it names
    (recorded_config; the simulation preset when it names none); write the outputs; return
    the report."""
    from mrmap.mapping.matching import MatcherKind
    from mrmap.mapping.pipeline import SerialMapper
    from mrmap.mapping.presets import Preset, preset

    from . import outputs
    from .serial import store_for

    robots = read_recording(Path(path))
    meta = recorded_metadata(Path(path))
    recorded = recorded_config(Path(path))
    preset_name = meta.get("preset") or Preset.SIMULATION.value
    config = recorded if recorded is not None else preset(preset_name)
    store = store_for(config.grid)
    mapper = SerialMapper(store, {rid: r.initial_pose() for rid, r in robots.items()},
                          MatcherKind(matcher), use_odometry, config)
    order = []
    for rid, r in robots.items():
        r.scans.sort(key=lambda s: s.stamp)
        stamps = np.array([s.stamp for s in r.scans], dtype=np.float64)
        odom = [tuple(p) for p in r.odometry_at(stamps).tolist()]
        order += [(s.stamp, rid, s, o) for s, o in zip(r.scans, odom, strict=True)]
    order.sort(key=lambda e: (e[0], e[1]))
    for _stamp, rid, scan, odom in order:
        mapper.process(rid, scan, odom)
    trajectories = mapper.trajectories()
    truths = {}
    for rid, r in robots.items():
        if r.truth:
            r.truth.sort(key=lambda p: p[0])
            truths[rid] = (np.array([t for t, _ in r.truth], dtype=np.float64),
                           np.array([p for _, p in r.truth], dtype=np.float64).reshape(-1, 3))
    out = Path(out)
    outputs.write_map(out, store, trajectories, truths or None)
    for rid, (stamps, poses) in trajectories.items():
        ts, tp = truths.get(rid, (None, None))
        outputs.write_trajectories(out, rid, stamps, poses, tp, ts)
    report = outputs.evaluate_run(store, None, None, trajectories, truths or None,
                                  {rid: c.as_dict() for rid, c in mapper.counters.items()},
                                  config)
    report.update({
        "mode": "mcap",
        "recording": str(path),
        "preset": preset_name,
        "preset_from": ("recorded config" if "mapping_config" in meta else "recording")
        if recorded is not None else "default",
        "recorded": {rid: {"raw_scans": len(r.scans), "odometry": len(r.odom),
                           "poses": len(r.poses), "registrations": r.registrations,
                           "truth": len(r.truth)} for rid, r in robots.items()},
    })
    outputs.write_report(out, report)
    return report
