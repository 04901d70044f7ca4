"""The agent's pieces without Zenoh: the outbox (go-back-N resend, acks), the map replica
(newer versions only, bad tiles refused), the raw-topic source (scan paired with the latest
odometry)."""

import time

import numpy as np
import pytest

from mrmap.protocol import keys
from mrmap.protocol.codec import encode
from mrmap.protocol.messages import Odometry, PoseStamped, Registration, Scan, Tile
from mrmap.robot_agent.outbox_store import DurableOutbox
from mrmap.robot_agent.replica import MapReplica
from mrmap.robot_agent.sources import ZenohRawSource


def _scan(stamp=0.0):
    return Scan(stamp, -1.0, 0.1, 0.1, 30.0, np.full(21, 2.0, dtype=np.float32))


def _reg(seq, boot="b"):
    return Registration("r0", boot, seq, float(seq), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), _scan())


def test_outbox_acks_drop_and_timeouts_resend_everything_unacked_in_order():
    box = DurableOutbox(None, "b")  # memory only
    for seq in range(4):
        box.add(_reg(seq), now=float(seq))
    assert [r.seq for r in box.on_ack("b", 1)] == [0, 1]
    assert box.on_ack("other-boot", 3) == [] and len(box) == 2
    assert box.due_for_resend(now=4.0, timeout_s=5.0) == []  # oldest (seq 2) sent at 2.0
    assert [r.seq for r in box.due_for_resend(now=7.5, timeout_s=5.0)] == [2, 3]
    assert box.due_for_resend(now=8.0, timeout_s=5.0) == []  # just resent
    assert box.resent == 2
    assert [r.seq for r in box.on_ack("b", 3)] == [2, 3] and len(box) == 0


def _tile_bytes(version, value=1.0, level=0, tx=2, ty=-1, size=64):
    return encode(Tile(level, tx, ty, version, np.full((size, size), value, np.float32)))


def test_replica_installs_only_newer_versions_and_refuses_bad_tiles():
    from mrmap.mapping.grid import TileStore

    replica = MapReplica(TileStore())
    key = keys.tile_key("default", 0, 2, -1)
    replica.on_tile_sample(key, _tile_bytes(3, 1.0))
    replica.on_tile_sample(key, _tile_bytes(2, 5.0))  # older: ignored
    replica.on_tile_sample(key, b"junk")  # refused at decode
    replica.on_tile_sample(key, _tile_bytes(4, 7.0, size=32))  # wrong tile size for the store
    replica.on_tile_sample(keys.map_meta_key("default"), b"whatever")  # not a tile key
    assert replica.apply_pending() == 1
    data, version = replica.store.tile(0, 2, -1)
    assert version == 3 and np.all(data == 1.0)
    assert replica.refused == 2
    assert replica.summary() == {"tiles": 1, "version_sum": 3}


def test_raw_source_pairs_each_scan_with_its_stamps_odometry():
    src = ZenohRawSource("r0")
    src.on_scan(encode(_scan(0.0)))  # older than any odometry: cannot be used
    src.on_odom(encode(Odometry("r0", 0.9, (1.0, 0.0, 0.0))))
    src.on_odom(encode(Odometry("r1", 0.95, (9.0, 9.0, 0.0))))  # another robot's: refused
    src.on_odom(encode(Odometry("r0", 1.0, (2.0, 0.0, 0.0))))
    src.on_scan(encode(_scan(1.0)))
    src.on_scan(b"\x00")
    frame = src.next_frame(0.5)
    assert frame.stamp == 1.0 and frame.odom_pose == (2.0, 0.0, 0.0)
    assert src.next_frame(0.05) is None
    assert src.refused == 2


