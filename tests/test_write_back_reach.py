"""The write-back's reach (mapping.register.reach, robot_agent.replica): a registration writes
no tile outside the tiles its last RegisterScan planned, whatever those tiles hold, so the
replica skips replaying it into the others and ends bit for bit as replaying every one."""

import numpy as np
import pytest

import mrmap.robot_agent.replica as replica_module
from mrmap.mapping.config import MappingConfig
from mrmap.mapping.grid import TileStore
from mrmap.mapping.register import register_scan
from mrmap.mapping.register.reach import reached_tiles
from mrmap.protocol import keys
from mrmap.protocol.codec import encode
from mrmap.protocol.messages import Tile
from mrmap.robot_agent.replica import MapReplica
from mrmap.robot_agent.sources import SimSource

PARAMS = MappingConfig().register


def _frames(robot: str, robots: int, seconds: float) -> list:
    source = SimSource("office_maze", robot, robots, 0, duration_s=seconds, fast=True)
    frames = []
    while (f := source.next_frame()) is not None:
        frames.append(f)
    return frames


def _tiles(store: TileStore) -> dict:
    return {key: store.tile(*key)[0].copy() for key in store.all_tiles()}


def test_a_registration_writes_only_tiles_in_its_reach_whatever_they_hold():
    frames = _frames("r0", 2, 6.0)
    warm = TileStore()
    for f in frames[:120:3]:
        register_scan(warm, f.true_pose, f.scan, PARAMS)
    rng = np.random.default_rng(1)
    other = TileStore()  # every tile of the warm map, with other content (within the clamps)
    for key in warm.all_tiles():
        noise = rng.uniform(-3.0, 3.0, (64, 64)).astype(np.float32)
        noise[rng.random((64, 64)) < 0.5] = 0.0
        other.put_tile(*key, noise, 1)
    outside_changed = 0
    reach_sizes = []
    for f in frames[120:240:10]:
        register_scan(warm, f.true_pose, f.scan, PARAMS)
        reach = reached_tiles(warm)
        reach_sizes.append(len(reach.tiles()))
        assert all(t in reach for t in reach.tiles())
        before = _tiles(other)
        register_scan(other, f.true_pose, f.scan, PARAMS)
        after = _tiles(other)
        changed = {k for k in after if k not in before or np.any(after[k] != before[k])}
        assert changed  # the scan does write something here
        outside_changed += len(changed - reach.tiles())
    assert outside_changed == 0
    # the reach is not the whole map (else the write-back could skip nothing)
    assert max(reach_sizes) < len(warm.all_tiles())


class _Clock:
    """time.monotonic for the replica: 0.2 s a registration."""

    def __init__(self):
        self.now = 100.0

    def monotonic(self):
        return self.now


def _run_replica(monkeypatch, known_reach: bool, after_s: float = 0.0, clock=None):
    """Robot r0 registers its scans into its replica (seq per registration, acked with the
    center's map version); the center's map (r1's scans, and r0's up to a point) comes back as
    tiles sent before the newest r0 registrations were applied. after_s: WRITE_BACK_AFTER_S;
    clock: the replica's time (advanced 0.2 s a registration), or the real one."""
    monkeypatch.setattr(replica_module, "WRITE_BACK_AFTER_S", after_s)
    monkeypatch.setattr(replica_module, "EARLY_OWN", 0)
    if clock is not None:
        monkeypatch.setattr(replica_module, "time", clock)
    if not known_reach:  # every registration's reach unknown: each lacking tile gets all
        monkeypatch.setattr(replica_module, "reached_tiles", lambda store: None)
    own = _frames("r0", 2, 8.0)[::8]
    others = _frames("r1", 2, 8.0)[::8]
    replica = MapReplica(TileStore())
    center = TileStore()
    version = 0
    tile_versions: dict = {}
    for k, (mine, theirs) in enumerate(zip(own, others, strict=False)):
        if clock is not None:
            clock.now += 0.2
        replica.register(mine.true_pose, mine.scan, PARAMS, seq=k)
        register_scan(center, theirs.true_pose, theirs.scan, PARAMS)
        version += 1
        if k % 3 == 0:  # r0's registration applied by the center every third scan only
            register_scan(center, mine.true_pose, mine.scan, PARAMS)
            version += 1
            replica.on_ack(k, map_version=version + 1)  # applied after the tiles below
        if k % 2 == 1:
            for key in center.all_tiles()[k % 4::3]:
                tile_versions[key] = tile_versions.get(key, 0) + 1
                data = center.tile(*key)[0]
                replica.on_tile_sample(keys.tile_key("default", *key),
                                       encode(Tile(*key, tile_versions[key], data.copy(),
                                                   version)))
            replica.apply_pending()
    return replica


def test_the_write_back_skips_replays_that_cannot_reach_and_ends_the_same(monkeypatch):
    with pytest.MonkeyPatch.context() as mp:
        every = _run_replica(mp, known_reach=False)
    with pytest.MonkeyPatch.context() as mp:
        reach = _run_replica(mp, known_reach=True)
    assert every.written_back > 0 and every.write_back_skipped == 0
    assert reach.write_back_skipped > 0  # the case this is for happened
    assert reach.written_back < every.written_back
    a, b = _tiles(every.store), _tiles(reach.store)
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=str(key))


def test_the_shortcut_for_batches_lacking_only_young_registrations_decides_as_the_full_pass(
        monkeypatch):
    """_lacks_old (no installed tile lacks a registration old enough to write back) returns
    False only where _write_back's full pass writes nothing back: the same tiles, the same
    counts, with the shortcut and with the full pass at every batch."""
    calls = {"false": 0}
    real = MapReplica._lacks_old

    def counted(self, installed, young):
        out = real(self, installed, young)
        calls["false"] += not out
        return out

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(MapReplica, "_lacks_old", lambda self, installed, young: True)
        full = _run_replica(mp, known_reach=True, after_s=0.3, clock=_Clock())
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(MapReplica, "_lacks_old", counted)
        short = _run_replica(mp, known_reach=True, after_s=0.3, clock=_Clock())
    assert calls["false"] > 0 and full.written_back > 0  # both ways happened
    assert (short.written_back, short.write_back_skipped) == \
        (full.written_back, full.write_back_skipped)
    a, b = _tiles(full.store), _tiles(short.store)
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=str(key))


def test_acks_out_of_order_turn_the_shortcut_off():
    """An ack naming a lower map version than an earlier one (0: unknown) leaves applied_at
    out of order: _lacks_old then always takes the full pass."""
    replica = MapReplica(TileStore())
    frames = _frames("r0", 1, 1.0)[:3]
    for k, f in enumerate(frames):
        replica.register(f.true_pose, f.scan, PARAMS, seq=20 + k)
    replica.on_ack(20, map_version=10)
    installed = {(0, 0, 0): 50}  # holds every acked one
    assert replica._lacks_old(installed, young=1e18)  # seq 22 is not acked: lacked
    assert not replica._lacks_old(installed, young=replica._own[0].at)  # only seq 20 is old
    replica.on_ack(21, map_version=0)
    assert replica._lacks_old(installed, young=replica._own[0].at)  # out of order: full pass
