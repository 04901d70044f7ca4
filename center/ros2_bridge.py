"""`mrmap center --ros2`: the shared map and the robots' poses as ROS 2 topics over rmw_zenoh
(protocol.rmw_zenoh), so RViz / nav2 on rmw_zenoh see them as ordinary topics:

* ``/map`` nav_msgs/OccupancyGrid (frame ``map``; -1 unknown, 0 free, 100 occupied, the
  thresholds of the saved map.pgm) and ``/map_metadata`` nav_msgs/MapMetaData, published
  when the map changed (at most MAP_MIN_PERIOD_S apart) and at least every MAP_MAX_PERIOD_S;
  /map is transient-local (a late RViz gets the last one from the publisher's cache);
* ``/<robot>/pose`` geometry_msgs/PoseStamped (frame ``map``), every optimized pose (when
  the bridge falls behind, each robot's newest);
* ``/tf`` tf2_msgs/TFMessage ``map`` -> ``<robot>/base_link``, with each pose.

The bridge only listens to the fleet's own keys (finest tiles, robot poses) like any other
client and does its work in its own thread: the writer never waits for it. Callbacks store
the newest bytes; the thread decodes, composes and publishes. Every publisher carries the
rmw_zenoh attachment and a liveliness token, under one node token (``/mrmap_center``).
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

import numpy as np
import zenoh
import zenoh.ext

from mrmap.mapping.grid import to_occupancy_int8
from mrmap.protocol import keys, ros_cdr
from mrmap.protocol import rmw_zenoh as rz
from mrmap.protocol import ros_messages as rm
from mrmap.protocol.codec import decode
from mrmap.protocol.errors import DecodeError, KeyExprError
from mrmap.protocol.mapserver import SAVE_FREE_THRESH, SAVE_OCCUPIED_THRESH
from mrmap.protocol.messages import PoseStamped, Tile

log = logging.getLogger("mrmap.center.ros2")

MAP_MIN_PERIOD_S = 0.5  # [s] a changing map is sent at most this often (RViz redraws it all)
MAP_MAX_PERIOD_S = 2.0  # [s] and at least this often, changed or not
NODE_NAME = "mrmap_center"


@dataclass(frozen=True)
class Ros2BridgeConfig:
    fleet: str = "default"
    domain: int = 0
    map_frame: str = "map"


class RosPublisher:
    """One rmw_zenoh publisher: key, MP liveliness token, attachment with seq and GID."""

    def __init__(self, session: zenoh.Session, node: RosNode, topic: str, msgtype: str,
                 qos: rz.Qos):
        self.fqn = rz.fully_qualified(node.namespace, topic)
        self.msgtype = msgtype
        h = rz.type_hash(node.typestore, msgtype)
        self.key = rz.topic_key(node.domain, self.fqn, msgtype, h)
        self.token_key = rz.endpoint_token("MP", node.domain, node.zid, node.nid,
                                           node.next_entity_id(), node.namespace, node.name,
                                           self.fqn, msgtype, h, qos)
        self.gid = rz.entity_gid(self.token_key)
        self._ts = node.typestore
        self._seq = 0
        # as rmw_zenoh's PublisherData::make: reliability from the QoS, congestion DROP
        # (BLOCK only for reliable keep-all); transient-local: an advanced publisher with a
        # cache of `depth` samples, detectable, and (reliable) sporadic heartbeats so a
        # subscriber notices a missed last sample
        reliable = qos.reliability is rz.Reliability.RELIABLE
        options = {"reliability": zenoh.Reliability.RELIABLE if reliable
                   else zenoh.Reliability.BEST_EFFORT,
                   "congestion_control": zenoh.CongestionControl.BLOCK
                   if reliable and qos.history is rz.History.KEEP_ALL
                   else zenoh.CongestionControl.DROP}
        if qos.durability is rz.Durability.TRANSIENT_LOCAL:
            miss = zenoh.ext.MissDetectionConfig(
                heartbeat=None, sporadic_heartbeat=rz.MISS_DETECTION_HEARTBEAT_S) \
                if reliable else None
            self._pub = zenoh.ext.declare_advanced_publisher(
                session, self.key, cache=zenoh.ext.CacheConfig(max_samples=qos.depth),
                publisher_detection=True, sample_miss_detection=miss, **options)
        else:
            self._pub = session.declare_publisher(self.key, **options)
        self._token = session.liveliness().declare_token(self.token_key)

    def publish(self, msg) -> None:
        self.put_raw(bytes(self._ts.serialize_cdr(msg, self.msgtype)))

    def put_raw(self, cdr: bytes) -> None:
        """Serialized CDR, with the next attachment (seq, now, GID)."""
        self._seq += 1
        attachment = rz.Attachment(self._seq, time.time_ns(), self.gid).encode()
        self._pub.put(cdr, attachment=attachment)

    def undeclare(self) -> None:
        self._token.undeclare()
        self._pub.undeclare()


class RosNode:
    """A ROS 2 node as rmw_zenoh announces it: its NN token and its entities' ids."""

    def __init__(self, session: zenoh.Session, domain: int, name: str, typestore,
                 namespace: str = ""):
        self.domain, self.name, self.typestore = domain, name, typestore
        self.namespace = namespace
        self.zid = str(session.info.zid())
        self.nid = 0
        self._eid = 0
        self.token_key = rz.node_token(domain, self.zid, self.nid, namespace, name)
        self._token = session.liveliness().declare_token(self.token_key)

    def next_entity_id(self) -> int:
        self._eid += 1
        return self._eid

    def undeclare(self) -> None:
        self._token.undeclare()


