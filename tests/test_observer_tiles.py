"""The center's observer tiles (center/observer_tiles.py): every finest tile changed in a
period, at its newest version, in one batch on `view/tiles/0`, nothing while no observer
subscribes; over real Zenoh sessions, what a viewer's subscription receives."""

import numpy as np
import pytest
from zenoh_pair import peer_sessions, until

from mrmap.center.observer_tiles import ObserverTiles, zenoh_observer_tiles
from mrmap.protocol import keys
from mrmap.protocol.codec import MAX_BATCH_TILES, decode_for_key, encode_tile, encode_tile_batch
from mrmap.protocol.messages import TileBatch


class _Sent:
    def __init__(self):
        self.batches: list[list[bytes]] = []
        self.observed = True
        self.payloads: dict[tuple[int, int, int], bytes] = {}

    def observer(self, interval_s: float = 0.2) -> ObserverTiles:
        return ObserverTiles(self.batches.append, self.payloads.get, lambda: self.observed,
                             interval_s)


def test_a_periods_changed_finest_tiles_go_out_as_one_batch_at_their_newest():
    sent = _Sent()
    observer = sent.observer(0.2)
    sent.payloads[(0, 1, 2)] = b"a1"
    sent.payloads[(1, 0, 1)] = b"coarse"
    # a change after a quiet period goes out at once; coarse tiles: the agents' keys do
    assert observer.after_agents([(0, 1, 2), (1, 0, 1)], now=10.0) == 1
    assert sent.batches == [[b"a1"]]
    sent.payloads[(0, 1, 2)] = b"a2"
    sent.payloads[(0, 5, 5)] = b"b1"
    assert observer.after_agents([(0, 1, 2), (0, 5, 5)], now=10.05) == 0  # within the period
    sent.payloads[(0, 1, 2)] = b"a3"
    assert observer.after_agents([(0, 1, 2)], now=10.1) == 0
    # due: every tile changed since, once each, at its newest version, in ONE put
    assert observer.after_agents([], now=10.2) == 2
    assert sent.batches[-1] == [b"a3", b"b1"] and len(sent.batches) == 2
    assert observer.after_agents([], now=11.0) == 0  # nothing changed: nothing sent
    assert observer.published == 3 and observer.batches == 2


def test_nothing_is_kept_or_sent_while_no_observer_subscribes():
    sent = _Sent()
    observer = sent.observer()
    sent.observed = False
    sent.payloads[(0, 0, 0)] = b"x"
    assert observer.after_agents([(0, 0, 0)], now=1.0) == 0
    sent.observed = True
    assert observer.after_agents([], now=2.0) == 0  # not kept from before: the query has it
    assert sent.batches == []


def test_a_tile_the_agents_were_never_sent_is_left_out():
    sent = _Sent()
    observer = sent.observer()
    sent.payloads[(0, 1, 1)] = b"known"
    assert observer.after_agents([(0, 1, 1), (0, 9, 9)], now=1.0) == 1
    assert sent.batches == [[b"known"]]


def test_a_period_of_more_tiles_than_a_batch_holds_goes_out_in_batches_a_viewer_decodes():
    sent = _Sent()
    observer = sent.observer()
    data = np.zeros((64, 64), np.float32)
    tiles = [(0, k % 200, k // 200) for k in range(MAX_BATCH_TILES + 1)]
    for _, tx, ty in tiles:
        sent.payloads[(0, tx, ty)] = encode_tile(0, tx, ty, 1, data, 1)
    assert observer.after_agents(tiles, now=1.0) == len(tiles)
    assert [len(b) for b in sent.batches] == [MAX_BATCH_TILES, 1] and observer.batches == 2
    key = keys.view_tiles_key("default", 0)
    got = []
    for payloads in sent.batches:  # what the center's publisher puts (zenoh_observer_tiles)
        _, batch = decode_for_key(key, encode_tile_batch(0, payloads), tile_size=64)
        got += [(0, t.tx, t.ty) for t in batch.tiles]
    assert got == tiles


@pytest.mark.integration  # Zenoh sessions
def test_a_viewer_subscription_gets_one_batch_of_the_tiles_and_ends_them():
    center, viewer = peer_sessions()
    data = np.zeros((64, 64), np.float32)
    payloads = {(0, 3, -4): encode_tile(0, 3, -4, 5, data, 9),
                (0, 2, 2): encode_tile(0, 2, 2, 1, data + 1.0, 9)}
    observer = zenoh_observer_tiles(center, "default", payloads.get)
    got = []
    try:
        assert not observer.observed()
        assert observer.after_agents([(0, 3, -4)], now=1.0) == 0  # no subscriber yet
        sub = viewer.declare_subscriber(keys.view_tiles_key("default", 0),
                                        lambda s: got.append((str(s.key_expr),
                                                              s.payload.to_bytes())))
        assert until(observer.observed)
        assert observer.after_agents([(0, 3, -4), (0, 2, 2)], now=2.0) == 2
        assert until(lambda: len(got) == 1)
        key, payload = got[0]
        _, batch = decode_for_key(key, payload, tile_size=64)
        assert isinstance(batch, TileBatch) and key == keys.view_tiles_key("default", 0)
        assert [(t.tx, t.ty, t.version) for t in batch.tiles] == [(3, -4, 5), (2, 2, 1)]
        np.testing.assert_array_equal(batch.tiles[1].data, data + 1.0)
        sub.undeclare()
        assert until(lambda: not observer.observed())
        assert observer.after_agents([(0, 3, -4)], now=99.0) == 0
        assert observer.batches == 1
    finally:
        viewer.close()
        center.close()
