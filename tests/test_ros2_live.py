"""ROS 2 live over rmw_zenoh, no ROS installed: a test publisher writes a bag's LaserScan and
Odometry samples the way rmw_zenoh does (keys, CDR, attachment, tokens) to a real
`mrmap agent --source ros2`; `mrmap center --ros2` publishes /map, which a test subscriber
decodes with rosbags and compares with the saved map and with the same data replayed."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from mrmap.deploy.distributed import ChildProcesses, cli_argv, free_port, member_conf, wait_for
from mrmap.deploy.fleet import write_center_toml
from mrmap.deploy.replay import ReplayOptions, replay_config, run_replay
from mrmap.mapping.metrics import map_accuracy
from mrmap.protocol import rmw_zenoh as rz
from mrmap.protocol import ros_messages as rm
from mrmap.protocol.carmen import read_carmen
from mrmap.protocol.mapserver import load_map
from mrmap.protocol.rosbag_write import write_bag

EXCERPT = Path(__file__).parent / "data" / "intel_excerpt.clf.gz"
SCAN_PERIOD_S = 0.025  # 40 Hz
NAMESPACE = "/r0"


def _bag_samples(bag: Path):
    """(topic, msgtype, stamp, CDR bytes) of a ROS 2 bag, in order: the bag's own bytes are
    what rmw_zenoh puts on the wire."""
    from rosbags.highlevel import AnyReader

    with AnyReader([bag], default_typestore=rm.ros2_typestore()) as reader:
        conns = [c for c in reader.connections if c.topic != "/tf_static"]
        return [(c.topic, c.msgtype, t * 1e-9, bytes(raw))
                for c, t, raw in reader.messages(connections=conns)]


class _RosTalker:
    """A ROS 2 node on rmw_zenoh as the design document gives it: NN + MP tokens, a
    publisher per topic, the 33-byte attachment on every sample."""

    def __init__(self, session, domain: int = 0):
        self.ts = rm.ros2_typestore()
        zid = str(session.info.zid())
        self.tokens = [session.liveliness().declare_token(
            rz.node_token(domain, zid, 0, NAMESPACE, "talker"))]
        self.pubs = {}
        for eid, (topic, msgtype) in enumerate(
                (("scan", rm.LASER_SCAN_TYPE), ("odom", rm.ODOMETRY_TYPE)), start=1):
            fqn = rz.fully_qualified(NAMESPACE, topic)
            h = rz.type_hash(self.ts, msgtype)
            token = rz.endpoint_token("MP", domain, zid, 0, eid, NAMESPACE, "talker", fqn,
                                      msgtype, h, rz.SENSOR_QOS)
            self.tokens.append(session.liveliness().declare_token(token))
            self.pubs[f"/{topic}"] = [session.declare_publisher(
                rz.topic_key(domain, fqn, msgtype, h)), rz.entity_gid(token), 0]

    def put(self, topic: str, payload: bytes) -> None:
        entry = self.pubs[topic]
        entry[2] += 1
        entry[0].put(payload, attachment=rz.Attachment(entry[2], time.time_ns(),
                                                       entry[1]).encode())

    def close(self):
        for pub, _g, _s in self.pubs.values():
            pub.undeclare()
        for t in self.tokens:
            t.undeclare()


def _ms_tokens(session) -> list[str]:
    return [str(r.ok.key_expr) for r in session.liveliness().get("@ros2_lv/0/**", timeout=2)
            if r.ok is not None]


def test_ros2_robot_mapped_live_and_map_seen_by_a_ros_subscriber(tmp_path):
    log = read_carmen(EXCERPT)
    bag = write_bag(tmp_path / "bag", log, "mcap")
    samples = _bag_samples(bag)
    replay = run_replay(ReplayOptions(log=EXCERPT, serial=True, out=tmp_path / "replay",
                                      progress=False))
    port = free_port()
    start = tuple(float(v) for v in log.scan_odom[0])
    center_toml = write_center_toml(tmp_path, {"r0": start},
                                    replay_config(ReplayOptions(log=EXCERPT)), fast=True,
                                    save_period_s=30.0)
    children = ChildProcesses(tmp_path / "logs")
    endpoint = f"tcp/127.0.0.1:{port}"
    ts = rm.ros2_typestore()
    map_key = rz.topic_key(0, "/map", rm.OCCUPANCY_GRID_TYPE,
                           rz.type_hash(ts, rm.OCCUPANCY_GRID_TYPE))
    maps: list[tuple[bytes, bytes | None]] = []
    lock = threading.Lock()

    def on_map(sample):
        att = sample.attachment.to_bytes() if sample.attachment is not None else None
        with lock:
            maps.append((sample.payload.to_bytes(), att))

    try:
        children.start("center", cli_argv("center", "--config", str(center_toml), "--ros2",
                                          "--listen", endpoint, "--out",
                                          str(tmp_path / "center")))
        with zenoh.open(zenoh.Config.from_json5(member_conf(port))) as session:
            sub = session.declare_subscriber(map_key, on_map)
            wait_for(lambda: any("/MP/%/%/mrmap_center/%map/" in k
                                 for k in _ms_tokens(session)), 60, "the center's /map token",
                     children)
            x, y, th = start
            children.start("agent", cli_argv(
                "agent", "--robot", "r0", "--source", "ros2", "--ros-namespace", NAMESPACE,
                "--initial-pose", f"{x!r},{y!r},{th!r}", "--usable-range", "30",
                "--gate", "0.1,0.05", "--idle-exit", "3", "--connect", endpoint,
                "--listen", "tcp/127.0.0.1:0", "--out", str(tmp_path / "agent")))
            wait_for(lambda: any("/MS/%/%r0/mrmap_agent_r0/%r0%scan/" in k
                                 for k in _ms_tokens(session)), 120, "the agent's scan token",
                     children)
            time.sleep(1.0)  # the subscriber's route through the center's peer
            talker = _RosTalker(session)
            for topic, _t, _stamp, payload in samples:
                talker.put(topic, payload)
                if topic == "/scan":
                    time.sleep(SCAN_PERIOD_S)
            code = children.procs["agent"].wait(timeout=180)
            assert code == 0, children.log_tail("agent")
            talker.close()
            n_before = len(maps)
            wait_for(lambda: len(maps) >= n_before + 2, 30, "two more /map samples", children)
            with lock:
                payload, attachment = maps[-1]
            sub.undeclare()
        assert children.stop("center", 60) == 0, children.log_tail("center")
    finally:
        for name in list(children.procs):
            children.stop(name, 10)

    grid = ts.deserialize_cdr(payload, rm.OCCUPANCY_GRID_TYPE)
    att = rz.Attachment.decode(attachment)
    assert att.sequence_number >= 1 and len(att.gid) == 16
    assert grid.header.frame_id == "map"
    cells = np.asarray(grid.data, dtype=np.int8).reshape(grid.info.height, grid.info.width)
    assert set(np.unique(cells)) <= {-1, 0, 100}
    saved = load_map(tmp_path / "center" / "map.yaml")
    origin = (grid.info.origin.position.x, grid.info.origin.position.y)
    # the saved map crops to its known cells: place it in the /map grid and compare there
    res = grid.info.resolution
    c0 = int(round((saved.origin[0] - origin[0]) / res))
    r0 = int(round((saved.origin[1] - origin[1]) / res))
    h, w = saved.trinary.shape
    window = cells[r0:r0 + h, c0:c0 + w]
    np.testing.assert_array_equal(window, saved.trinary)
    assert (cells != -1).sum() == (saved.trinary != -1).sum()  # nothing known outside it

    replay_map = load_map(tmp_path / "replay" / "map.yaml")
    acc = map_accuracy(replay_map.trinary, replay_map.origin[:2], cells, origin, res)
    # the live map against the same data replayed: the same walls (avg grid distance both
    # ways within a cell) and >= 90 % of the replay's free space, occupied cells within 10 %
    assert acc.truth_to_map_cells <= 1.0 and acc.map_to_truth_cells <= 1.0
    assert acc.coverage >= 0.9
    assert abs(acc.map_cells - acc.truth_cells_all) <= 0.1 * acc.truth_cells_all
    assert replay["scans_replayed"] == len(log.scans)
