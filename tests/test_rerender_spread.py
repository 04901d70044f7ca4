"""A re-render's tiles go out a few at a time (center/rerender_spread.py), through the writer."""

from __future__ import annotations

import queue
import threading
import time

import numpy as np

from mrmap.center.ledger import RegistrationLedger
from mrmap.center.rerender_spread import RerenderSpread
from mrmap.center.stats import CenterCounters
from mrmap.center.writer import MapWriter, TileCache
from mrmap.mapping.config import RegisterConfig
from mrmap.mapping.grid import TileStore
from mrmap.mapping.rerender import RenderBatch, install


def _tiles(n, level=0):
    return [(level, k, 0) for k in range(n)]


def test_a_burst_goes_at_once_the_rest_at_the_rate():
    spread = RerenderSpread(tiles_per_s=100.0, burst=4, most_s=10.0)
    spread.add(_tiles(20), now=0.0)
    assert len(spread.take(0.0)) == 4  # the burst
    assert spread.take(0.005) == []  # half a tile's interval later: nothing
    assert len(spread.take(0.05)) == 5  # 50 ms at 100 tiles/s
    assert abs(spread.next_due_in(0.05) - 0.01) < 1e-9  # the next in a tile's interval
    rest = spread.take(1.0)
    assert len(rest) == 11 and spread.pending == 0 and spread.next_due_in(1.0) is None
    assert spread.spread == 20


def test_a_large_re_render_is_out_within_most_s():
    spread = RerenderSpread(tiles_per_s=10.0, burst=1, most_s=0.5)
    spread.add(_tiles(400), now=0.0)
    out = spread.take(0.0)
    out += spread.take(0.25)
    assert 190 <= len(out) <= 210  # the rate was raised to 800 tiles/s
    out += spread.take(0.5)
    assert len(out) == 400 and len(set(out)) == 400


def test_coarse_levels_go_first_and_each_tile_once():
    spread = RerenderSpread(tiles_per_s=1.0, burst=3, most_s=0.0)
    spread.add([(0, 1, 1), (2, 0, 0), (1, 5, 5), (0, 0, 0)], now=0.0)
    spread.add([(2, 0, 0)], now=0.0)  # already waiting: not twice
    assert spread.take(0.0) == [(2, 0, 0), (1, 5, 5), (0, 0, 0)]
    assert spread.take_all() == [(0, 1, 1)]


def test_tiles_a_registration_changed_are_taken_out():
    spread = RerenderSpread(tiles_per_s=1.0, burst=1, most_s=0.0)
    spread.add(_tiles(3), now=0.0)
    spread.discard([(0, 1, 0), (0, 9, 9)])  # (0, 9, 9) never waited
    assert spread.taken_out == 1
    assert spread.take_all() == [(0, 0, 0), (0, 2, 0)]


def test_no_rate_releases_everything_at_once():
    spread = RerenderSpread(tiles_per_s=0.0)
    spread.add(_tiles(50), now=0.0)
    assert spread.next_due_in(0.0) == 0.0 and len(spread.take(0.0)) == 50


class _Link:
    def __init__(self):
        self.tiles: list[tuple] = []

    def publish_tile(self, tile, payload):
        self.tiles.append(tile)

    def publish_ack(self, robot_id, payload):
        pass

    def publish_stats(self, payload):
        pass

    def publish_meta(self, payload):
        pass


class _OneRerender:
    """A loop closer stand-in: its one re-render (a RenderBatch of `tiles`) is installed at
    the writer's first pass."""

    def __init__(self, tiles):
        size = TileStore().geometry.tile_size
        self._batch = RenderBatch(tiles={t: np.full((size, size), 1.5, np.float32)
                                         for t in tiles},
                                  drawn=np.zeros(0, np.int64))
        self.installed = threading.Event()

    def install_due(self, store):
        if self.installed.is_set():
            return 0
        self.installed.set()
        return install(store, self._batch)

    def offer(self, reg):
        pass

    def close(self, store, shutdown=None):
        pass


def test_the_writer_publishes_a_re_render_over_several_passes_then_all_of_it():
    tiles = _tiles(30) + _tiles(6, level=1)
    store = TileStore()
    link = _Link()
    writer = MapWriter(store, RegisterConfig(), queue.Queue(), RegistrationLedger(),
                       CenterCounters(), link, TileCache(), tile_max_rate_hz=20.0,
                       stats_period_s=10.0, out_dir=None, save_period_s=0.0)
    writer.loops = _OneRerender(tiles)
    writer.rerender_spread = RerenderSpread(tiles_per_s=20.0, burst=4, most_s=60.0)
    passes: list[list] = []
    publish = writer._publish_tiles
    writer._publish_tiles = lambda due: (passes.append(list(due)) if due else None,
                                         publish(due))
    stop = threading.Event()
    thread = threading.Thread(target=writer.run, args=(stop,))
    thread.start()
    try:
        deadline = time.monotonic() + 30
        while len(set(link.tiles)) < len(tiles) and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        stop.set()
        thread.join(30)
    assert writer.clean_exit
    assert set(link.tiles) == set(tiles)  # every re-rendered tile went out
    assert len(passes[0]) <= 4 and passes[0] == sorted(_tiles(4, level=1))  # coarse first
    assert len([p for p in passes if p]) >= 3  # spread over several passes


def test_the_writer_flushes_waiting_re_rendered_tiles_at_shutdown():
    tiles = _tiles(40)
    store = TileStore()
    link = _Link()
    writer = MapWriter(store, RegisterConfig(), queue.Queue(), RegistrationLedger(),
                       CenterCounters(), link, TileCache(), tile_max_rate_hz=20.0,
                       stats_period_s=10.0, out_dir=None, save_period_s=0.0)
    writer.loops = _OneRerender(tiles)
    writer.rerender_spread = RerenderSpread(tiles_per_s=0.01, burst=1, most_s=0.0)
    stop = threading.Event()
    thread = threading.Thread(target=writer.run, args=(stop,))
    thread.start()
    try:
        assert writer.loops.installed.wait(30)
    finally:
        stop.set()
        thread.join(30)
    assert writer.clean_exit and set(link.tiles) == set(tiles)