def trinary(occupancy: np.ndarray) -> np.ndarray:
    """0..100 / -1 occupancy -> -1 / 0 / 100 by map_saver's thresholds (the saved map.pgm's
    rule, so /map and map.pgm agree cell for cell)."""
    out = np.full(occupancy.shape, -1, dtype=np.int8)
    v = occupancy.astype(np.int16)
    out[(v >= 0) & (v <= int(SAVE_FREE_THRESH * 100))] = 0
    out[v >= int(SAVE_OCCUPIED_THRESH * 100)] = 100
    return out


def occupancy_of_tiles(tiles: dict[tuple[int, int], np.ndarray], tile_size: int
                       ) -> tuple[np.ndarray, tuple[int, int]]:
    """int8 [rows = y, cols = x] of the level-0 tiles ((tx, ty) -> log-odds) over their
    bounding box, -1 where no tile is; and the box's first cell (i0, j0)."""
    return grid_of_blocks({k: trinary(to_occupancy_int8(v)) for k, v in tiles.items()},
                          tile_size)


def grid_of_blocks(blocks: dict[tuple[int, int], np.ndarray], tile_size: int
                   ) -> tuple[np.ndarray, tuple[int, int]]:
    """int8 [rows = y, cols = x] of trinary tile blocks ((tx, ty) -> int8 [tile, tile]) over
    their bounding box, -1 where no tile is; and the box's first cell (i0, j0)."""
    tiles = blocks
    txs = [t[0] for t in tiles]
    tys = [t[1] for t in tiles]
    tx0, ty0 = min(txs), min(tys)
    w, h = (max(txs) - tx0 + 1) * tile_size, (max(tys) - ty0 + 1) * tile_size
    grid = np.full((h, w), -1, dtype=np.int8)
    for (tx, ty), data in tiles.items():
        r, c = (ty - ty0) * tile_size, (tx - tx0) * tile_size
        grid[r:r + tile_size, c:c + tile_size] = data
    return grid, (tx0 * tile_size, ty0 * tile_size)


class TrinaryMap:
    """The newest version of each finest tile and its trinary block (-1 / 0 / 100), each
    block converted once per change, when a map is asked for. Why: converting the whole
    map at every /map took 17 ms of the center's GIL for 120 tiles, beside the writer."""

    def __init__(self, tile_size: int):
        self.tile_size = int(tile_size)
        self._tiles: dict[tuple[int, int], tuple[int, np.ndarray]] = {}  # -> (version, lo)
        self._blocks: dict[tuple[int, int], np.ndarray] = {}
        self._dirty: set[tuple[int, int]] = set()
        self.converted = 0  # blocks converted so far

    def __bool__(self) -> bool:
        return bool(self._tiles)

    def update(self, tx: int, ty: int, version: int, logodds: np.ndarray) -> bool:
        """A tile's log-odds at `version`; False when an equal or newer one is held."""
        old = self._tiles.get((tx, ty))
        if old is not None and version <= old[0]:
            return False
        self._tiles[(tx, ty)] = (version, logodds)
        self._dirty.add((tx, ty))
        return True

    def grid(self) -> tuple[np.ndarray, tuple[int, int]]:
        """grid_of_blocks of every tile (the changed ones converted now)."""
        for key in self._dirty:
            self._blocks[key] = trinary(to_occupancy_int8(self._tiles[key][1]))
        self.converted += len(self._dirty)
        self._dirty.clear()
        return grid_of_blocks(self._blocks, self.tile_size)


