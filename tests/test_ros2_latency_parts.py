"""The parts of a ROS 2 robot's latency path: the direct CDR reads agree with rosbags, a scan
ahead of the newest odometry takes it extrapolated instead of waiting, capture times from
put stamps only when plausible, stage timings, the bridge converts only changed tiles, and
the ROS 2 driver waits for its router like the other clients."""

from __future__ import annotations

import logging
import struct
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mrmap.center.ros2_bridge import TrinaryMap, occupancy_of_tiles
from mrmap.protocol import ros_cdr
from mrmap.protocol import ros_messages as rm
from mrmap.protocol.errors import ProtocolError
from mrmap.protocol.messages import Scan
from mrmap.protocol.rosbag import stamp_of, yaw_of
from mrmap.robot_agent.config import RosConfig
from mrmap.robot_agent.ros2_source import (
    Ros2Source,
    laser_scan_of_cdr,
    odometry_pose_of_cdr,
    scan_of_laser_scan,
)
from mrmap.robot_agent.stage_times import StageTimes, put_time

TS = rm.ros2_typestore()
frame_ids = st.text(alphabet="abcdefghij/_0123456789", max_size=13)
stamps = st.floats(min_value=0.0, max_value=2.0e9, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(frame=frame_ids, stamp=stamps,
       ranges=st.lists(st.one_of(st.floats(0.0, 40.0, width=32),
                                 st.sampled_from([np.inf, -np.inf, np.nan, -1.0])),
                       max_size=40),
       angle_min=st.floats(-3.0, 0.0), inc=st.floats(0.001, 0.1))
def test_laser_scan_cdr_read_directly_equals_rosbags(frame, stamp, ranges, angle_min, inc):
    scan = Scan(stamp, angle_min, inc, 0.05, 30.0, np.asarray(ranges, dtype=np.float32))
    msg = rm.laser_scan_msg(TS, scan, frame)
    msg.intensities = np.ones(len(ranges), dtype=np.float32)  # a trailing sequence too
    cdr = bytes(TS.serialize_cdr(msg, rm.LASER_SCAN_TYPE))
    direct = laser_scan_of_cdr(TS, cdr)
    via_rosbags = scan_of_laser_scan(TS.deserialize_cdr(cdr, rm.LASER_SCAN_TYPE))
    assert direct.stamp == via_rosbags.stamp
    assert (direct.angle_min, direct.angle_increment, direct.range_min, direct.range_max) \
        == (via_rosbags.angle_min, via_rosbags.angle_increment, via_rosbags.range_min,
            via_rosbags.range_max)
    assert direct.ranges.dtype == np.float32 and direct.ranges.flags.writeable
    np.testing.assert_array_equal(direct.ranges, via_rosbags.ranges)
    assert np.all((direct.ranges >= 0) & (direct.ranges <= 30.0))  # no-hits at range_max


@settings(max_examples=60, deadline=None)
@given(frame=frame_ids, child=frame_ids, stamp=stamps,
       pose=st.tuples(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4), st.floats(-3.1, 3.1)))
def test_odometry_cdr_read_directly_equals_rosbags(frame, child, stamp, pose):
    cdr = bytes(TS.serialize_cdr(rm.odometry_msg(TS, stamp, pose, frame, child),
                                 rm.ODOMETRY_TYPE))
    got_stamp, got_pose = odometry_pose_of_cdr(TS, cdr)
    msg = TS.deserialize_cdr(cdr, rm.ODOMETRY_TYPE)
    assert got_stamp == stamp_of(msg.header)
    p = msg.pose.pose
    assert got_pose == (p.position.x, p.position.y, yaw_of(p.orientation))


