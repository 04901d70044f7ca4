"""What "dropped" means (robot_agent.sources.SensorTiming) and the paced sim source that
counts it: a scan captured at its instant and not handed to the agent because the agent came
for it more than drop_late_s later; the replica's channel drain (newest sample per tile)."""

import time

import numpy as np
import pytest

from mrmap.mapping.grid import TileStore
from mrmap.protocol import keys
from mrmap.protocol.codec import encode
from mrmap.protocol.messages import Scan, Tile
from mrmap.robot_agent.replica import MapReplica, view_tiles
from mrmap.robot_agent.sources import SensorTiming, SimSource

PERIOD = 0.025


def test_timing_drops_only_beyond_the_threshold_and_counts_late_scans():
    t = SensorTiming(PERIOD, drop_late_s=PERIOD)
    assert t.take(0.0) and t.take(0.02) and not t.take(0.026) and t.take(0.01)
    s = t.summary()
    assert (s["captured"], s["dropped"], s["late"]) == (4, 1, 0)
    never = SensorTiming(PERIOD)  # drop_late_s = 0: falls behind instead, counted late
    assert all(never.take(lag) for lag in (0.0, 0.03, 0.5))
    s = never.summary()
    assert (s["captured"], s["dropped"], s["late"]) == (3, 0, 2)
    assert s["lag_ms"]["max"] == pytest.approx(500.0)


def _drain(source):
    frames = []
    while (f := source.next_frame()) is not None:
        frames.append(f)
    return frames


def test_a_paced_source_started_late_drops_the_scans_it_missed():
    start_at = time.time() - 0.5  # the run began half a second before this agent was ready
    source = SimSource("box", "r0", 1, 0, duration_s=1.0, fast=False, drop_late_s=PERIOD,
                       start_at=start_at)
    frames = _drain(source)
    s = source.stats()
    assert s["captured"] == 40 == len(frames) + s["dropped"]
    # scans stamped up to 0.45 s were at least 50 ms old when it could first take them
    assert s["dropped"] >= 19
    assert all(f.stamp > 0.45 for f in frames)
    assert all(f.captured_at == pytest.approx(start_at + f.stamp, abs=1e-6) for f in frames)
    assert s["ready_lag_s"] >= 0.5


def test_sources_given_one_stop_capture_nothing_from_it_and_finish_a_settle_later():
    start_at = time.time() + 0.05
    stop_at = start_at + 0.3  # before the 1 s of sim time: the stop ends the stream
    sources = [SimSource("box", "r0", 1, 0, duration_s=1.0, fast=False, start_at=at,
                         stop_at=stop_at) for at in (start_at, start_at + 0.1)]
    for source in sources:  # the second started later (and is drained late): the same stop
        frames = []
        while not source.finished:
            f = source.next_frame(0.05)
            if f is not None:
                frames.append(f)
            elif not source.finished:  # past the stop: nothing, until the settle is over
                assert time.time() >= stop_at - 0.05
        finished_at = time.time()
        assert frames and all(f.captured_at < stop_at for f in frames)
        assert frames[-1].captured_at > stop_at - 2 * PERIOD  # it ran up to the stop
        assert finished_at >= stop_at + SimSource.SETTLE_AFTER_STOP_S
        assert source.next_frame(0.05) is None and source.finished
    short = SimSource("box", "r0", 1, 0, duration_s=0.1, fast=False, start_at=start_at,
                      stop_at=stop_at)  # its duration ends first: it still ends with the fleet
    frames = _drain_until_finished(short)
    assert len(frames) == 4 and time.time() >= stop_at + SimSource.SETTLE_AFTER_STOP_S


def _drain_until_finished(source):
    frames = []
    while not source.finished:
        if (f := source.next_frame(0.05)) is not None:
            frames.append(f)
    return frames


def test_a_fast_source_hands_over_every_scan():
    source = SimSource("box", "r0", 1, 0, duration_s=0.5, fast=True, drop_late_s=PERIOD)
    frames = _drain(source)
    s = source.stats()
    assert len(frames) == s["captured"] == 20 and s["dropped"] == 0
    assert [f.stamp for f in frames] == pytest.approx(np.arange(1, 21) * PERIOD)


class _Sample:
    def __init__(self, key, payload):
        self.key_expr = key
        self.payload = self
        self._payload = payload

    def to_bytes(self):
        return self._payload


class _Channel:
    def __init__(self, samples):
        self._samples = list(samples)

    def try_recv(self):
        return self._samples.pop(0) if self._samples else None


def _tile(tx, version, value):
    return encode(Tile(0, tx, 0, version, np.full((64, 64), value, np.float32)))


