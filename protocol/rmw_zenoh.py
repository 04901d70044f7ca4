"""ROS 2's Zenoh middleware (rmw_zenoh_cpp) on the wire, as its docs/design.md gives it, so
mrmap meets ROS 2 nodes with no ROS installed. Pure functions (no transport here):

* data key expression ``<domain_id>/<fully qualified name, no leading or trailing '/'>/
  <DDS type name>/<type hash>``, e.g. ``0/r0/scan/sensor_msgs::msg::dds_::LaserScan_/
  RIHS01_<64 hex>``; the type hash is REP-2016's RIHS01, computed by rosbags from the
  message definition (never written down by hand);
* payload: the message in CDR with its 4-byte encapsulation header (rosbags'
  serialize_cdr / deserialize_cdr);
* attachment of every sample (33 bytes): sequence number (int64 little-endian), source
  timestamp (ns since the Unix epoch, int64 little-endian), GID length (1 byte, 16), GID
  (16 bytes);
* liveliness tokens (the graph ``ros2 topic list`` / ``ros2 node list`` read): node
  ``@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<namespace>/<node>``; publisher (MP) /
  subscription (MS) ``@ros2_lv/<domain>/<zid>/<nid>/<eid>/<kind>/<enclave>/<namespace>/
  <node>/<topic>/<type>/<hash>/<qos>``, names mangled ('/' -> '%', empty -> '%');
* an entity's GID is the XXH3-128 hash of its liveliness key expression (low 64 bits then
  high 64 bits, little-endian), as rmw_zenoh derives it;
* publishers as rmw_zenoh declares them: Zenoh reliability from the QoS, congestion control
  drop (block only for reliable keep-all); transient-local: an advanced publisher with a
  cache of `depth` samples and publisher detection, plus (reliable) sporadic heartbeats
  every MISS_DETECTION_HEARTBEAT_S for sample-miss detection;
* QoS in a token: ``<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:
  <lifespan s>,<ns>:<liveliness>,<lease s>,<ns>`` with rmw's enum numbers, each field equal
  to rmw_zenoh's default (reliable, volatile, keep-last 42, infinite, automatic) left empty.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

from .errors import ProtocolError

ADMIN_SPACE = "@ros2_lv"
ATTACHMENT_SIZE = 33
GID_SIZE = 16
DEFAULT_DEPTH = 42  # rmw_zenoh's default history depth (a depth of 0 means it too)
# [s] a reliable transient-local publisher's sporadic heartbeat (rmw_zenoh's
# SAMPLE_MISS_DETECTION_HEARTBEAT_PERIOD, 500 ms): lets a subscriber detect a missed sample
MISS_DETECTION_HEARTBEAT_S = 0.5


class Reliability(IntEnum):  # rmw_qos_reliability_policy_e
    RELIABLE = 1
    BEST_EFFORT = 2


class Durability(IntEnum):  # rmw_qos_durability_policy_e
    TRANSIENT_LOCAL = 1
    VOLATILE = 2


class History(IntEnum):  # rmw_qos_history_policy_e
    KEEP_LAST = 1
    KEEP_ALL = 2


@dataclass(frozen=True)
class Qos:
    reliability: Reliability = Reliability.RELIABLE
    durability: Durability = Durability.VOLATILE
    history: History = History.KEEP_LAST
    depth: int = DEFAULT_DEPTH

    def keyexpr(self) -> str:
        """The token's QoS field (only the four policies mrmap sets; the rest default)."""
        rel = "" if self.reliability is Reliability.RELIABLE else str(int(self.reliability))
        dur = "" if self.durability is Durability.VOLATILE else str(int(self.durability))
        hist = "" if self.history is History.KEEP_LAST else str(int(self.history))
        depth = "" if self.depth in (0, DEFAULT_DEPTH) else str(self.depth)
        return f"{rel}:{dur}:{hist},{depth}:,:,:,,"