def test_big_endian_goes_to_rosbags_and_garbage_is_refused():
    scan = Scan(12.5, -1.0, 0.5, 0.1, 10.0, np.array([1.0, 2.0, 3.0], dtype=np.float32))
    little = bytes(TS.serialize_cdr(rm.laser_scan_msg(TS, scan), rm.LASER_SCAN_TYPE))
    big = bytes(TS.serialize_cdr(rm.laser_scan_msg(TS, scan), rm.LASER_SCAN_TYPE,
                                 little_endian=False))
    assert big[:2] == b"\x00\x00" and ros_cdr.decode_laser_scan(big) is None
    np.testing.assert_array_equal(laser_scan_of_cdr(TS, big).ranges, scan.ranges)
    with pytest.raises(ProtocolError):
        ros_cdr.decode_laser_scan(little[:-8])  # ranges cut short
    with pytest.raises(ProtocolError):
        ros_cdr.decode_laser_scan(b"\x00\x01\x00\x00" + struct.pack("<iII", 0, 0, 10**6))
    with pytest.raises(ProtocolError):
        ros_cdr.decode_odometry_pose(b"\x07\x07\x00\x00" + bytes(64))


def _odom_cdr(stamp, pose):
    return bytes(TS.serialize_cdr(rm.odometry_msg(TS, stamp, pose), rm.ODOMETRY_TYPE))


def _scan_cdr(stamp):
    return bytes(TS.serialize_cdr(rm.laser_scan_msg(TS, Scan(
        stamp, -1.0, 0.01, 0.1, 10.0, np.full(200, 5.0, dtype=np.float32))),
        rm.LASER_SCAN_TYPE))


def test_a_scan_ahead_of_50hz_odometry_is_extrapolated_not_waited_for():
    """A base's 50 Hz odometry beside a 40 Hz lidar: each scan comes before the odometry
    sample after it; it is handed over at once, at the extrapolated odometry pose."""
    source = Ros2Source(RosConfig(namespace="/r0"), "r0")
    speed = (0.5, 0.0, 0.2)  # m/s, m/s, rad/s: constant, so extrapolation is exact

    def pose_at(t):
        return (speed[0] * t, speed[1] * t, speed[2] * t)

    waited = []
    for k in range(1, 10):
        scan_t = 10.0 + k / 40.0
        odom_t = 10.0 + np.arange(0, 20) / 50.0
        # every odometry sample up to the scan's stamp has come, none after it
        for t in odom_t[odom_t <= scan_t]:
            source.on_ros_odometry(_odom_cdr(float(t), pose_at(float(t) - 10.0)))
        source.on_laser_scan(_scan_cdr(scan_t))
        t0 = time.monotonic()
        frame = source.next_frame(0.05)  # below PAIR_WAIT_S: a waiting scan would miss it
        waited.append(time.monotonic() - t0)
        assert frame is not None, f"scan {k} waited for odometry"
        assert frame.odom_pose == pytest.approx(pose_at(scan_t - 10.0), abs=1e-6)
    assert source.extrapolated >= 7  # the rest fell on an odometry stamp
    assert source.unpaired == 0
    assert max(waited) < 0.05
    stages = source.stats()["stages_ms"]
    assert stages["decode"]["n"] == 9 and stages["to_agent"]["n"] == 9


def test_odometry_too_far_behind_is_still_waited_for():
    source = Ros2Source(RosConfig(), "r0")
    source.PAIR_WAIT_S = 30.0  # the scan waits for its odometry however slow this run is
    source.on_ros_odometry(_odom_cdr(1.0, (0.0, 0.0, 0.0)))
    source.on_ros_odometry(_odom_cdr(1.02, (0.01, 0.0, 0.0)))
    source.on_laser_scan(_scan_cdr(1.5))  # 480 ms past the newest: a stalled odometry
    assert source.next_frame(0.05) is None
    source.on_ros_odometry(_odom_cdr(1.6, (0.3, 0.0, 0.0)))
    frame = source.next_frame(0.05)
    assert frame is not None and frame.odom_pose[0] == pytest.approx(0.01 + 0.29 * 0.48 / 0.58)
    assert source.extrapolated == 0


def test_put_stamps_count_only_when_the_clocks_agree():
    assert put_time(99.99, 100.0) == 99.99
    assert put_time(100.002, 100.0) == 100.0  # jitter: never after the arrival
    assert put_time(90.0, 100.0) == 100.0  # 10 s old: clocks apart, the arrival counts
    assert put_time(101.0, 100.0) == 100.0
    assert put_time(None, 100.0) == 100.0
    times = StageTimes()
    for v in (0.001, 0.002, 0.003):
        times.add("link", v)
    assert times.summary() == {"link": {"p50": 2.0, "p99": 3.0, "max": 3.0, "n": 3}}


