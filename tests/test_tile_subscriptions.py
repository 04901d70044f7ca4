"""The agent's tile subscriptions over real Zenoh sessions on loopback (own port, multicast
off): every tile until the robot first looks, then only the tiles of its view; a tile that
comes into view is asked for; a tile out of view is dropped after the linger."""

import threading
import time

import numpy as np
import pytest
import zenoh

from mrmap.deploy.distributed import free_port, member_conf, wait_for
from mrmap.protocol import keys
from mrmap.protocol.codec import decode, encode
from mrmap.protocol.endpoints import zenoh_config_json
from mrmap.protocol.messages import Tile
from mrmap.robot_agent.tile_subscriptions import LINGER_S, TileSubscriptions

pytestmark = pytest.mark.integration  # real processes / Zenoh sessions (pyproject markers)

FLEET = "tsubs"
A, B = (0, 0, 0), (0, 9, 9)


class _Center:
    """A stand-in center: publishes tiles and answers tile queries from what it sent."""

    def __init__(self, session):
        self.session = session
        self.current: dict[str, bytes] = {}
        self.pubs = {t: session.declare_publisher(keys.tile_key(FLEET, *t)) for t in (A, B)}
        self.queryable = session.declare_queryable(keys.tile_wildcard_key(FLEET), self._answer)

    def _answer(self, query):
        for key, payload in list(self.current.items()):
            if zenoh.KeyExpr(key).intersects(query.key_expr):
                query.reply(key, payload)

    def publish(self, tile, version):
        payload = encode(Tile(*tile, version, np.full((64, 64), version, np.float32)))
        self.current[keys.tile_key(FLEET, *tile)] = payload
        self.pubs[tile].put(payload)

    def matching(self, tile) -> bool:
        return self.pubs[tile].matching_status.matching


class _Replies(list):
    """The versions of the queried tiles, as TileSubscriptions' on_reply hands them over
    (from a drain: `try_recv` takes the answered queries)."""

    def __init__(self):
        super().__init__()
        self._lock = threading.Lock()
        self.threads = set()  # who handed them over

    def on_reply(self, key, payload) -> None:
        with self._lock:
            self.append(decode(payload, expected_type=Tile).version)
            self.threads.add(threading.get_ident())


def _until(predicate) -> None:
    wait_for(predicate, 10.0, "the tile subscriptions' expected state")


def _drain(subs) -> dict:
    got = {}
    while (sample := subs.try_recv()) is not None:
        tile = decode(sample.payload.to_bytes(), expected_type=Tile)
        got[(tile.level, tile.tx, tile.ty)] = tile.version
    return got


@pytest.fixture
def sessions():
    port = free_port()
    center_conf = zenoh_config_json("peer", listen=[f"tcp/127.0.0.1:{port}"])
    with zenoh.open(zenoh.Config.from_json5(center_conf)) as center, \
            zenoh.open(zenoh.Config.from_json5(member_conf(port))) as agent:
        yield _Center(center), agent


def test_subscriptions_follow_the_view_and_ask_for_a_tile_coming_into_it(sessions):
    center, session = sessions
    replies = _Replies()
    subs = TileSubscriptions(session, FLEET, 64, on_reply=replies.on_reply,
                             install_period_s=0.0)
    _until(lambda: center.matching(A) and center.matching(B))
    center.publish(A, 1)
    center.publish(B, 1)
    got = {}
    _until(lambda: got.update(_drain(subs)) or got == {A: 1, B: 1})

    t0 = time.monotonic()
    subs.follow(frozenset({A}), now=t0)  # the every-tile subscription covered A: no query
    assert subs.counts()["queried"] == 0
    _drain(subs)  # drained, the every-tile subscriber goes
    assert subs.counts()["every_tile"] is False
    _until(lambda: not center.matching(B))  # nobody wants B now
    center.publish(A, 2)
    center.publish(B, 2)
    got = {}
    _until(lambda: got.update(_drain(subs)) or got.get(A) == 2)
    assert B not in got

    subs.follow(frozenset({A, B}), now=t0 + 1.0)  # B comes into view: its state is asked for
    threads = threading.active_count()
    _until(lambda: _drain(subs) is not None and replies == [2])
    # handed over by the drain, on the caller's thread: no thread started for the query
    assert replies.threads == {threading.get_ident()}
    assert threading.active_count() <= threads
    _until(lambda: center.matching(B))
    center.publish(B, 3)
    _until(lambda: _drain(subs).get(B) == 3)

    subs.follow(frozenset({B}), now=t0 + 2.0)  # A leaves the view: kept for the linger ...
    assert subs.tiles == 2
    subs.follow(frozenset({B}), now=t0 + 2.0 + LINGER_S)  # ... then dropped
    assert subs.tiles == 1 and subs.counts()["undeclared"] == 1
    _until(lambda: not center.matching(A))
    subs.close()