# the profiles of the topics mrmap speaks: a map latched like nav2's map_server, sensor data
# best effort like a lidar driver's, the rest rclcpp's default (reliable, keep-last 10)
MAP_QOS = Qos(durability=Durability.TRANSIENT_LOCAL, depth=1)
SENSOR_QOS = Qos(reliability=Reliability.BEST_EFFORT, depth=5)
DEFAULT_QOS = Qos(depth=10)
TF_QOS = Qos(depth=100)


def dds_type_name(msgtype: str) -> str:
    """``sensor_msgs/msg/LaserScan`` -> ``sensor_msgs::msg::dds_::LaserScan_``."""
    pkg, kind, name = msgtype.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def type_hash(typestore, msgtype: str) -> str:
    """The RIHS01 hash of a message type, from its definition in the typestore."""
    return typestore.hash_rihs01(msgtype)


def fully_qualified(namespace: str, topic: str) -> str:
    """The fully qualified topic name: ``/r0`` + ``scan`` -> ``/r0/scan``; an absolute
    topic (``/map``) ignores the namespace."""
    if not topic or topic.endswith("/") or "//" in topic:
        raise ProtocolError(f"ROS topic name {topic!r} is not valid")
    if topic.startswith("/"):
        return topic
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return f"{ns}/{topic}"


def topic_key(domain: int, fqn: str, msgtype: str, hash_rihs01: str) -> str:
    """The data key expression of a topic."""
    return f"{int(domain)}/{fqn.strip('/')}/{dds_type_name(msgtype)}/{hash_rihs01}"


def mangle(name: str) -> str:
    """'/' -> '%', an empty name (or '/') -> '%'."""
    return name.replace("/", "%") if name else "%"


def node_token(domain: int, zid: str, nid: int, namespace: str, node: str,
               enclave: str = "") -> str:
    ns = "/" + namespace.strip("/") if namespace.strip("/") else "/"
    return (f"{ADMIN_SPACE}/{int(domain)}/{zid}/{nid}/{nid}/NN/{mangle(enclave)}/"
            f"{mangle(ns) if ns != '/' else '%'}/{node}")


def endpoint_token(kind: str, domain: int, zid: str, nid: int, eid: int, namespace: str,
                   node: str, fqn: str, msgtype: str, hash_rihs01: str, qos: Qos,
                   enclave: str = "") -> str:
    """The liveliness token of a publisher (kind MP) or subscription (MS)."""
    if kind not in ("MP", "MS"):
        raise ProtocolError(f"endpoint kind {kind!r}: MP or MS")
    ns = "/" + namespace.strip("/") if namespace.strip("/") else "/"
    return (f"{ADMIN_SPACE}/{int(domain)}/{zid}/{nid}/{eid}/{kind}/{mangle(enclave)}/"
            f"{mangle(ns) if ns != '/' else '%'}/{node}/{mangle(fqn)}/"
            f"{dds_type_name(msgtype)}/{hash_rihs01}/{qos.keyexpr()}")


def entity_gid(token: str) -> bytes:
    """The 16-byte GID rmw_zenoh gives the entity of this liveliness key expression."""
    import xxhash

    return xxhash.xxh3_128(token.encode()).intdigest().to_bytes(GID_SIZE, "little")


@dataclass(frozen=True)
class Attachment:
    sequence_number: int
    source_timestamp_ns: int
    gid: bytes

    def encode(self) -> bytes:
        if len(self.gid) != GID_SIZE:
            raise ProtocolError(f"attachment GID must be {GID_SIZE} bytes, got {len(self.gid)}")
        return struct.pack("<qqB", self.sequence_number, self.source_timestamp_ns,
                           GID_SIZE) + bytes(self.gid)

    @classmethod
    def decode(cls, data: bytes) -> Attachment:
        if len(data) != ATTACHMENT_SIZE or data[16] != GID_SIZE:
            raise ProtocolError(f"rmw_zenoh attachment: {len(data)} bytes, expected "
                                f"{ATTACHMENT_SIZE} with a 16-byte GID")
        seq, ts = struct.unpack_from("<qq", data)
        return cls(seq, ts, bytes(data[17:]))