class Ros2Bridge:
    """Subscribes to the fleet's finest tiles and robot poses on `session`; `run` publishes
    them as ROS 2 topics until `stop` is set."""

    def __init__(self, session: zenoh.Session, config: Ros2BridgeConfig, resolution: float,
                 tile_size: int):
        self._session, self.config = session, config
        self.resolution, self.tile_size = float(resolution), int(tile_size)
        self._lock = threading.Lock()
        self._map = TrinaryMap(tile_size)
        self._new_tiles: dict[str, bytes] = {}  # key -> newest payload: one decode per key
        # key -> newest payload: a bridge that fell behind publishes each robot's newest
        # pose, not a backlog of old ones
        self._new_poses: dict[str, bytes] = {}
        self._wake = threading.Event()
        self.maps_sent = 0
        self._node = RosNode(session, config.domain, NODE_NAME, rm.ros2_typestore())
        ts = self._node.typestore
        self._map_pub = RosPublisher(session, self._node, "/map", rm.OCCUPANCY_GRID_TYPE,
                                     rz.MAP_QOS)
        self._meta_pub = RosPublisher(session, self._node, "/map_metadata",
                                      rm.MAP_METADATA_TYPE, rz.MAP_QOS)
        self._tf_pub = RosPublisher(session, self._node, "/tf", rm.TF_TYPE, rz.TF_QOS)
        self._pose_pubs: dict[str, RosPublisher] = {}
        self._ts = ts
        self._subs = [
            session.declare_subscriber(keys.tile_wildcard_key(config.fleet, 0),
                                       self._store_tile),
            session.declare_subscriber(keys.robots_wildcard_key(config.fleet,
                                                                keys.KeyKind.POSE),
                                       lambda s: self._store(self._new_poses, s))]

    def _store_tile(self, sample: zenoh.Sample) -> None:
        self._store(self._new_tiles, sample)

    def _store(self, inbox: dict, sample: zenoh.Sample) -> None:  # Zenoh thread: store only
        with self._lock:
            inbox[str(sample.key_expr)] = sample.payload.to_bytes()
        self._wake.set()

    def ask_for_map(self, timeout_s: float = 5.0) -> None:
        """The center's current finest tiles (its map/** queryable), e.g. after a restart."""
        for reply in self._session.get(keys.map_query_key(self.config.fleet),
                                       timeout=timeout_s):
            if reply.ok is not None:
                with self._lock:
                    self._new_tiles.setdefault(str(reply.ok.key_expr),
                                               reply.ok.payload.to_bytes())

    def run(self, stop: threading.Event) -> None:
        last_map = 0.0
        pending: dict[str, bytes] = {}  # tile key -> newest payload not yet decoded
        while not stop.is_set():
            self._wake.wait(0.1)
            self._wake.clear()
            with self._lock:
                tiles, poses = self._new_tiles, list(self._new_poses.values())
                self._new_tiles, self._new_poses = {}, {}
            pending.update(tiles)
            try:
                for payload in poses:
                    self._publish_pose(payload)
                now = time.monotonic()
                # tiles are decoded only when a map is due: each once however often it
                # changed in between (the center sends a finest tile up to 5 times a second)
                if (pending and now - last_map >= MAP_MIN_PERIOD_S) or \
                        now - last_map >= MAP_MAX_PERIOD_S:
                    self._install(list(pending.values()))
                    pending.clear()
                    if self._map:
                        self.publish_map()
                    last_map = now
            except zenoh.ZError as e:  # a publisher's failure costs that sample, not the bridge
                log.warning("ros2 bridge: %s", e)

    def _install(self, payloads: list[bytes]) -> bool:
        changed = False
        for payload in payloads:
            try:
                msg = decode(payload)
            except DecodeError as e:
                log.warning("ros2 bridge: refused a tile: %s", e)
                continue
            if not isinstance(msg, Tile) or msg.level != 0:
                continue
            changed |= self._map.update(msg.tx, msg.ty, msg.version, msg.data)
        return changed

    def publish_map(self) -> None:
        cells, (i0, j0) = self._map.grid()
        stamp = time.time()
        origin = (i0 * self.resolution, j0 * self.resolution, 0.0)
        self._map_pub.publish(rm.occupancy_grid_msg(self._ts, stamp, self.resolution,
                                                    origin, cells, self.config.map_frame))
        h, w = cells.shape
        self._meta_pub.publish(rm.map_metadata_msg(self._ts, stamp, self.resolution, w, h,
                                                   origin))
        self.maps_sent += 1

    def _publish_pose(self, payload: bytes) -> None:
        try:
            msg = decode(payload, expected_type=PoseStamped)
            keys.check_id(msg.robot_id)
        except (DecodeError, KeyExprError) as e:
            log.warning("ros2 bridge: refused a pose: %s", e)
            return
        pub = self._pose_pubs.get(msg.robot_id)
        if pub is None:
            pub = RosPublisher(self._session, self._node, f"/{msg.robot_id}/pose",
                               rm.POSE_STAMPED_TYPE, rz.DEFAULT_QOS)
            self._pose_pubs[msg.robot_id] = pub
        frame = self.config.map_frame
        # CDR written directly (ros_cdr; byte for byte what rosbags writes): per pose
        pub.put_raw(ros_cdr.encode_pose_stamped(msg.stamp, frame, msg.pose))
        self._tf_pub.put_raw(ros_cdr.encode_tf_message(
            [(msg.stamp, frame, f"{msg.robot_id}/base_link", msg.pose)]))

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        for p in [self._map_pub, self._meta_pub, self._tf_pub, *self._pose_pubs.values()]:
            p.undeclare()
        self._node.undeclare()


def start_ros2_bridge(session: zenoh.Session, config: Ros2BridgeConfig, resolution: float,
                      tile_size: int):
    """Start the bridge's thread on `session`; returns a function that stops it."""
    bridge = Ros2Bridge(session, config, resolution, tile_size)
    stop = threading.Event()

    def body():
        bridge.ask_for_map()
        bridge.run(stop)

    thread = threading.Thread(target=body, name="center-ros2", daemon=True)
    thread.start()

    def close():
        stop.set()
        thread.join(timeout=5)
        bridge.close()

    return close