def test_the_bridge_map_converts_only_changed_tiles_and_equals_a_full_conversion():
    rng = np.random.default_rng(3)
    tiles = {(tx, ty): rng.normal(0, 3, (8, 8)).astype(np.float32)
             for tx in range(-2, 3) for ty in range(0, 3)}
    tiles[(0, 0)][:2] = 0.0  # unknown cells
    m = TrinaryMap(8)
    for (tx, ty), lo in tiles.items():
        assert m.update(tx, ty, 1, lo)
    cells, origin = m.grid()
    want, want_origin = occupancy_of_tiles(tiles, 8)
    np.testing.assert_array_equal(cells, want)
    assert origin == want_origin and m.converted == len(tiles)
    assert not m.update(1, 1, 1, tiles[(1, 1)])  # same version: nothing new
    tiles[(1, 1)] = -tiles[(1, 1)]
    assert m.update(1, 1, 2, tiles[(1, 1)])
    cells, _ = m.grid()
    np.testing.assert_array_equal(cells, occupancy_of_tiles(tiles, 8)[0])
    assert m.converted == len(tiles) + 1  # only the changed one again


@pytest.mark.integration  # a Zenoh client and a listening session on loopback
def test_ros2_driver_without_router_waits_then_publishes(caplog):
    import zenoh

    from mrmap.deploy.distributed import free_port
    from mrmap.deploy.ros2_talker import run_ros2_driver
    from mrmap.protocol import rmw_zenoh as rz
    from mrmap.protocol.endpoints import zenoh_config_json
    from mrmap.robot_agent.sources import SimSource

    port = free_port()
    client = zenoh_config_json("client", connect=[f"tcp/127.0.0.1:{port}"])
    stop, result = threading.Event(), {}
    caplog.set_level(logging.WARNING, logger="mrmap.session")
    source = SimSource("box", "r0", 1, 0, 2.0, False)  # paced: 2 s of scans at 40 Hz
    worker = threading.Thread(target=lambda: result.setdefault(
        "n", run_ros2_driver(client, source, "r0", 0, stop)), daemon=True)
    worker.start()
    got = []
    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and "no router answers" not in caplog.text:
            time.sleep(0.05)
        assert f"tcp/127.0.0.1:{port}" in caplog.text
        assert "n" not in result  # still waiting, not failed
        listen = zenoh_config_json("peer", listen=[f"tcp/127.0.0.1:{port}"])
        key = rz.topic_key(0, "/r0/scan", rm.LASER_SCAN_TYPE,
                           rz.type_hash(TS, rm.LASER_SCAN_TYPE))
        with zenoh.open(zenoh.Config.from_json5(listen)) as session:
            sub = session.declare_subscriber(key, lambda s: got.append(1))
            worker.join(60)
            sub.undeclare()
    finally:
        stop.set()
        worker.join(10)
    assert result.get("n") == 80
    assert len(got) > 20  # it published to the router that came
    assert caplog.text.count("no router answers") == 1


def test_the_bridge_process_connects_where_the_center_does():
    import json

    from mrmap.center.ros2_bridge_process import bridge_conf
    from mrmap.protocol.endpoints import zenoh_config_json

    joined = json.loads(bridge_conf(zenoh_config_json(
        "peer", connect=["tcp/127.0.0.1:7447"], listen=["tcp/127.0.0.1:0"])))
    assert joined["connect"]["endpoints"] == ["tcp/127.0.0.1:7447"]
    assert joined["listen"]["endpoints"] == ["tcp/127.0.0.1:0"] and joined["mode"] == "peer"
    alone = json.loads(bridge_conf(zenoh_config_json("peer", listen=["tcp/0.0.0.0:7447"])))
    assert alone["connect"]["endpoints"] == ["tcp/127.0.0.1:7447"]
    assert bridge_conf(zenoh_config_json("peer", listen=["tcp/127.0.0.1:0"])) is None
    assert bridge_conf("{mode: 'peer', /* json5 */}") is None  # stays in the center


