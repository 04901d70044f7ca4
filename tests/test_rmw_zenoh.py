"""rmw_zenoh on the wire (ros2/rmw_zenoh docs/design.md): key expressions, liveliness tokens,
attachments and GIDs exactly as the design document's examples; CDR round trips through
rosbags; the default-port rule shared with rmw_zenohd."""

from __future__ import annotations

import argparse
import json
import socket
import struct

import numpy as np
import pytest

from mrmap.deploy.ros2_port import default_port_conf
from mrmap.protocol import rmw_zenoh as rz
from mrmap.protocol import ros_messages as rm
from mrmap.protocol.endpoints import Role, add_endpoint_arguments
from mrmap.protocol.errors import EndpointConfigError, ProtocolError
from mrmap.protocol.messages import Scan
from mrmap.robot_agent.ros2_source import scan_of_laser_scan

TS = rm.ros2_typestore()
STRING_HASH = rz.type_hash(TS, "std_msgs/msg/String")


def test_type_hash_is_computed_and_matches_the_design_document():
    # the design document's chatter examples carry this hash; rosbags computes it
    assert STRING_HASH == ("RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e9"
                           "48f6b1a18")
    assert rz.type_hash(TS, "sensor_msgs/msg/LaserScan").startswith("RIHS01_")


def test_topic_keys_of_the_design_document():
    assert rz.topic_key(0, rz.fully_qualified("", "chatter"), "std_msgs/msg/String",
                        STRING_HASH) == f"0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    assert rz.topic_key(0, rz.fully_qualified("/robot1", "chatter"), "std_msgs/msg/String",
                        STRING_HASH) == \
        f"0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    assert rz.fully_qualified("/r0", "/map") == "/map"
    with pytest.raises(ProtocolError):
        rz.fully_qualified("", "scan/")


def test_liveliness_tokens_of_the_design_document():
    assert rz.node_token(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "", "listener") == \
        "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
    assert rz.endpoint_token(
        "MS", 2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, 10, "", "listener", "/chatter",
        "std_msgs/msg/String", STRING_HASH, rz.Qos(depth=10)) == (
        "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/"
        f"std_msgs::msg::dds_::String_/{STRING_HASH}/::,10:,:,:,,")
    assert rz.endpoint_token(
        "MP", 2, "8b20917502ee955ac4476e0266340d5c", 0, 10, "", "talker", "/chatter",
        "std_msgs/msg/String", STRING_HASH, rz.Qos(depth=7)) == (
        "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
        f"std_msgs::msg::dds_::String_/{STRING_HASH}/::,7:,:,:,,")
    ns = rz.node_token(0, "ab", 0, "/r0", "mrmap_agent_r0")
    assert ns == "@ros2_lv/0/ab/0/0/NN/%/%r0/mrmap_agent_r0"


def test_qos_fields_leave_rmw_zenoh_defaults_empty():
    assert rz.Qos().keyexpr() == "::,:,:,:,,"
    assert rz.SENSOR_QOS.keyexpr() == "2::,5:,:,:,,"
    assert rz.MAP_QOS.keyexpr() == ":1:,1:,:,:,,"


def test_attachment_layout_and_gid():
    token = "@ros2_lv/0/ab/0/1/MP/%/%/n/%map/nav_msgs::msg::dds_::OccupancyGrid_/H/::,1:,:,:,,"
    gid = rz.entity_gid(token)
    assert len(gid) == 16
    import xxhash

    digest = xxhash.xxh3_128(token.encode()).intdigest()
    low, high = digest & (2**64 - 1), digest >> 64
    assert gid == struct.pack("<QQ", low, high)  # low64 then high64, as rmw_zenoh copies them
    att = rz.Attachment(7, 1_700_000_000_123_456_789, gid)
    data = att.encode()
    assert len(data) == 33
    assert data[:8] == (7).to_bytes(8, "little")
    assert data[8:16] == (1_700_000_000_123_456_789).to_bytes(8, "little")
    assert data[16] == 16 and data[17:] == gid
    assert rz.Attachment.decode(data) == att
    with pytest.raises(ProtocolError):
        rz.Attachment.decode(data[:-1])


def _roundtrip(msg, msgtype):
    raw = bytes(TS.serialize_cdr(msg, msgtype))
    assert raw[:2] == b"\x00\x01"  # CDR little-endian encapsulation header
    return TS.deserialize_cdr(raw, msgtype)