def test_a_tile_is_taken_at_most_once_per_install_period(sessions):
    center, session = sessions
    subs = TileSubscriptions(session, FLEET, 64, install_period_s=3600.0)
    subs.follow(frozenset({A}))
    _drain(subs)
    _until(lambda: center.matching(A) and not center.matching(B))
    center.publish(A, 1)
    _until(lambda: _drain(subs) == {A: 1})
    witness = session.declare_subscriber(keys.tile_key(FLEET, *A),
                                         zenoh.handlers.FifoChannel(16))
    _until(lambda: center.pubs[A].matching_status.matching)
    for v in (2, 3, 4):
        center.publish(A, v)
    seen = []
    _until(lambda: seen.extend(_drain(witness).values()) or 4 in seen)
    assert _drain(subs) == {}  # all three have arrived, none may be taken yet
    subs._due_at.clear()  # the period is over: only the newest sample is left
    assert _drain(subs) == {A: 4}
    witness.undeclare()
    subs.close()


def test_a_view_of_many_new_tiles_is_subscribed_a_few_queries_at_a_time(sessions):
    from mrmap.robot_agent.tile_subscriptions import QUERIES_PER_FOLLOW

    center, session = sessions
    subs = TileSubscriptions(session, FLEET, 64, install_period_s=0.0)
    subs.follow(frozenset({A}))
    _drain(subs)  # the every-tile subscriber goes: new tiles are asked for from now on
    view = frozenset({A} | {(0, k, 1) for k in range(2 * QUERIES_PER_FOLLOW + 1)})
    calls = 0
    while subs.tiles < len(view):
        subs.follow(view)
        calls += 1
        assert subs.counts()["queried"] <= calls * QUERIES_PER_FOLLOW
    assert calls == 3 and subs.counts()["queried"] == len(view) - 1
    subs.follow(view)  # all subscribed: nothing more to do
    assert subs.counts()["declared"] == len(view)
    subs.close()


def test_every_subscribed_tile_is_asked_for_again_when_the_center_comes_back(sessions):
    from mrmap.robot_agent.tile_subscriptions import QUERIES_PER_FOLLOW

    center, session = sessions
    replies = _Replies()
    subs = TileSubscriptions(session, FLEET, 64, on_reply=replies.on_reply,
                             install_period_s=0.0)
    view = frozenset({(0, k, 2) for k in range(QUERIES_PER_FOLLOW + 3)})
    subs.follow(view)  # covered by the every-tile subscription: nothing asked for
    _drain(subs)
    assert subs.counts()["queried"] == 0
    for tile in view:  # published while "unreachable": nobody has them
        payload = encode(Tile(*tile, 7, np.full((64, 64), 7, np.float32)))
        center.current[keys.tile_key(FLEET, *tile)] = payload
    watch = session.liveliness().declare_subscriber(keys.alive_center_key(FLEET),
                                                    subs.on_center_token)
    token = center.session.liveliness().declare_token(keys.alive_center_key(FLEET))
    _until(lambda: subs._center_back.is_set())
    subs.follow(view)
    assert subs.counts()["queried"] == QUERIES_PER_FOLLOW  # a few per look ...
    subs.follow(view)
    assert subs.counts()["queried"] == len(view)  # ... until every one was asked again
    _until(lambda: _drain(subs) is not None and len(replies) == len(view))
    assert set(replies) == {7}
    token.undeclare()
    watch.undeclare()
    subs.close()