def test_raw_source_waits_for_the_odometry_of_a_scan_that_came_first_and_interpolates():
    src = ZenohRawSource("r0")
    src.on_odom(encode(Odometry("r0", 1.0, (1.0, 0.0, 3.0))))
    src.on_truth(encode(PoseStamped("r0", 1.0, (5.0, 5.0, 0.0))))
    src.on_scan(encode(_scan(1.025)))  # ahead of its odometry and truth (other keys)
    src.on_scan(encode(_scan(1.05)))
    src.on_odom(encode(Odometry("r0", 1.05, (2.0, 1.0, -3.0))))
    src.on_truth(encode(PoseStamped("r0", 1.05, (6.0, 5.0, 0.0))))
    first = src.next_frame(0.5)
    assert first.stamp == 1.025
    assert np.allclose(first.odom_pose[:2], (1.5, 0.5))
    assert abs(abs(first.odom_pose[2]) - np.pi) < 1e-9  # halfway the short way round
    assert np.allclose(first.true_pose, (5.5, 5.0, 0.0))
    second = src.next_frame(0.5)
    assert second.odom_pose == (2.0, 1.0, -3.0) and second.true_pose == (6.0, 5.0, 0.0)
    assert src.unpaired == 0
    src.on_scan(encode(_scan(1.2)))  # its odometry never comes: the newest, after the wait
    t0 = time.monotonic()
    late = src.next_frame(1.0)
    assert late.stamp == 1.2 and late.odom_pose == (2.0, 1.0, -3.0)
    assert time.monotonic() - t0 >= ZenohRawSource.PAIR_WAIT_S * 0.9
    assert src.unpaired == 1


def test_replica_local_registrations_yield_to_the_centers_tiles():
    """The agent's own registrations go into its replica at once; a tile from the center
    newer than the center's last one replaces them (the store's version still grows); an
    older one does not."""
    from mrmap.mapping.config import RegisterConfig
    from mrmap.mapping.grid import TileStore

    replica = MapReplica(TileStore())
    replica.register((0.0, 0.0, 0.0), _scan(), RegisterConfig())
    data, local_version = replica.store.tile(0, 0, 0)
    assert local_version >= 1 and np.any(data != 0)  # written locally
    key = keys.tile_key("default", 0, 0, 0)
    replica.on_tile_sample(key, _tile_bytes(1, 2.0, tx=0, ty=0))  # version 1 from the center
    assert replica.apply_pending() == 1
    data, version = replica.store.tile(0, 0, 0)
    assert np.all(data == 2.0) and version > local_version
    replica.on_tile_sample(key, _tile_bytes(1, 9.0, tx=0, ty=0))  # not newer than the center's
    assert replica.apply_pending() == 0
    assert replica.summary() == {"tiles": 1, "version_sum": 1}


def test_a_restarted_agent_resumes_from_its_newest_registration():
    """The center's last applied registration, unless the outbox holds a newer one that the
    center has not applied yet (then that one: it is where the robot last was)."""
    from mrmap.robot_agent.agent import _newest

    center_last = _reg(10, boot="a")
    assert _newest(center_last, []) is center_last
    assert _newest(None, []) is None
    pending = [_reg(11, boot="a"), _reg(12, boot="a")]
    assert _newest(center_last, pending) is pending[-1]
    assert _newest(None, pending) is pending[-1]
    # an older boot's leftovers never win over a newer applied registration
    assert _newest(_reg(20, boot="b"), [_reg(5, boot="a")]).seq == 20


def test_a_center_tile_older_than_the_robots_own_registrations_keeps_them(monkeypatch):
    """A center tile sent before the center applied this robot's newest registrations
    (Tile.map_version below the one its ack named) gets them written back, into that tile
    only; a tile that holds them replaces the local content as it is."""
    import mrmap.robot_agent.replica as replica_module
    from mrmap.mapping.config import RegisterConfig
    from mrmap.mapping.grid import TileStore

    params = RegisterConfig()
    replica = MapReplica(TileStore())
    monkeypatch.setattr(replica_module, "WRITE_BACK_AFTER_S", 0.0)  # every lacking tile
    monkeypatch.setattr(replica_module, "EARLY_OWN", 0)
    replica.register((0.0, 0.0, 0.0), _scan(), params, seq=0)
    local_here, _ = replica.store.tile(0, 0, 0)
    local_beside, _ = replica.store.tile(0, 0, -1)  # the scan reaches this tile too
    assert np.any(local_here != 0) and np.any(local_beside != 0)
    replica.on_ack(0, map_version=10)
    key = keys.tile_key("default", 0, 0, 0)

    def center_tile(version, value, map_version):
        return encode(Tile(0, 0, 0, version, np.full((64, 64), value, np.float32),
                           map_version))

    replica.on_tile_sample(key, center_tile(1, 0.0, map_version=5))  # sent before seq 0
    assert replica.apply_pending() == 1
    data, _ = replica.store.tile(0, 0, 0)
    np.testing.assert_array_equal(data, local_here)  # seq 0 written back over the zeros
    np.testing.assert_array_equal(replica.store.tile(0, 0, -1)[0], local_beside)  # once only
    assert replica.written_back == 1

    replica.on_tile_sample(key, center_tile(2, 2.0, map_version=10))  # holds seq 0
    assert replica.apply_pending() == 1
    assert np.all(replica.store.tile(0, 0, 0)[0] == 2.0)

    replica.register((0.0, 0.0, 0.0), _scan(), params, seq=1)  # not acked yet: not held
    replica.on_tile_sample(key, center_tile(3, 2.0, map_version=11))
    assert replica.apply_pending() == 1
    data, _ = replica.store.tile(0, 0, 0)
    assert np.any(data != 2.0) and replica.written_back == 2

    monkeypatch.setattr(replica_module, "WRITE_BACK_AFTER_S", 60.0)  # lag this short: as is
    replica.register((0.0, 0.0, 0.0), _scan(), params, seq=2)
    replica.on_tile_sample(key, center_tile(4, 3.0, map_version=12))
    assert replica.apply_pending() == 1
    assert np.all(replica.store.tile(0, 0, 0)[0] == 3.0) and replica.written_back == 2

    monkeypatch.setattr(replica_module, "EARLY_OWN", 16)  # a boot's first ones: at once
    replica.register((0.0, 0.0, 0.0), _scan(), params, seq=3)
    replica.on_tile_sample(key, center_tile(5, 3.0, map_version=13))
    assert replica.apply_pending() == 1
    assert np.any(replica.store.tile(0, 0, 0)[0] != 3.0) and replica.written_back > 2