def test_cdr_round_trips_through_rosbags():
    ranges = np.array([1.0, 2.5, 30.0, 0.0], dtype=np.float32)
    scan = Scan(1700000000.25, -1.5, 0.01, 0.05, 30.0, ranges)
    back = scan_of_laser_scan(_roundtrip(rm.laser_scan_msg(TS, scan), rm.LASER_SCAN_TYPE))
    assert back.stamp == pytest.approx(scan.stamp, abs=1e-9)
    assert (back.angle_min, back.angle_increment, back.range_max) == \
        pytest.approx((-1.5, 0.01, 30.0))
    np.testing.assert_array_equal(back.ranges, ranges)
    odom = _roundtrip(rm.odometry_msg(TS, 5.0, (1.0, -2.0, 0.7)), rm.ODOMETRY_TYPE)
    from mrmap.protocol.rosbag import yaw_of

    assert (odom.pose.pose.position.x, odom.pose.pose.position.y) == (1.0, -2.0)
    assert yaw_of(odom.pose.pose.orientation) == pytest.approx(0.7)
    cells = np.array([[-1, 0], [100, 0], [0, -1]], dtype=np.int8)
    grid = _roundtrip(rm.occupancy_grid_msg(TS, 3.0, 0.05, (-1.0, 2.0, 0.0), cells),
                      rm.OCCUPANCY_GRID_TYPE)
    assert (grid.info.width, grid.info.height, grid.header.frame_id) == (2, 3, "map")
    np.testing.assert_array_equal(np.asarray(grid.data).reshape(3, 2), cells)
    pose = _roundtrip(rm.pose_stamped_msg(TS, 1.0, (3.0, 4.0, -0.5)), rm.POSE_STAMPED_TYPE)
    assert yaw_of(pose.pose.orientation) == pytest.approx(-0.5)
    tf = _roundtrip(rm.tf_message(TS, [rm.transform_stamped_msg(TS, 1.0, "map", "r0/base_link",
                                                                (1.0, 2.0, 0.3))]), rm.TF_TYPE)
    assert tf.transforms[0].child_frame_id == "r0/base_link"


def test_ros_no_return_readings_are_no_hit_beams():
    msg = rm.laser_scan_msg(TS, Scan(0.0, 0.0, 0.1, 0.1, 10.0,
                                     np.array([1.0, 2.0, 3.0], dtype=np.float32)))
    msg.ranges[:] = [np.inf, np.nan, 12.0]
    np.testing.assert_array_equal(scan_of_laser_scan(msg).ranges, [10.0, 10.0, 10.0])


def _center_args(*argv):
    parser = argparse.ArgumentParser()
    parser.add_argument("--ros2", action="store_true")
    add_endpoint_arguments(parser, Role.CENTER)
    return parser.parse_args(list(argv))


def test_default_port_taken_joins_it_with_ros2_or_says_what_to_do():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        conf = json.loads(default_port_conf(_center_args("--ros2"), port=port))
        assert conf["connect"]["endpoints"] == [f"tcp/127.0.0.1:{port}"]
        assert conf["listen"]["endpoints"] == ["tcp/127.0.0.1:0"]
        assert conf["timestamping"]["enabled"]["peer"] is True
        with pytest.raises(EndpointConfigError, match="already in use .* add --ros2 or "
                                                      "--connect"):
            default_port_conf(_center_args(), port=port)
        # endpoint flags given: they decide
        conf = json.loads(default_port_conf(_center_args("--listen", "tcp/127.0.0.1:1"),
                                            port=port))
        assert conf["listen"]["endpoints"] == ["tcp/127.0.0.1:1"]


def test_sim_robot_ros2_driver_publishes_what_a_ros_subscriber_decodes():
    """`mrmap sim-robot --ros2`'s driver: LaserScan / Odometry CDR on the rmw_zenoh keys of
    namespace /r0, each with a 33-byte attachment whose GID is its MP token's."""
    import threading
    import time

    import zenoh

    from mrmap.deploy.distributed import free_port
    from mrmap.deploy.ros2_talker import run_ros2_driver
    from mrmap.protocol.endpoints import zenoh_config_json
    from mrmap.robot_agent.sources import SimSource

    port = free_port()
    listen = zenoh_config_json("peer", listen=[f"tcp/127.0.0.1:{port}"])
    member = zenoh_config_json("peer", connect=[f"tcp/127.0.0.1:{port}"],
                               listen=["tcp/127.0.0.1:0"])
    scan_key = rz.topic_key(0, "/r0/scan", rm.LASER_SCAN_TYPE,
                            rz.type_hash(TS, rm.LASER_SCAN_TYPE))
    got, lock = [], threading.Lock()

    def on_scan(sample):
        with lock:
            got.append((sample.payload.to_bytes(), sample.attachment.to_bytes()))

    with zenoh.open(zenoh.Config.from_json5(listen)) as session:
        sub = session.declare_subscriber(scan_key, on_scan)
        source = SimSource("office_maze", "r0", 3, 0, 1.0, True)
        n = run_ros2_driver(member, source, "r0", 0, threading.Event())
        tokens = [str(r.ok.key_expr) for r in session.liveliness().get("@ros2_lv/0/**",
                                                                        timeout=1)
                  if r.ok is not None]
        deadline = time.monotonic() + 5
        while len(got) < n and time.monotonic() < deadline:
            time.sleep(0.05)
        sub.undeclare()
    assert n == 40 and len(got) >= n - 2  # 1 s at 40 Hz; the last may be in flight at close
    assert tokens == []  # the driver's tokens went with its session
    payload, attachment = got[0]
    msg = TS.deserialize_cdr(payload, rm.LASER_SCAN_TYPE)
    assert msg.header.frame_id == "r0/laser" and len(msg.ranges) > 100
    att = rz.Attachment.decode(attachment)
    assert att.sequence_number == 1 and len(att.gid) == 16
