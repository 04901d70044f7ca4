"""What "dropped" means (robot_agent.sources.SensorTiming) and the paced sim source that
counts it: a scan captured at its instant and not handed to the agent because the agent came
for it more than drop_late_s later; the replica's channel drain (newest sample per tile)."""

import time

import numpy as np
import pytest

from mapping.grid import TileStore
from protocol import keys
from protocol.codec import encode
from protocol.messages import Tile
from robot_agent.replica import MapReplica
from robot_agent.sources import SensorTiming, SimSource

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


def test_coarse_tiles_from_the_channel_wait_for_their_period_and_fine_ones_do_not():
    fine, coarse = keys.tile_key("default", 0, 1, 0), keys.tile_key("default", 1, 1, 0)

    def tile(level, version):
        return encode(Tile(level, 1, 0, version, np.full((64, 64), version, np.float32)))

    channel = _Channel([_Sample(fine, tile(0, 1)), _Sample(coarse, tile(1, 1))])
    replica = MapReplica(TileStore(), channel, coarse_period_s=1e6)
    assert replica.apply_pending() == 2  # a coarse tile's first sample goes in at once
    channel._samples += [_Sample(fine, tile(0, 2)), _Sample(coarse, tile(1, 2)),
                         _Sample(coarse, tile(1, 3))]
    assert replica.apply_pending() == 1  # the fine one; the coarse one is held, newest only
    assert replica.held == 1 and replica.superseded == 1
    assert replica.store.tile(1, 1, 0)[1] == 1 and replica.store.tile(0, 1, 0)[1] == 2
    at_once = MapReplica(TileStore(), _Channel([_Sample(coarse, tile(1, v)) for v in (1, 2)]),
                         coarse_period_s=0.0)
    assert at_once.apply_pending() == 1 and at_once.store.tile(1, 1, 0)[1] == 2