@pytest.mark.integration  # a child process and Zenoh sessions on loopback
def test_the_bridge_process_publishes_map_and_stops_with_its_pipe():
    import os

    import zenoh

    from mrmap.center.ros2_bridge import Ros2BridgeConfig
    from mrmap.center.ros2_bridge_process import start_ros2_bridge_process
    from mrmap.deploy.distributed import free_port
    from mrmap.protocol import keys
    from mrmap.protocol import rmw_zenoh as rz
    from mrmap.protocol.codec import encode
    from mrmap.protocol.endpoints import zenoh_config_json
    from mrmap.protocol.messages import Tile

    port = free_port()
    listen = zenoh_config_json("peer", listen=[f"tcp/127.0.0.1:{port}"])
    center_like = zenoh_config_json("peer", connect=[f"tcp/127.0.0.1:{port}"],
                                    listen=["tcp/127.0.0.1:0"])
    lo = np.full((64, 64), 3.0, dtype=np.float32)  # occupied
    tile = encode(Tile(0, 1, -1, 1, lo))
    map_key = rz.topic_key(0, "/map", rm.OCCUPANCY_GRID_TYPE,
                           rz.type_hash(TS, rm.OCCUPANCY_GRID_TYPE))
    grids = []
    with zenoh.open(zenoh.Config.from_json5(listen)) as session:
        sub = session.declare_subscriber(map_key, lambda s: grids.append(
            TS.deserialize_cdr(s.payload.to_bytes(), rm.OCCUPANCY_GRID_TYPE)))
        close = start_ros2_bridge_process(center_like, Ros2BridgeConfig(), 0.05, 64)
        assert close is not None
        try:
            deadline = time.monotonic() + 60
            while not grids and time.monotonic() < deadline:
                session.put(keys.tile_key("default", 0, 1, -1), tile)
                time.sleep(0.3)
        finally:
            close()
        sub.undeclare()
    assert grids, "no /map from the bridge process"
    grid = grids[-1]
    assert (grid.info.width, grid.info.height) == (64, 64)
    assert grid.info.origin.position.x == pytest.approx(64 * 0.05)
    assert set(np.asarray(grid.data).tolist()) == {100}
    with pytest.raises(ProcessLookupError):  # gone once its pipe closed (reaped by close)
        os.kill(close.pid, 0)


@settings(max_examples=40, deadline=None)
@given(stamp=stamps, frame=frame_ids, child=frame_ids,
       pose=st.tuples(st.floats(-1e4, 1e4), st.floats(-1e4, 1e4), st.floats(-3.1, 3.1)))
def test_pose_and_tf_cdr_written_directly_equal_rosbags_bytes(stamp, frame, child, pose):
    assert ros_cdr.encode_pose_stamped(stamp, frame, pose) == bytes(TS.serialize_cdr(
        rm.pose_stamped_msg(TS, stamp, pose, frame), rm.POSE_STAMPED_TYPE))
    transforms = [(stamp, frame, child, pose), (stamp + 1.0, "map", child + "x", pose)]
    assert ros_cdr.encode_tf_message(transforms) == bytes(TS.serialize_cdr(rm.tf_message(
        TS, [rm.transform_stamped_msg(TS, *t) for t in transforms]), rm.TF_TYPE))


def test_an_agent_behind_real_time_skips_to_the_newest_scan():
    """drop_late_s: scans captured longer ago than that are dropped while a newer one
    waits; the newest is handed over with its own odometry; 0 hands over every scan."""
    for drop_late_s, want in ((0.025, [10.1]), (0.0, [10.0, 10.025, 10.05, 10.075, 10.1])):
        source = Ros2Source(RosConfig(), "r0", drop_late_s=drop_late_s)
        put = time.time() - 0.5  # captured half a second ago: the agent was busy
        for k in range(5):
            t = 10.0 + k * 0.025
            source.on_ros_odometry(_odom_cdr(t, (t - 10.0, 0.0, 0.0)), put + 0.025 * k)
            source.on_laser_scan(_scan_cdr(t), put + 0.025 * k)
        got = []
        for _ in range(len(want)):
            frame = source.next_frame(0.05)
            assert frame is not None
            got.append(frame)
        assert [f.stamp for f in got] == pytest.approx(want)
        assert [f.odom_pose[0] for f in got] == pytest.approx([w - 10.0 for w in want])
        assert source.dropped == 5 - len(want)
        assert source.next_frame(0.01) is None  # nothing left behind
