"""RegisterScan into given tiles only (mapping.register.within): those tiles end exactly as
the whole scan's RegisterScan leaves them, nothing outside their box is written; the agent's
write-back gives the same replica with it as without it."""

import random

import numpy as np
import pytest

from mrmap.mapping.config import RegisterConfig
from mrmap.mapping.errors import MappingError
from mrmap.mapping.grid import TileStore
from mrmap.mapping.register import register_scan
from mrmap.mapping.register.within import register_scan_within, tiles_window
from mrmap.protocol import keys
from mrmap.protocol.codec import encode
from mrmap.protocol.geometry import TileGeometry
from mrmap.protocol.messages import Tile
from mrmap.robot_agent.sources import SimSource


@pytest.fixture(scope="module")
def frames():
    """Real sim scans (walls, doorways, no-hit beams) and their true poses."""
    source = SimSource("office_maze", "r3", 12, 0, 0.0, True)
    return [source.next_frame() for _ in range(160)]


def _same_tile(a: TileStore, b: TileStore, key) -> bool:
    ta, tb = a.tile(*key), b.tile(*key)
    if tb is None:
        return ta is None or not np.any(ta[0])
    la, lb = a.levels[key[0]], b.levels[key[0]]
    return (np.array_equal(ta[0], tb[0])
            and np.array_equal(la.prob[la.slot(key[1], key[2])], lb.prob[lb.slot(key[1],
                                                                                 key[2])]))


@pytest.mark.parametrize("fill_gap", [None, 0.0])
def test_the_given_tiles_end_as_the_whole_scans_registration_leaves_them(frames, fill_gap):
    """Replays of 6 scans (poses jittered) into 1-3 tiles of any level of a warm map: every
    given tile bit for bit (log-odds and prob) as after register_scan, over 30 draws."""
    params = RegisterConfig() if fill_gap is None else RegisterConfig(fill_gap=fill_gap)
    rng = random.Random(7)
    full, within = TileStore(), TileStore()
    for f in frames[:40:4]:
        register_scan(full, f.true_pose, f.scan, params)
        register_scan(within, f.true_pose, f.scan, params)
    checked = 0
    for _ in range(30):
        tiles = rng.sample(sorted(full.all_tiles()), rng.choice([1, 1, 2, 3]))
        for key in tiles:  # the given tiles start equal (the rest of `within` may lag)
            data, _ = full.tile(*key)
            old = within.tile(*key)
            within.put_tile(*key, data.copy(), old[1] + 1 if old is not None else 1)
        start = rng.randrange(40, len(frames) - 6)
        for f in frames[start:start + 6]:
            pose = (f.true_pose[0] + rng.uniform(-0.05, 0.05),
                    f.true_pose[1] + rng.uniform(-0.05, 0.05), f.true_pose[2])
            register_scan(full, pose, f.scan, params)
            register_scan_within(within, pose, f.scan, tiles, params)
        for key in tiles:
            assert _same_tile(full, within, key), key
            checked += 1
    assert checked >= 30


def test_nothing_outside_the_tiles_box_is_written(frames):
    f = frames[50]
    store = TileStore()
    key = (0, int(f.true_pose[0] // 3.2), int(f.true_pose[1] // 3.2))
    register_scan_within(store, f.true_pose, f.scan, [key])
    lo_x, hi_x, lo_y, hi_y = tiles_window(store.geometry, [key]).tolist()
    written = [k for k in store.all_tiles() if np.any(store.tile(*k)[0])]
    assert key in written
    for level, tx, ty in written:
        span = 64 << level
        assert tx * span <= hi_x and (tx + 1) * span - 1 >= lo_x
        assert ty * span <= hi_y and (ty + 1) * span - 1 >= lo_y


def test_tiles_window_spans_every_level_and_no_tiles_is_refused():
    g = TileGeometry()
    assert tiles_window(g, [(0, 1, -1)]).tolist() == [64, 127, -64, -1]
    assert tiles_window(g, [(2, 0, 0), (0, -1, 5)]).tolist() == [-64, 255, 0, 383]
    with pytest.raises(MappingError):
        tiles_window(g, [])


def test_the_write_back_leaves_the_same_replica_with_the_tiles_only_replay(frames, monkeypatch):
    """Two replicas, the same own registrations and the same older center tiles: one replays
    into the copied tiles only (as the agent does), the other the whole scans (as before);
    every tile the same."""
    import mrmap.robot_agent.replica as replica_module
    from mrmap.robot_agent.replica import MapReplica

    monkeypatch.setattr(replica_module, "WRITE_BACK_AFTER_S", 0.0)
    params = RegisterConfig()

    def replica_after_write_back() -> MapReplica:
        replica = MapReplica(TileStore())
        for seq, f in enumerate(frames[60:68]):
            replica.register(f.true_pose, f.scan, params, seq=seq)
        replica.on_ack(4, map_version=95)  # seqs 0-4 applied by map version 95, 5-7 by 100
        replica.on_ack(7, map_version=100)
        for n, key in enumerate(sorted(replica.store.all_tiles())[::3]):
            data = np.full((64, 64), -0.5, np.float32)  # each lacks the last 3 registrations
            replica.on_tile_sample(keys.tile_key("default", *key),
                                   encode(Tile(*key, 10 + n, data, map_version=95)))
        replica.apply_pending()
        return replica

    tiles_only = replica_after_write_back()
    monkeypatch.setattr(replica_module, "register_scan_within",
                        lambda store, pose, scan, _tiles, p: register_scan(store, pose, scan, p))
    whole = replica_after_write_back()
    assert tiles_only.written_back == whole.written_back > 0
    assert set(whole.store.all_tiles()) <= set(tiles_only.store.all_tiles())
    for key in whole.store.all_tiles():
        assert np.array_equal(tiles_only.store.tile(*key)[0], whole.store.tile(*key)[0]), key
