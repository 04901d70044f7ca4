"""The viewer's side of the fleet: Zenoh subscriptions feeding a ViewState.

Rule: a viewer makes the fleet send only what its page shows, since every sample sent it
costs the center's or an agent's Zenoh threads and the viewer's receiving ones CPU the
agents wait for on a busy machine. So the finest tiles come on the center's observer key
(`view/tiles/0`, center.observer_tiles: one TileBatch a period of every tile changed in it,
at most 5 a second, only while an observer subscribes; a coarse level on the agents'
`map/tile`, already at most 5 a second),
and each robot's pose is its latest registration's (`--poses registrations`, the default:
the agents send every registration to the center anyway; `stream`: its 40 Hz pose stream).
Every stream waits in a Zenoh ring channel (newest samples kept, no Python on Zenoh's
threads, never a back-pressure on the center, whose tile publishers drop under congestion),
drained on the viewer's own thread: `drain_tiles` installs each batch's tiles, and decodes a
tile of the agents' keys at most every TILE_MIN_INTERVAL_S (a newer sample waits undecoded
meanwhile); `drain_poses` and
`drain_scans` decode only each robot's newest. The current map comes from one query of the
level's tiles, repeated when the center's token comes back. A robot's latest scan is its
latest registration's too, so a viewer asks the agents for nothing (it declares no
`alive/viewer/<id>` token: the agents' optional scan stream, robot_agent.scan_stream.
ScanStream, stays off). Stats, the map meta and liveliness wait in ring channels as well
(`drain_small`): no Python runs on Zenoh's threads at all.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid

import zenoh

from mrmap.protocol import keys
from mrmap.protocol.codec import decode, decode_for_key
from mrmap.protocol.errors import DecodeError, KeyExprError
from mrmap.protocol.messages import MapMeta, PoseStamped, Registration, Stats, Tile, TileBatch

from .state import ViewState

log = logging.getLogger("mrmap.viewer")

TILE_CHANNEL_SAMPLES = 4096  # ~16 KB each: <= 64 MB, drained every DRAIN_PERIOD_S
# TileBatch samples (5 a second, ~0.3 MB each at 12 robots): 20 s of them undrained
TILE_BATCH_CHANNEL_SAMPLES = 100
# a tile is decoded at most this often [s]: the center sends a busy finest tile up to 20
# times a second, and each decode + occupancy conversion is ~0.1 ms of the viewer's CPU;
# a busy tile's newest version waits up to this long (was 0.25 s: the tile -> page p99's
# biggest part on a machine that keeps up, bench.viewer's stages)
TILE_MIN_INTERVAL_S = 0.15
POSE_CHANNEL_SAMPLES = 2048  # ~100 B each; 12 robots at 40 Hz fill it in ~4 s undrained
# registrations (~2.3 KB each, a few a second a robot): newest per robot decoded per drain
REGISTRATION_CHANNEL_SAMPLES = 512
QUERY_TIMEOUT_S = 5.0
SMALL_CHANNEL_SAMPLES = 64  # center stats (2 a second), map meta (rare)
TOKEN_CHANNEL_SAMPLES = 4096  # liveliness changes, kept in order


# where the viewer takes each robot's pose from (`mrmap view --poses`): its registrations (a
# few a second, which the center gets anyway and the viewer takes for the scans already) or
# its pose stream (40 Hz a robot, sent to the viewer only because it subscribes)
POSES_STREAM = "stream"
POSES_FROM_REGISTRATIONS = "registrations"
POSE_SOURCES = (POSES_STREAM, POSES_FROM_REGISTRATIONS)


def level_tiles_key(fleet: str, level: int) -> str:
    return keys.tile_wildcard_key(fleet, level)


def streamed_tiles_key(fleet: str, level: int, agents_tiles: bool = False) -> str:
    """Where the viewer takes the shown level's changes: the finest tiles on the center's
    observer key (view/tiles/0: a batch of the changed tiles at most 5 times a second,
    center.observer_tiles), a coarse level (or with agents_tiles, any) on the agents' keys
    (map/tile: every version the agents get; a coarse one at most 5 a second)."""
    return keys.view_tiles_key(fleet, 0) if level == 0 and not agents_tiles \
        else keys.tile_wildcard_key(fleet, level)


class FleetSubscriptions:
    """Declares everything on `session`; `drain_tiles` from one thread; `close` at the end."""

    def __init__(self, session: zenoh.Session, fleet: str, state: ViewState,
                 viewer_id: str | None = None, pose_stream: bool = False,
                 agents_tiles: bool = False):
        self._session = session
        self._fleet = fleet
        self._state = state
        self._requery = threading.Event()
        self.viewer_id = viewer_id or f"v{uuid.uuid4().hex[:12]}"
        # agents_tiles: the finest tiles at the agents' rate (what a viewer cost before the
        # observer keys; bench.viewer's with-agent-tiles runs)
        tiles_key = streamed_tiles_key(fleet, state.level, agents_tiles)
        # on view/tiles: TileBatch samples, each tile once a period (no decode interval)
        self._batched = tiles_key == keys.view_tiles_key(fleet, 0)
        self._tiles = session.declare_subscriber(
            tiles_key, zenoh.handlers.RingChannel(TILE_BATCH_CHANNEL_SAMPLES if self._batched
                                                  else TILE_CHANNEL_SAMPLES))
        # key -> (newest sample not decoded yet, when it was taken [s, Unix])
        self._pending: dict[str, tuple[zenoh.Sample, float]] = {}
        self._decoded_at: dict[str, float] = {}  # key -> monotonic [s] of its last decode
        # pose_stream False: each robot's pose is its latest registration's (no pose
        # subscriber: the agents then send their poses to no one)
        self._poses = session.declare_subscriber(
            keys.robots_wildcard_key(fleet, keys.KeyKind.POSE),
            zenoh.handlers.RingChannel(POSE_CHANNEL_SAMPLES)) if pose_stream else None
        self._registrations = session.declare_subscriber(
            keys.robots_wildcard_key(fleet, keys.KeyKind.REGISTER),
            zenoh.handlers.RingChannel(REGISTRATION_CHANNEL_SAMPLES))
        # stats, meta and liveliness wait in channels too (drain_small): a Python callback
        # takes the GIL on Zenoh's receiving thread, and a viewer thread holding it under
        # SCHED_IDLE (idle_policy) would stall that thread and back up the link to the center
        self._stats = session.declare_subscriber(
            keys.center_stats_key(fleet), zenoh.handlers.RingChannel(SMALL_CHANNEL_SAMPLES))
        self._meta = session.declare_subscriber(
            keys.map_meta_key(fleet), zenoh.handlers.RingChannel(SMALL_CHANNEL_SAMPLES))
        self._tokens = session.liveliness().declare_subscriber(
            keys.alive_wildcard_key(fleet), zenoh.handlers.RingChannel(TOKEN_CHANNEL_SAMPLES),
            history=True)
        self._subs = [self._stats, self._meta, self._tokens]
        self.query_map()
        self.drain_small()

    # -- tiles ----------------------------------------------------------------------------
    def query_map(self) -> int:
        """The meta and the current tiles of the shown level (blocking, bounded by
        QUERY_TIMEOUT_S); returns the tiles installed."""
        n = 0
        for selector in (keys.map_meta_key(self._fleet),
                         level_tiles_key(self._fleet, self._state.level)):
            for reply in self._session.get(selector, timeout=QUERY_TIMEOUT_S):
                if reply.ok is not None:
                    n += self._take(str(reply.ok.key_expr), reply.ok.payload.to_bytes())
        return n

    def drain_tiles(self, max_samples: int = 100_000, now: float | None = None) -> int:
        """Install the waiting batches' tiles (view/tiles), or on the agents' keys the newest
        waiting sample of each tile whose last decode is at least TILE_MIN_INTERVAL_S old (of
        at most max_samples taken; now: monotonic [s]); returns how many were installed. On
        the agents' keys a tile's older samples are dropped undecoded and its newest waits
        for its turn: the center sends them a busy tile up to 5 times a second."""
        if self._requery.is_set():
            self._requery.clear()
            self.query_map()
        taken_at = time.time()
        installed = 0
        for _ in range(max_samples):
            sample = self._tiles.try_recv()
            if sample is None:
                break
            key = str(sample.key_expr)
            if self._batched:  # a period's tiles, each once: all due
                installed += self._take_batch(key, sample.payload.to_bytes(), taken_at)
                continue
            # arrival order: the last one wins
            self._pending[key] = (sample, taken_at)
            self._state.tile_samples_taken += 1
        now = time.monotonic() if now is None else now
        due = [key for key in self._pending
               if now - self._decoded_at.get(key, -TILE_MIN_INTERVAL_S) >= TILE_MIN_INTERVAL_S]
        for key in due:
            self._decoded_at[key] = now
            sample, taken = self._pending.pop(key)
            installed += self._take(key, sample.payload.to_bytes(), taken)
        return installed

    def tiles_waiting(self) -> int:
        """Tiles with a newer sample waiting for their turn (TILE_MIN_INTERVAL_S)."""
        return len(self._pending)

    def _take(self, key: str, payload: bytes, taken_at: float = 0.0) -> int:
        try:
            parsed, msg = decode_for_key(key, payload)
        except DecodeError as e:
            log.warning("refused %s: %s", key, e)
            return 0
        if isinstance(msg, MapMeta):
            self._state.set_meta(msg)
            return 0
        if not isinstance(msg, Tile) or msg.level != self._state.level:
            return 0
        return int(self._state.put_tile(msg.tx, msg.ty, msg.version, msg.data, taken_at))

    def _take_batch(self, key: str, payload: bytes, taken_at: float) -> int:
        """Install a TileBatch's tiles of the shown level; returns how many were installed."""
        try:
            _, batch = decode_for_key(key, payload)
        except DecodeError as e:
            log.warning("refused %s: %s", key, e)
            return 0
        if not isinstance(batch, TileBatch) or batch.level != self._state.level:
            return 0
        self._state.tile_samples_taken += len(batch.tiles)
        return sum(int(self._state.put_tile(t.tx, t.ty, t.version, t.data, taken_at))
                   for t in batch.tiles)

    # -- poses (the viewer's thread) -------------------------------------------------------
    def drain_poses(self, max_samples: int = 100_000) -> int:
        """Store each robot's newest waiting pose (of at most max_samples taken); returns how
        many were stored. The page and Foxglove show poses at 10 Hz and the trail keeps a
        point per 5 cm, so the 40 Hz in between are dropped undecoded."""
        if self._poses is None:
            return 0
        stored = 0
        for sample in _newest_per_key(self._poses, max_samples):
            taken = self._decoded(sample, PoseStamped)
            if taken is not None:
                self._state.put_pose(taken.robot_id, taken.stamp, taken.pose)
                stored += 1
        return stored

    def drain_scans(self, max_samples: int = 100_000) -> int:
        """Store each robot's newest waiting registration's scan at its pose (of at most
        max_samples taken); returns how many were stored. The page and Foxglove draw one
        scan a robot, so the older ones are dropped undecoded."""
        stored = 0
        for sample in _newest_per_key(self._registrations, max_samples):
            taken = self._decoded(sample, Registration)
            if taken is not None:
                if self._poses is None:
                    self._state.put_pose(taken.robot_id, taken.stamp, taken.pose)
                self._state.put_scan(taken.robot_id, taken.pose, taken.scan)
                stored += 1
        return stored

    def _decoded(self, sample: zenoh.Sample, message_type):
        """The sample's message if it decodes as message_type for its key, else None."""
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        try:
            _, msg = decode_for_key(key, payload)
        except DecodeError:
            return None
        if not isinstance(msg, message_type):
            return None
        return msg

    # -- small streams (the viewer's thread) -------------------------------------------------
    def drain_small(self, max_samples: int = 10_000) -> int:
        """Take the waiting liveliness changes (in order), the newest map meta and the
        newest center stats (of at most max_samples each); returns how many were taken."""
        taken = 0
        for _ in range(max_samples):
            sample = self._tokens.try_recv()
            if sample is None:
                break
            self._on_token(sample)
            taken += 1
        for channel, on_sample in ((self._meta, self._on_meta), (self._stats, self._on_stats)):
            newest = _newest_per_key(channel, max_samples)
            for sample in newest:
                on_sample(sample)
            taken += len(newest)
        return taken


    def _on_stats(self, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        try:
            stats = decode(payload, expected_type=Stats)
        except DecodeError:
            return
        self._state.set_stats(stats)

    def _on_meta(self, sample: zenoh.Sample) -> None:
        self._take(str(sample.key_expr), sample.payload.to_bytes())

    def _on_token(self, sample: zenoh.Sample) -> None:
        try:
            parsed = keys.parse_key(str(sample.key_expr))
        except KeyExprError:
            return
        up = sample.kind == zenoh.SampleKind.PUT
        if parsed.kind is keys.KeyKind.ALIVE_CENTER:
            self._state.set_center_alive(up)
            if up:
                self._requery.set()  # tiles changed while it was away were not sent
        elif parsed.kind is keys.KeyKind.ALIVE_ROBOT:
            self._state.set_alive(parsed.fields["robot_id"], up)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._registrations.undeclare()
        if self._poses is not None:
            self._poses.undeclare()
        self._tiles.undeclare()


def _newest_per_key(channel, max_samples: int) -> list:
    """The newest of the samples waiting in a Zenoh channel for each key (of at most
    max_samples taken, in the order their keys first came)."""
    newest: dict[str, zenoh.Sample] = {}
    for _ in range(max_samples):
        sample = channel.try_recv()
        if sample is None:
            break
        newest[str(sample.key_expr)] = sample
    return list(newest.values())
