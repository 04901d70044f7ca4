"""With --record: the fleet's own messages into the MCAP file as they travel, beside the
Foxglove-schema topics (deploy.viewer.foxglove_bridge): what a later re-run needs.

Topics `/mrmap/robot/<id>/register`, `/raw/odom`, `/pose` and `/truth` carry the
messages' msgpack bytes unchanged (message encoding "msgpack", protocol.codec decodes
them); `/raw/scan` carries each scan in the compact form of deploy.viewer.scan_pack
(ranges to 0.5 mm: the raw scans were ~80 % of a compressed recording); one channel per
topic, made on its first message. The samples wait in
Zenoh ring channels (no Python on Zenoh's threads: 12 robots send ~2,000 a second, and a
callback each took the GIL from the viewer's other threads and held up Zenoh's receiving
thread behind it) and the recorder's own thread logs them every RECORD_DRAIN_PERIOD_S; the
replay orders by the messages' stamps, so the drain's delay is harmless. The
recorder's liveliness token asks agents with a simulated or logged sensor for their raw
frames (robot_agent.scan_stream.RawFrameStream; a driver publishes them anyway): those come
several frames a put on `raw/frames` (RawFrames) and are written frame by frame on the same
`raw/odom` and `raw/scan` topics as a driver's, so a recording reads the same either way.
Such a batch also carries each frame's pose and truth, written on `/pose` and `/truth` as
the agent's PoseStamped bytes: the recorder subscribes to no robot's 40 Hz pose and truth
keys but those of a robot whose poses come no other way (POSE_KINDS, declared by the drain
that logs a driver's first raw scan or odometry of it, or its first batch without poses,
an older agent's: what that robot posed before, within a drain period, is not recorded;
docs/decisions/0010): a subscription on every robot's pose key would make every agent put
its 40 Hz poses over a link for the recorder's sake.
"""

from __future__ import annotations

import threading

import foxglove
import zenoh

from mrmap.protocol import keys
from mrmap.protocol.codec import KIND_TYPES, decode_for_key, encode
from mrmap.protocol.errors import DecodeError, KeyExprError
from mrmap.protocol.messages import Odometry, PoseStamped, RawFrames

from .scan_pack import SCAN_PACK_SCHEMA, pack_scan, pack_scan_message

# subscribed for every robot; the pose and truth of a robot whose agent batches its frames
# come inside them (RawFrames.poses, .truth)
RECORDED_KINDS = (keys.KeyKind.REGISTER, keys.KeyKind.RAW_SCAN, keys.KeyKind.RAW_ODOM,
                  keys.KeyKind.RAW_FRAMES)
# subscribed per robot, for a robot whose raw frames come from a driver (raw/scan, raw/odom)
# or in batches without poses
DRIVER_KINDS = (keys.KeyKind.RAW_SCAN, keys.KeyKind.RAW_ODOM)
POSE_KINDS = (keys.KeyKind.POSE, keys.KeyKind.TRUTH)
TOPIC_PREFIX = "/mrmap/"
# the MCAP metadata record naming how the recorded fleet mapped: {"preset": "simulation" or
# "real_logs"} and, from `demo` and `replay LOG`, "mapping_config": the resolved
# MappingConfig as JSON; `mrmap replay FILE.mcap` maps with the same
RECORDING_METADATA_NAME = "mrmap"
SCHEMA_ENCODING = "mrmap-msgpack"  # protocol.codec's wire form; the schema names the type
RECORD_DRAIN_PERIOD_S = 0.1
# per recorded kind: 12 robots at 40 Hz fill it in ~34 s undrained (a full ring drops its
# oldest: a starved recorder loses samples, it never blocks Zenoh); batches of raw frames
# (RawFrames, up to ~55 KB: 22 frames of a 541-beam laser) come ~1.8 a second a robot: 12
# robots fill theirs in ~95 s
RECORD_CHANNEL_SAMPLES = 16384
RAW_FRAMES_CHANNEL_SAMPLES = 2048


def schema_for(kind: keys.KeyKind) -> foxglove.Schema:
    if kind is keys.KeyKind.RAW_SCAN:
        return foxglove.Schema(name=SCAN_PACK_SCHEMA, encoding=SCHEMA_ENCODING,
                               data=b"mrmap.deploy.viewer.scan_pack (schema version 1)")
    name = KIND_TYPES[kind].__name__
    return foxglove.Schema(name=f"mrmap.{name}", encoding=SCHEMA_ENCODING,
                           data=f"mrmap.protocol.codec msgpack {name} (schema version 1)".encode())


def topic_of(key: str, fleet: str) -> str:
    """`mrmap/<fleet>/robot/r0/register` -> `/mrmap/robot/r0/register`."""
    return TOPIC_PREFIX + key[len(keys.fleet_prefix(fleet)) + 1:]