def test_a_drivers_stream_gets_the_real_logs_odometry_prior_the_in_process_sim_not():
    import argparse

    from mrmap.deploy.commands.agent import add_arguments, agent_config
    from mrmap.deploy.replay import LOG_ODOMETRY_PRIOR

    parser = argparse.ArgumentParser()
    add_arguments(parser)

    def hector(*argv):
        return agent_config(parser.parse_args(["--robot", "r0", *argv])).mapping.hector

    for source in ("zenoh", "log"):
        h = hector("--source", source, "--initial-pose", "0,0,0")
        assert {k: getattr(h, k) for k in LOG_ODOMETRY_PRIOR} == LOG_ODOMETRY_PRIOR
        off = hector("--source", source, "--initial-pose", "0,0,0", "--no-odom-prior")
        assert off.odometry_prior_translation == 0.0 and off.odometry_prior_angle == 0.0
    assert hector("--source", "sim").odometry_prior_translation == 0.0


def test_raw_source_follows_a_restarted_drivers_clock():
    src = ZenohRawSource("r0")
    src.on_odom(encode(Odometry("r0", 10.0, (1.0, 0.0, 0.0))))
    src.on_scan(encode(_scan(10.0)))
    assert src.next_frame(0.5).odom_pose == (1.0, 0.0, 0.0)
    src.on_odom(encode(Odometry("r0", 9.99, (9.0, 9.0, 0.0))))  # late: ignored
    src.on_odom(encode(Odometry("r0", 0.025, (0.5, 0.0, 0.0))))  # started over
    src.on_scan(encode(_scan(0.025)))
    frame = src.next_frame(0.5)
    assert frame.stamp == 0.025 and frame.odom_pose == (0.5, 0.0, 0.0)
    assert src.unpaired == 0


def test_install_period_flag_sets_the_tuning_and_a_negative_one_is_refused():
    import argparse

    from mrmap.deploy.commands.agent import add_arguments, agent_config
    from mrmap.mapping.errors import MappingError
    from mrmap.robot_agent.config import AgentTuning

    parser = argparse.ArgumentParser()
    add_arguments(parser)

    def tuning(*argv):
        return agent_config(parser.parse_args(["--robot", "r0", *argv])).tuning

    assert tuning() == AgentTuning()
    assert tuning("--install-period", "1.0").install_period_s == 1.0
    with pytest.raises(MappingError, match="install_period_s"):
        tuning("--install-period", "-1")


def test_sensor_timing_keeps_the_first_frames_work_in_cpu():
    from mrmap.robot_agent.sources import FIRST_WORK, SensorTiming

    timing = SensorTiming(0.025)
    timing.start()
    for _ in range(FIRST_WORK + 5):
        assert timing.take(0.0)
        sum(range(20_000))  # some work on this thread before the next request
        timing.asked()
    cpu = timing.summary()["first_work_cpu_ms"]
    assert len(cpu) == FIRST_WORK and all(ms > 0.0 for ms in cpu)