def test_the_replica_installs_the_newest_sample_of_each_tile_from_its_channel():
    k1, k2 = (keys.tile_key("default", 0, tx, 0) for tx in (1, 2))
    channel = _Channel([_Sample(k1, _tile(1, 1, 1.0)), _Sample(k2, _tile(2, 1, 2.0)),
                        _Sample(k1, _tile(1, 2, 3.0))])
    replica = MapReplica(TileStore(), channel)
    assert replica.apply_pending() == 2
    assert replica.superseded == 1
    data, version = replica.store.tile(0, 1, 0)
    assert version == 2 and np.all(data == 3.0)
    assert replica.store.tile(0, 2, 0)[1] == 1
    assert replica.apply_pending() == 0


def test_an_install_budget_leaves_the_rest_in_the_channel_for_the_next_scans():
    samples = [_Sample(keys.tile_key("default", 0, tx, 0), _tile(tx, 1, float(tx)))
               for tx in range(5)]
    replica = MapReplica(TileStore(), _Channel(samples))
    assert [replica.apply_pending(2) for _ in range(4)] == [2, 2, 1, 0]
    assert replica.postponed == 2
    assert sorted(replica.store.all_tiles()) == [(0, tx, 0) for tx in range(5)]


def _scan_hitting(points_robot_frame):
    """A scan whose beams hit exactly these robot-frame points (one beam each, others miss)."""
    angles = np.arctan2(points_robot_frame[:, 1], points_robot_frame[:, 0])
    inc = 2 * np.pi / 720
    ranges = np.full(720, 30.0, np.float32)
    for (px, py), a in zip(points_robot_frame, angles, strict=True):
        ranges[int(round((a + np.pi) / inc)) % 720] = np.hypot(px, py)
    return Scan(0.0, -np.pi, inc, 0.1, 30.0, ranges)


def test_view_tiles_are_the_endpoints_tiles_on_every_level_and_their_neighbours():
    geometry = TileStore().geometry  # 64-cell tiles of 0.05 m: 3.2 / 6.4 / 12.8 m
    rng = np.random.default_rng(3)
    endpoints = rng.uniform(-12.0, 12.0, size=(300, 2))
    pose = (4.0, -7.0, 0.7)
    c, s_ = np.cos(0.7), np.sin(0.7)
    wx = 4.0 + c * endpoints[:, 0] - s_ * endpoints[:, 1]
    wy = -7.0 + s_ * endpoints[:, 0] + c * endpoints[:, 1]
    expected = set()
    for lv in range(geometry.levels):
        tx, ty = geometry.world_to_tile(lv, wx, wy)
        for a, b in zip(tx.tolist(), ty.tolist(), strict=True):
            expected |= {(lv, a + da, b + db) for da in (-1, 0, 1) for db in (-1, 0, 1)}
    assert view_tiles(geometry, pose, endpoints, 1) == expected
    assert view_tiles(geometry, pose, endpoints[:0], 1) == frozenset()


def test_tiles_out_of_view_wait_newest_only_until_they_come_into_view():
    near, far = keys.tile_key("default", 0, 0, 0), keys.tile_key("default", 0, 5, 0)

    def tile(tx, version):
        return encode(Tile(0, tx, 0, version, np.full((64, 64), version, np.float32)))

    replica = MapReplica(TileStore(), _Channel([_Sample(far, tile(5, 1))]))
    assert replica.apply_pending() == 1  # no view yet: everything goes in
    replica.look_at((1.0, 1.0, 0.0), _scan_hitting(np.array([[1.0, 0.5]])))  # tile (0, 0)
    replica._channel._samples += [_Sample(near, tile(0, 1)), _Sample(far, tile(5, 2)),
                                  _Sample(far, tile(5, 3))]
    assert replica.apply_pending() == 1  # the near one; the far one waits, newest only
    assert replica.held == 1 and replica.deferred == 2 and replica.superseded == 1
    assert replica.store.tile(0, 5, 0)[1] == 1
    replica.look_at((16.5, 1.0, 0.0), _scan_hitting(np.array([[0.3, 0.2]])))  # tile (5, 0)
    assert replica.apply_pending() == 1 and replica.held == 0
    data, version = replica.store.tile(0, 5, 0)
    assert version == 3 and np.all(data == 3.0)


def test_prepare_creates_the_views_tiles_empty_and_center_tiles_still_go_in():
    replica = MapReplica(TileStore())
    replica.look_at((1.0, 1.0, 0.0), _scan_hitting(np.array([[1.0, 0.5]])))
    replica.prepare()
    tiles = replica.store.all_tiles()
    assert set(tiles) == set(replica._view)
    for tile in tiles:
        data, version = replica.store.tile(*tile)
        assert version == 0 and not data.any()
    assert replica.summary() == {"tiles": 0, "version_sum": 0}  # nothing from the center
    replica.on_tile_sample(keys.tile_key("default", 0, 0, 0), _tile(0, 1, 2.0))
    assert replica.apply_pending() == 1
    data, _ = replica.store.tile(0, 0, 0)
    assert np.all(data == 2.0)