class RawRecorder:
    def __init__(self, session: zenoh.Session, fleet: str, context: foxglove.Context,
                 recorder_id: str):
        self._fleet = fleet
        self._context = context
        self._lock = threading.Lock()
        self._channels: dict[str, foxglove.Channel] = {}
        self.counts: dict[str, int] = {}
        self.skipped = 0  # raw scans that were no valid Scan (not recorded)
        self._session = session
        self._subs = [(kind, session.declare_subscriber(
            keys.robots_wildcard_key(fleet, kind), zenoh.handlers.RingChannel(
                RAW_FRAMES_CHANNEL_SAMPLES if kind is keys.KeyKind.RAW_FRAMES
                else RECORD_CHANNEL_SAMPLES))) for kind in RECORDED_KINDS]
        self.pose_key_robots: set[str] = set()  # robots whose pose and truth keys it takes
        # declared after the subscribers: the first raw frames find them up
        self._token = session.liveliness().declare_token(
            keys.alive_recorder_key(fleet, recorder_id))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="viewer-record", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(RECORD_DRAIN_PERIOD_S):
            self.drain()

    def drain(self, max_samples: int = RECORD_CHANNEL_SAMPLES) -> int:
        """Log what waits in every kind's channel (at most max_samples of each); returns
        how many were logged."""
        logged = 0
        with self._lock:  # the thread's drain and close's last one
            for kind, sub in list(self._subs):  # _log may add a driver's robot's
                for _ in range(max_samples):
                    sample = sub.try_recv()
                    if sample is None:
                        break
                    self._log(kind, sample)
                    logged += 1
        return logged

    def _log(self, kind: keys.KeyKind, sample: zenoh.Sample) -> None:
        data = sample.payload.to_bytes()
        key = str(sample.key_expr)
        if kind is keys.KeyKind.RAW_FRAMES:
            self._log_frames(key, data)
            return
        if kind in DRIVER_KINDS:
            self._take_pose_keys(key)
        if kind is keys.KeyKind.RAW_SCAN:
            data = pack_scan(data)
            if data is None:
                self.skipped += 1
                return
        self._write(kind, topic_of(key, self._fleet), data)

    def _log_frames(self, key: str, data: bytes) -> None:
        """A RawFrames batch, frame by frame, on the robot's raw/odom and raw/scan topics
        (an Odometry's msgpack bytes, a scan's compact form): as a driver's are written."""
        try:
            _, frames = decode_for_key(key, data)  # its robot the key's
        except DecodeError:
            self.skipped += 1
            return
        if not isinstance(frames, RawFrames):
            self.skipped += 1
            return
        base = topic_of(key, self._fleet)[:-len(keys.KeyKind.RAW_FRAMES.value)]
        rid = frames.robot_id
        if not frames.poses:  # an older agent's batch: its poses come on its keys
            self._take_pose_keys(key)
        for k, (stamp, odom, scan) in enumerate(zip(frames.stamps, frames.odom, frames.scans,
                                                    strict=True)):
            self._write(keys.KeyKind.RAW_ODOM, base + keys.KeyKind.RAW_ODOM.value,
                        encode(Odometry(rid, stamp, odom)))
            self._write(keys.KeyKind.RAW_SCAN, base + keys.KeyKind.RAW_SCAN.value,
                        pack_scan_message(scan))
            # the agent's own PoseStamped bytes, as its pose and truth puts were
            for kind, poses in ((keys.KeyKind.POSE, frames.poses),
                                (keys.KeyKind.TRUTH, frames.truth)):
                if poses:
                    self._write(kind, base + kind.value, encode(PoseStamped(rid, stamp,
                                                                            poses[k])))

    def _take_pose_keys(self, key: str) -> None:
        """Subscribe to the pose and truth keys of key's robot (once)."""
        try:
            rid = keys.parse_key(key).fields["robot_id"]
        except KeyExprError:
            return
        if rid in self.pose_key_robots:
            return
        self.pose_key_robots.add(rid)
        self._subs += [(kind, self._session.declare_subscriber(
            keys.robot_key(self._fleet, rid, kind),
            zenoh.handlers.RingChannel(RECORD_CHANNEL_SAMPLES))) for kind in POSE_KINDS]

    def _write(self, kind: keys.KeyKind, topic: str, data: bytes) -> None:
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._channels[topic] = foxglove.Channel(
                topic, message_encoding="msgpack", schema=schema_for(kind),
                context=self._context)
        self.counts[topic] = self.counts.get(topic, 0) + 1
        channel.log(data)

    def close(self) -> None:
        """Stop the thread, log what still waits, and undeclare."""
        self._token.undeclare()
        self._stop.set()
        self._thread.join(10.0)
        self.drain()
        for _kind, sub in self._subs:
            sub.undeclare()
