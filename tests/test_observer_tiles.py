"""The center's observer tiles (center/observer_tiles.py): the finest tiles again on
`view/tile`, each at most every interval, its newest version always sent, nothing while no
observer subscribes; over real Zenoh sessions, what a viewer's subscription receives."""

import pytest
from zenoh_pair import peer_sessions, until

from mrmap.center.observer_tiles import ObserverTiles, zenoh_observer_tiles
from mrmap.protocol import keys


class _Sent:
    def __init__(self):
        self.puts: list[tuple[tuple[int, int, int], bytes]] = []
        self.observed = True
        self.payloads: dict[tuple[int, int, int], bytes] = {}

    def observer(self, interval_s: float = 0.2) -> ObserverTiles:
        return ObserverTiles(lambda tile, payload: self.puts.append((tile, payload)),
                             self.payloads.get, lambda: self.observed, interval_s)


def test_each_finest_tile_goes_out_at_most_every_interval_its_newest_last():
    sent = _Sent()
    observer = sent.observer(0.2)
    sent.payloads[(0, 1, 2)] = b"v1"
    sent.payloads[(1, 0, 1)] = b"coarse"
    assert observer.after_agents([(0, 1, 2), (1, 0, 1)], now=10.0) == 1
    assert sent.puts == [((0, 1, 2), b"v1")]  # coarse tiles: the agents' keys are enough
    sent.payloads[(0, 1, 2)] = b"v2"
    assert observer.after_agents([(0, 1, 2)], now=10.05) == 0  # within its interval: waits
    sent.payloads[(0, 1, 2)] = b"v3"
    assert observer.after_agents([(0, 1, 2)], now=10.1) == 0
    assert observer.after_agents([], now=10.2) == 1  # due: the newest version, once
    assert sent.puts[-1] == ((0, 1, 2), b"v3") and len(sent.puts) == 2
    assert observer.after_agents([], now=11.0) == 0 and observer.published == 2


def test_nothing_is_marked_or_sent_while_no_observer_subscribes():
    sent = _Sent()
    observer = sent.observer()
    sent.observed = False
    sent.payloads[(0, 0, 0)] = b"x"
    assert observer.after_agents([(0, 0, 0)], now=1.0) == 0
    sent.observed = True
    assert observer.after_agents([], now=2.0) == 0  # not kept from before: the query has it
    assert sent.puts == []


@pytest.mark.integration  # Zenoh sessions
def test_a_viewer_subscription_gets_the_observer_tiles_and_ends_them():
    center, viewer = peer_sessions()
    payloads = {(0, 3, -4): b"tile-bytes"}
    observer = zenoh_observer_tiles(center, "default", payloads.get)
    got = []
    try:
        assert not observer.observed()
        assert observer.after_agents([(0, 3, -4)], now=1.0) == 0  # no subscriber yet
        sub = viewer.declare_subscriber(keys.view_tile_wildcard_key("default", 0),
                                        lambda s: got.append((str(s.key_expr),
                                                              s.payload.to_bytes())))
        assert until(observer.observed)
        assert observer.after_agents([(0, 3, -4)], now=2.0) == 1
        assert until(lambda: len(got) == 1)
        assert got == [(keys.view_tile_key("default", 0, 3, -4), b"tile-bytes")]
        sub.undeclare()
        assert until(lambda: not observer.observed())
        assert observer.after_agents([(0, 3, -4)], now=99.0) == 0
        assert observer.published == 1
    finally:
        viewer.close()
        center.close()
