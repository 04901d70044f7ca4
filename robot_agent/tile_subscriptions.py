"""The agent's subscriptions to map tiles: every tile until the robot first looks, then one
subscriber per tile in its view (`follow`), kept LINGER_S after the tile leaves it.

Why: every tile to every agent was ~870 tiles/s each with 12 robots, more than half of an
agent's CPU (docs/decisions/0003-tiles-by-view.md). A per-tile key expression is the key
space's own (`map/tile/<level>/<tx>/<ty>`), so Zenoh routes only the tiles a robot looks at.

A tile that comes into view missed the samples published while it was out of it: its
current state is asked for (`get` on its key, answered by the center's map queryable) and
comes through `on_reply` like the initial query's tiles: the reply waits in the query's own
channel until the next drain takes it (`try_recv`). Why not a callback: zenoh-python runs
a Python callback of a `get` on a thread it starts for that query, and a thread per query
cost the matching thread more than the query itself (its start waits for the new thread).
Each subscriber's channel keeps its newest sample only (the replica installs the newest
version of a tile, never an older one). The replica drains them through `try_recv`, as
one channel, each tile at most every INSTALL_PERIOD_S, a share of the channels per drain
(POLL_ROUNDS).

The every-tile subscription goes at the first look, at once: what its channel holds then is
kept and served first, and the view's own subscriptions (declared before it goes, on the
same link) carry every later sample of a tile in view. Why not "once its channel is
drained": the replica takes a few tiles per scan, a channel fed by the whole fleet faster
than that never drains, and the agent then installed every tile the fleet changed and fell
up to a second behind its sensor (docs/results.md, 2026-12-20 session 8, issue 15).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable

import zenoh

from mrmap.protocol import keys

log = logging.getLogger("mrmap.agent")

TileId = tuple[int, int, int]  # (level, tx, ty)

# a tile out of view keeps its subscriber this long [s]: the view follows the last scan's
# endpoints, which flicker through doorways; re-declaring costs a declaration at every peer
# and a query
LINGER_S = 5.0
PER_TILE_SAMPLES = 1  # a tile's channel: its newest sample only
QUERY_CHANNEL_SIZE = 2  # a tile query's replies: one from the center (and room for an error)
# a subscribed tile is taken from its channel at most this often [s] (Zenoh drops the older
# samples meanwhile, with no Python work): the robot writes its own registrations into its
# replica at once, so a center tile only brings other robots' scans, and those may come
# half a second late; the center publishes a finest tile up to 5 times a second (its
# budget, center.coalesce, set by this period and the observers' batch). Measured with 12
# robots: 0.25 s -> 0.5 s halved the installs (110-220 -> 60-120 a second per agent), agents
# 9.1 -> 8.4 % of a core, the map as good (0.0147 m)
INSTALL_PERIOD_S = 0.5
QUERY_TIMEOUT_S = 2.0
# a query's channel is given up this long [s] after its timeout if no reply came (the center
# answers a tile's key once; the timeout's own end is Zenoh's)
QUERY_GIVE_UP_S = QUERY_TIMEOUT_S + 1.0
# a robot turning into a new hall brought ~20 new tiles into view at once: each one a
# subscriber and a query (~0.3 ms of the matching thread each, measured quiet), and the same
# robots dropped a scan at the same instants run after run
QUERIES_PER_FOLLOW = 6
# a start-up view (robot_agent.replica.look_around: a disc of ~120 tiles, a first scan's
# view 50-117) leaves the rest at once LINGER_S after the first scan: undeclared a few per
# `follow`, so no one scan pays for all of them (each an undeclaration at every peer)
UNDECLARES_PER_FOLLOW = 8

# with an install period, a drain looks into this share (1 / POLL_ROUNDS) of the tile
# channels, the next drain into the next share: each channel is looked into every
# POLL_ROUNDS-th scan (10 Hz at 40 Hz), against a tile taken at most every INSTALL_PERIOD_S.
# Why: looking into every channel of a view (100-250 tiles) at every scan was a tenth of an
# agent's frame with 12 robots, for a few samples
POLL_ROUNDS = 4


class TileSubscriptions:
    def __init__(self, session: zenoh.Session, fleet: str, all_capacity: int,
                 on_reply: Callable[[str, bytes], None] | None = None,
                 install_period_s: float = INSTALL_PERIOD_S):
        """all_capacity: samples the every-tile channel holds before the oldest go.
        on_reply(key, payload): a queried tile (called from try_recv); settable later,
        before the first `follow` (the replica is built after the map query).
        install_period_s: see INSTALL_PERIOD_S (0: every sample at once)."""
        self._session = session
        self._install_period_s = float(install_period_s)
        self._fleet = fleet
        self.on_reply = on_reply
        self._all = session.declare_subscriber(keys.tile_wildcard_key(fleet),
                                               zenoh.handlers.RingChannel(all_capacity))
        self._all_capacity = int(all_capacity)
        self._all_left: deque = deque()  # its channel's samples when it went, served first
        self._subs: dict[TileId, zenoh.Subscriber] = {}
        self._order: list[TileId] = []  # _subs' keys, for try_recv's round
        self._cursor = 0
        self._left_to_poll: int | None = None  # channels this drain still looks into
        self._due_at: dict[TileId, float] = {}  # a tile's channel is taken from again then
        self._round_at = 0.0  # the monotonic time of the current drain
        self._left_at: dict[TileId, float] = {}  # out of view since [s, monotonic]
        self._view: frozenset = frozenset()
        self._center_back = threading.Event()  # set by on_center_token (a Zenoh thread)
        self._ask_again: list[TileId] = []
        self._queries: list[tuple[object, float]] = []  # (reply channel, give up at [s])
        self.declared = 0
        self.undeclared = 0
        self.queried = 0

    # -- the replica's channel ------------------------------------------------------------
    def try_recv(self):
        """The next waiting sample of any tile subscription that is due, or None when none
        waits (then the next call starts a new drain)."""
        if self._all_left:
            return self._all_left.popleft()
        if self._all is not None:
            sample = self._all.try_recv()
            if sample is not None:
                return sample
        order = self._order
        n = len(order)
        if self._left_to_poll is None:  # a new drain: the next share of the channels
            self._round_at = time.monotonic()
            if self._queries:
                self._take_replies(self._round_at)
            self._left_to_poll = n if self._install_period_s <= 0 else -(-n // POLL_ROUNDS)
        now, due_at = self._round_at, self._due_at
        while self._left_to_poll > 0 and n:
            if self._cursor >= n:
                self._cursor = 0
            tile = order[self._cursor]
            self._cursor += 1
            self._left_to_poll -= 1
            if due_at.get(tile, 0.0) > now:
                continue
            sample = self._subs[tile].try_recv()
            if sample is not None:
                if self._install_period_s > 0:
                    due_at[tile] = now + self._install_period_s
                return sample
        self._left_to_poll = None
        return None

    # -- the view -------------------------------------------------------------------------
    def follow(self, view: frozenset, now: float | None = None) -> None:
        """Subscribe to every tile of `view` (asking for the current state of each new one,
        unless the every-tile subscription has covered it so far) and drop the tiles out of
        it for LINGER_S. At most QUERIES_PER_FOLLOW tiles are asked for per call (new ones
        first, then those to ask again); the rest wait for the next calls."""
        if self._center_back.is_set():
            self._center_back.clear()
            self._ask_again = list(self._subs)
        if view == self._view and not self._ask_again:
            # the same view, wholly subscribed: only the linger of the tiles that left it
            # runs on (they are exactly _left_at's); why: most looks see the same view, and
            # walking its 100-250 tiles at each of them found nothing to do
            if self._left_at:
                self._expire(time.monotonic() if now is None else now)
            return
        now = time.monotonic() if now is None else now
        covered = self._all is not None
        missing = [t for t in view if t not in self._subs]
        for tile in missing if covered else missing[:QUERIES_PER_FOLLOW]:
            self._subscribe(tile, query=not covered)
        budget = QUERIES_PER_FOLLOW - (0 if covered else min(len(missing), QUERIES_PER_FOLLOW))
        while budget > 0 and self._ask_again:
            tile = self._ask_again.pop()
            if tile in self._subs:
                self._query(tile)
                budget -= 1
        for tile in view:
            self._left_at.pop(tile, None)
        expired = 0
        for tile in self._subs.keys() - view:
            left = self._left_at.setdefault(tile, now)
            if now - left >= LINGER_S and expired < UNDECLARES_PER_FOLLOW:
                self._unsubscribe(tile)
                expired += 1
        # a view not yet fully subscribed is taken up again at the next call
        self._view = view if covered or len(missing) <= QUERIES_PER_FOLLOW else frozenset()
        if view and self._all is not None:
            self._retire_every_tile()

    def _expire(self, now: float) -> None:
        """Undeclare up to UNDECLARES_PER_FOLLOW of the tiles out of view for LINGER_S [s]
        by `now` [s, monotonic], those that left first first."""
        due = [tile for tile, left in self._left_at.items() if now - left >= LINGER_S]
        for tile in due[:UNDECLARES_PER_FOLLOW]:
            self._unsubscribe(tile)

    def _retire_every_tile(self) -> None:
        """Undeclare the every-tile subscriber, keeping what its channel holds now (at most
        its capacity: a sample arriving meanwhile for a tile in view reaches that tile's own
        subscriber too, declared before)."""
        for _ in range(self._all_capacity):
            sample = self._all.try_recv()
            if sample is None:
                break
            self._all_left.append(sample)
        self._all.undeclare()
        self._all = None

    def on_center_token(self, sample) -> None:
        """Zenoh thread: the center's liveliness token. When it (re)appears, every subscribed
        tile is asked for again (a few per `follow`): tiles that came into view while the
        center was unreachable got no answer, and tiles changed meanwhile were not sent."""
        if sample.kind == zenoh.SampleKind.PUT:
            self._center_back.set()

    def _subscribe(self, tile: TileId, query: bool) -> None:
        key = keys.tile_key(self._fleet, *tile)
        sub = self._session.declare_subscriber(key,
                                               zenoh.handlers.RingChannel(PER_TILE_SAMPLES))
        self._subs[tile] = sub
        self._order.append(tile)
        self.declared += 1
        if query:
            self._query(tile)

    def _query(self, tile: TileId) -> None:
        self.queried += 1
        replies = self._session.get(keys.tile_key(self._fleet, *tile),
                                    zenoh.handlers.FifoChannel(QUERY_CHANNEL_SIZE),
                                    timeout=QUERY_TIMEOUT_S)
        self._queries.append((replies, time.monotonic() + QUERY_GIVE_UP_S))

    def _take_replies(self, now: float) -> None:
        """Hand each answered query's tile to on_reply; keep the unanswered ones until
        their give-up time (now [s, monotonic])."""
        waiting = []
        for replies, give_up_at in self._queries:
            try:
                reply = replies.try_recv()
            except zenoh.ZError:  # empty and closed: the query ended without a reply
                continue
            if reply is not None:
                self._reply(reply)
            elif now < give_up_at:
                waiting.append((replies, give_up_at))
        self._queries = waiting

    def _unsubscribe(self, tile: TileId) -> None:
        sub = self._subs.pop(tile)
        self._left_at.pop(tile, None)
        self._due_at.pop(tile, None)
        i = self._order.index(tile)
        del self._order[i]
        if i < self._cursor:  # the round goes on where it was
            self._cursor -= 1
        sub.undeclare()
        self.undeclared += 1

    def _reply(self, reply) -> None:
        """A queried tile into the replica."""
        sample = reply.ok
        if sample is not None and self.on_reply is not None:
            self.on_reply(str(sample.key_expr), sample.payload.to_bytes())

    @property
    def tiles(self) -> int:
        """Tiles subscribed one by one now."""
        return len(self._subs)

    def counts(self) -> dict:
        return {"tiles": self.tiles, "declared": self.declared,
                "undeclared": self.undeclared, "queried": self.queried,
                "every_tile": self._all is not None}

    def close(self) -> None:
        for tile in list(self._subs):
            self._unsubscribe(tile)
        if self._all is not None:
            self._all.undeclare()
            self._all = None
