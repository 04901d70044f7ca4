"""With --record: the fleet's own messages into the MCAP file as they travel, beside the
Foxglove-schema topics (deploy.viewer.foxglove_bridge): what a later re-run needs.

Topics `/mrmap/robot/<id>/register`, `/raw/scan`, `/raw/odom`, `/pose` and `/truth` carry the
messages' msgpack bytes unchanged (message encoding "msgpack", protocol.codec decodes
them); one schemaless channel per topic, made on its first message. The callbacks only
log the bytes (foxglove's writer is thread-safe) and never hold Zenoh's thread long. The
recorder's liveliness token asks agents with a simulated or logged sensor for their raw
frames (robot_agent.scan_stream.RawFrameStream; a driver publishes them anyway).
"""

from __future__ import annotations

import threading

import foxglove
import zenoh

from mrmap.protocol import keys
from mrmap.protocol.codec import KIND_TYPES

RECORDED_KINDS = (keys.KeyKind.REGISTER, keys.KeyKind.RAW_SCAN, keys.KeyKind.RAW_ODOM,
                  keys.KeyKind.POSE, keys.KeyKind.TRUTH)
TOPIC_PREFIX = "/mrmap/"
# the MCAP metadata record naming how the recorded fleet mapped: {"preset": "simulation" or
# "real_logs"} and, from `demo` and `replay LOG`, "mapping_config": the resolved
# MappingConfig as JSON; `mrmap replay FILE.mcap` maps with the same
RECORDING_METADATA_NAME = "mrmap"
SCHEMA_ENCODING = "mrmap-msgpack"  # protocol.codec's wire form; the schema names the type


def schema_for(kind: keys.KeyKind) -> foxglove.Schema:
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
        self._subs = [session.declare_subscriber(
            keys.robots_wildcard_key(fleet, kind),
            lambda sample, kind=kind: self._on_sample(kind, sample)) for kind in RECORDED_KINDS]
        # declared after the subscribers: the first raw frames find them up
        self._token = session.liveliness().declare_token(
            keys.alive_recorder_key(fleet, recorder_id))

    def _on_sample(self, kind: keys.KeyKind, sample: zenoh.Sample) -> None:
        topic = topic_of(str(sample.key_expr), self._fleet)
        with self._lock:
            channel = self._channels.get(topic)
            if channel is None:
                channel = self._channels[topic] = foxglove.Channel(
                    topic, message_encoding="msgpack", schema=schema_for(kind),
                    context=self._context)
            self.counts[topic] = self.counts.get(topic, 0) + 1
        channel.log(sample.payload.to_bytes())

    def close(self) -> None:
        self._token.undeclare()
        for sub in self._subs:
            sub.undeclare()
