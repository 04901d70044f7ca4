"""The center's tile encoding from the map's pool (codec.encode_tile, TileStore.tile_view):
the bytes every receiver gets are exactly encode(Tile(...))'s, whatever the array's layout,
and a published payload does not change when the map is written afterwards."""

import queue

import numpy as np
import pytest

from mrmap.center.ledger import RegistrationLedger
from mrmap.center.stats import CenterCounters
from mrmap.center.writer import MapWriter, TileCache
from mrmap.mapping.config import RegisterConfig
from mrmap.mapping.grid import TileStore
from mrmap.mapping.register import register_scans
from mrmap.protocol.codec import decode, encode, encode_tile
from mrmap.protocol.errors import EncodeError
from mrmap.protocol.messages import Scan, Tile


def _scan(seed: int) -> Scan:
    rng = np.random.default_rng(seed)
    ranges = rng.uniform(0.5, 9.0, 360).astype(np.float32)
    ranges[::17] = 30.0  # some no-hit beams: cleared to the clearing range
    return Scan(0.0, -np.pi, 2 * np.pi / 360, 0.1, 25.0, ranges)


def _mapped_store(scans: int = 4) -> TileStore:
    store = TileStore()
    poses = [(0.3 * k, -0.2 * k, 0.1 * k) for k in range(scans)]
    register_scans(store, poses, [_scan(k) for k in range(scans)])
    return store


class _Link:
    def __init__(self):
        self.tiles: list[tuple[tuple[int, int, int], bytes]] = []

    def publish_tile(self, tile, payload):
        self.tiles.append((tile, payload))

    def publish_ack(self, robot_id, payload):
        pass

    def publish_stats(self, payload):
        pass

    def publish_meta(self, payload):
        pass


@pytest.mark.parametrize("layout", ["pool_view", "transposed", "float64", "copy"])
def test_encode_tile_is_byte_identical_to_encode_of_a_tile(layout):
    store = _mapped_store()
    for lv, tx, ty in store.all_tiles():
        view, version = store.tile_view(lv, tx, ty)
        data = {"pool_view": view, "transposed": view.T, "float64": view.astype(np.float64),
                "copy": view.copy()}[layout]
        payload = encode_tile(lv, tx, ty, version, data, store.map_version)
        assert payload == encode(Tile(lv, tx, ty, version, data, store.map_version))
        tile = decode(payload)
        assert (tile.level, tile.tx, tile.ty, tile.version) == (lv, tx, ty, version)
        assert np.array_equal(tile.data, np.asarray(data, np.float32))


def test_encode_tile_refuses_what_encode_refuses():
    with pytest.raises(EncodeError, match="Tile"):
        encode_tile(0, 0, 0, 2**64, np.zeros((64, 64), np.float32), 1)


def test_tile_view_shares_the_pool_and_matches_tile():
    store = _mapped_store()
    assert store.tile_view(0, 10_000, 10_000) is None
    for t in store.all_tiles():
        view, version = store.tile_view(*t)
        data, same_version = store.tile(*t)
        assert version == same_version and np.array_equal(view, data)
        assert view.flags.c_contiguous and view.dtype == np.float32
        assert np.shares_memory(view, store.levels[t[0]].logodds)


def test_writer_publishes_encode_bytes_that_later_writes_leave_alone():
    store = _mapped_store()
    link, cache = _Link(), TileCache()
    writer = MapWriter(store, RegisterConfig(), queue.Queue(), RegistrationLedger(),
                       CenterCounters(), link, cache, tile_max_rate_hz=0.0,
                       stats_period_s=1.0, out_dir=None, save_period_s=0.0)
    tiles = store.all_tiles()
    expected = [encode(Tile(*t, store.tile(*t)[1], store.tile(*t)[0], store.map_version))
                for t in tiles]
    writer._publish_tiles(tiles)
    assert [t for t, _ in link.tiles] == tiles
    assert [p for _, p in link.tiles] == expected
    assert dict(cache.items()) == dict(zip(tiles, expected, strict=True))
    before = {t: store.tile(*t)[1] for t in tiles}
    register_scans(store, [(0.1, 0.1, 0.0)] * 3, [_scan(9)] * 3)  # the same cells again
    assert any(store.tile(*t)[1] != before[t] for t in tiles)
    assert [p for _, p in link.tiles] == expected  # the bytes put are their own