def test_the_every_tile_subscription_goes_at_the_first_look_keeping_what_it_held(sessions):
    """A channel the fleet feeds faster than the replica drains it never runs empty: the
    every-tile subscriber must go at the first look, not once drained, and hand over what it
    held (tiles out of view included: the replica keeps those for when they come into view)."""
    center, session = sessions
    subs = TileSubscriptions(session, FLEET, 64, install_period_s=0.0)
    _until(lambda: center.matching(A) and center.matching(B))
    witness = session.declare_subscriber(keys.tile_wildcard_key(FLEET),
                                         zenoh.handlers.FifoChannel(16))
    center.publish(A, 1)
    center.publish(B, 1)
    seen = {}
    _until(lambda: seen.update(_drain(witness)) or seen == {A: 1, B: 1})
    witness.undeclare()  # both samples are in the every-tile channel by now too
    subs.follow(frozenset({A}))  # nothing taken from the channel yet
    assert subs.counts()["every_tile"] is False
    assert _drain(subs) == {A: 1, B: 1}  # what it held, served after it went
    _until(lambda: not center.matching(B))
    center.publish(A, 2)  # a tile in view: its own subscriber carries it
    _until(lambda: _drain(subs).get(A) == 2)
    subs.close()


def test_a_paced_drain_looks_into_a_share_of_the_channels_and_the_next_into_the_next(
        sessions):
    """With an install period, each drain polls 1 / POLL_ROUNDS of the tile channels, round
    robin: every waiting tile is taken within POLL_ROUNDS drains, each exactly once."""
    from mrmap.robot_agent.tile_subscriptions import POLL_ROUNDS

    center, session = sessions
    tiles = [(0, k, 0) for k in range(2 * POLL_ROUNDS)]
    pubs = {t: center.session.declare_publisher(keys.tile_key(FLEET, *t)) for t in tiles}
    subs = TileSubscriptions(session, FLEET, 64, install_period_s=3600.0)
    subs.follow(frozenset(tiles))
    _drain(subs)  # the every-tile subscription goes
    _until(lambda: all(p.matching_status.matching for p in pubs.values()))
    witness = session.declare_subscriber(keys.tile_key(FLEET, *tiles[-1]),
                                         zenoh.handlers.FifoChannel(4))
    _until(lambda: pubs[tiles[-1]].matching_status.matching)
    for t, pub in pubs.items():
        pub.put(encode(Tile(*t, 1, np.zeros((64, 64), np.float32))))
    _until(lambda: witness.try_recv() is not None)  # the last one sent has arrived
    time.sleep(0.2)  # (the others, sent before it on the same link, too)
    per_drain = [_drain(subs) for _ in range(POLL_ROUNDS)]
    assert [len(d) for d in per_drain] == [2] * POLL_ROUNDS
    assert set().union(*per_drain) == set(tiles)
    assert _drain(subs) == {}  # each taken once (the period holds them now)
    witness.undeclare()
    for pub in pubs.values():
        pub.undeclare()
    subs.close()


def test_the_same_view_again_undeclares_the_lingering_tiles_a_few_per_look(sessions):
    from mrmap.robot_agent.tile_subscriptions import UNDECLARES_PER_FOLLOW

    _, session = sessions
    subs = TileSubscriptions(session, FLEET, 64, install_period_s=0.0)
    t0 = time.monotonic()
    first = frozenset((0, k, 0) for k in range(UNDECLARES_PER_FOLLOW + 4))
    subs.follow(first, now=t0)
    subs.follow(frozenset({B}), now=t0 + 1.0)  # every tile of the first view lingers
    subs.follow(frozenset({B}), now=t0 + 1.0 + 0.5 * LINGER_S)  # the same view: kept
    assert subs.tiles == len(first) + 1
    subs.follow(frozenset({B}), now=t0 + 1.0 + LINGER_S)
    assert subs.tiles == len(first) + 1 - UNDECLARES_PER_FOLLOW
    subs.follow(frozenset({B}), now=t0 + 1.0 + LINGER_S)
    assert subs.tiles == 1 and subs.counts()["undeclared"] == len(first)
    subs.close()


def test_a_query_the_center_does_not_answer_ends_quietly(sessions):
    """A tile the center does not hold: its query ends without a reply (its channel closes)
    and the drains go on, the query given up, nothing handed over."""
    center, session = sessions
    replies = _Replies()
    subs = TileSubscriptions(session, FLEET, 64, on_reply=replies.on_reply,
                             install_period_s=0.0)
    subs.follow(frozenset({A}))  # the every-tile subscription goes ...
    _drain(subs)
    subs.follow(frozenset({A, (0, 5, 5)}))  # ... so (0, 5, 5) is asked for: never held
    assert subs.counts()["queried"] == 1
    _until(lambda: _drain(subs) is not None and not subs._queries)
    assert replies == []
    subs.close()
