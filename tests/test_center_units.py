"""The center's pieces without Zenoh: ledger (exactly-once, in order), tile coalescing,
intake refusals, the TOML roster, map files and the tile snapshot."""

import math
import queue

import msgpack
import numpy as np
import pytest

from mrmap.center.coalesce import TileCoalescer
from mrmap.center.config import (
    CenterConfig,
    RobotEntry,
    center_config_from_dict,
    load_center_config,
)
from mrmap.center.errors import CenterError
from mrmap.center.intake import RegistrationIntake
from mrmap.center.ledger import RegistrationLedger, Verdict
from mrmap.center.mapfiles import load_snapshot, save_map_files, save_snapshot
from mrmap.center.stats import CenterCounters
from mrmap.mapping.grid import TileStore
from mrmap.protocol.codec import decode, encode
from mrmap.protocol.mapserver import load_map
from mrmap.protocol.messages import Registration, Scan


def _scan(n=31, r=2.0):
    return Scan(0.0, -1.0, 2.0 / (n - 1), 0.1, 30.0, np.full(n, r, dtype=np.float32))


def _reg(robot="r0", boot="b1", seq=0, pose=(0.0, 0.0, 0.0)):
    return Registration(robot, boot, seq, float(seq), pose, (0.0, 0.0, 0.0), _scan())


def test_ledger_accepts_in_order_once_and_acks_contiguous():
    led = RegistrationLedger()
    assert led.admit("r0", "b1", 0) is Verdict.ACCEPT
    assert led.admit("r0", "b1", 0) is Verdict.DUPLICATE
    assert led.admit("r0", "b1", 2) is Verdict.GAP
    assert led.admit("r0", "b1", 1) is Verdict.ACCEPT
    assert led.admit("r0", "b2", 0) is Verdict.ACCEPT  # a new boot starts at 0
    assert led.pop_acks() == []  # nothing applied yet: nothing to acknowledge
    led.applied("r0", "b1", 0)
    led.applied("r0", "b1", 1)
    assert led.pop_acks() == [("r0", "b1", 1)]
    assert led.pop_acks() == []
    assert led.admit("r0", "b1", 1) is Verdict.DUPLICATE  # a replay is re-acked
    assert led.pop_acks() == [("r0", "b1", 1)]


def test_coalescer_rate_limits_each_tile_and_keeps_the_latest():
    c = TileCoalescer(0.05, burst=1)
    c.mark([(0, 1, 1), (0, 2, 2)])
    assert c.take_due(10.0) == [(0, 1, 1), (0, 2, 2)]
    c.mark([(0, 1, 1)])
    assert c.take_due(10.01) == []  # sent 10 ms ago
    assert math.isclose(c.next_due_in(10.01), 0.04)
    assert c.take_due(10.05) == [(0, 1, 1)]
    assert c.next_due_in(10.05) is None


def test_coalescer_lets_a_burst_through_then_holds_to_the_rate():
    c = TileCoalescer(0.25, burst=3)  # times below are exact binary fractions
    tile = (0, 1, 1)
    sent = []
    for k in range(8):  # a change every 1/16 s (4x the rate) for half a second
        now = k / 16
        c.mark([tile])
        sent += [now] * len(c.take_due(now))
    assert sent == [0.0, 0.0625, 0.125, 0.25]  # the burst of 3 at once, then the rate
    assert c.pending == 1  # the latest change waits ...
    assert c.next_due_in(0.4375) == 0.0625
    assert c.take_due(0.5) == [tile]  # ... for its turn, one interval after the last
    c.mark([tile])  # sustained: one per interval
    assert c.take_due(0.74) == []
    assert c.take_due(0.75) == [tile]


def test_coalescer_holds_coarse_tiles_to_their_own_rate():
    c = TileCoalescer(0.0625, burst=1, coarse_interval_s=0.25)
    fine, coarse = (0, 4, 4), (2, 1, 1)
    sent = {fine: [], coarse: []}
    for k in range(8):  # both change every 1/16 s for half a second
        now = k / 16
        c.mark([fine, coarse])
        for t in c.take_due(now):
            sent[t].append(now)
    assert sent[fine] == [k / 16 for k in range(8)]  # at its rate: every change
    assert sent[coarse] == [0.0, 0.25]  # four times slower
    assert c.pending == 1


def _intake(known=("r0",)):
    counters = CenterCounters()
    inbox = queue.Queue()
    return RegistrationIntake(frozenset(known), RegistrationLedger(), inbox, counters, 10), \
        inbox, counters


@pytest.mark.parametrize("key_robot,payload,reason", [
    ("r0", b"\x00garbage", "decode"),
    ("r0", b"", "decode"),
    ("r0", encode(_reg(robot="r1")), "robot_mismatch"),
    ("r9", encode(_reg(robot="r9")), "unknown_robot"),
    ("r0", encode(_reg(seq=5)), "seq_gap"),
    (None, encode(_reg()), "bad_key"),
])
def test_intake_refuses_and_counts(key_robot, payload, reason):
    intake, inbox, counters = _intake()
    intake.on_register(key_robot, payload)
    assert inbox.empty()
    assert counters.snapshot()[1] == {reason: 1}


def test_intake_queues_valid_in_order_and_caps_the_queue():
    intake, inbox, counters = _intake()
    for seq in range(12):
        intake.on_register("r0", encode(_reg(seq=seq)))
    assert inbox.qsize() == 10
    assert counters.snapshot()[1] == {"queue_full": 2}
    assert [inbox.get().registration.seq for _ in range(10)] == list(range(10))


def test_center_config_round_trips_through_toml(tmp_path):
    cfg = CenterConfig(robots=(RobotEntry("r0", (1.0, 2.0, 0.5)), RobotEntry("r1", (0, 0, 0))),
                       fleet="f1", out_dir=tmp_path / "o", tile_max_rate_hz=50.0,
                       coarse_tile_max_rate_hz=2.5)
    path = tmp_path / "c.toml"
    path.write_text(cfg.to_toml())
    assert load_center_config(path) == cfg


@pytest.mark.parametrize("raw,field", [
    ({"robots": [{"id": "r0", "initial_pose": [0, 0]}]}, r"robots\[0\]"),
    ({"robots": [{"id": "r0"}, {"id": "r0"}]}, "duplicate"),
    ({"bogus": 1}, "bogus: unknown key"),
    ({"grid": {"resolution": 0.05, "nope": 1}}, "grid.nope: unknown key"),
    ({"save_period_s": "ten"}, "save_period_s: input should be a valid number"),
    ({"stats_period_s": -1}, "stats_period_s: input should be greater than 0"),
    ({"tile_max_rate_hz": -5.0}, "tile_max_rate_hz"),
    ({"queue_capacity": 1.5}, "queue_capacity"),
    ({"grid": {"levels": 0}}, "grid.levels"),
    ({"register": {"max_range_clear": "far"}}, "register.max_range_clear"),
    ({"fleet": "a/b"}, "fleet id"),
    ({"robots": [{"id": "r 0"}]}, r"robots\[0\]: id"),
    ({"robots": [{"id": "r0", "pose": [0, 0, 0]}]}, r"robots\[0\]: unknown keys \['pose'\]"),
    ({"robots": [{"id": "r0", "initial_pose": [0, "x", 0]}]}, r"robots\[0\]: initial_pose.1"),
])
def test_center_config_errors_name_the_field(raw, field):
    with pytest.raises(CenterError, match=field):
        center_config_from_dict(raw, "x.toml")


def test_snapshot_and_map_files_round_trip(tmp_path):
    from mrmap.mapping.register import register_scan

    store = TileStore()
    for k in range(8):  # enough observations for free cells to pass map_saver's threshold
        register_scan(store, (0.01 * k, 0.0, 0.0), _scan(r=2.5))
    save_snapshot(store, tmp_path / "tiles.msgpack")
    back = load_snapshot(tmp_path / "tiles.msgpack")
    assert back.all_tiles() == store.all_tiles()
    for t in store.all_tiles():
        a, va = store.tile(*t)
        b, vb = back.tile(*t)
        assert va == vb and np.array_equal(a, b)
    paths = save_map_files(store, tmp_path)
    assert sorted(p.name for p in paths) == ["map.pgm", "map.png", "map.yaml"]
    m = load_map(tmp_path / "map.yaml")
    assert (m.trinary == 100).any() and (m.trinary == 0).any()


def test_snapshot_unreadable_names_the_file(tmp_path):
    bad = tmp_path / "tiles.msgpack"
    bad.write_bytes(b"\x01\x02")
    with pytest.raises(CenterError, match="tiles.msgpack"):
        load_snapshot(bad)


class _RecordingLink:
    def __init__(self):
        self.tiles, self.acks, self.stats, self.meta = [], [], [], []
        self.tile_payloads = []
        self.notices = []  # applied notices (Ack durable=False), each before its tiles
        self.order = []  # ("tile" | "notice" | "ack") as published

    def publish_tile(self, tile, payload):
        self.tiles.append(tile)
        self.tile_payloads.append(payload)
        self.order.append("tile")

    def publish_ack(self, robot_id, payload):
        from mrmap.protocol.codec import decode

        ack = decode(payload)
        (self.acks if ack.durable else self.notices).append(ack)
        self.order.append("ack" if ack.durable else "notice")

    def publish_stats(self, payload):
        self.stats.append(payload)

    def publish_meta(self, payload):
        self.meta.append(payload)


def test_writer_applies_in_order_acks_publishes_tiles_and_saves_periodically(tmp_path):
    import threading
    import time

    from mrmap.center.writer import MapWriter, TileCache
    from mrmap.mapping.config import RegisterConfig

    intake, inbox, counters = _intake()
    ledger = intake._ledger
    link, cache = _RecordingLink(), TileCache()
    store = TileStore()
    writer = MapWriter(store, RegisterConfig(), inbox, ledger, counters, link, cache,
                       tile_max_rate_hz=20.0, stats_period_s=0.05, out_dir=tmp_path,
                       save_period_s=0.05)
    stop = threading.Event()
    thread = threading.Thread(target=writer.run, args=(stop,))
    thread.start()
    try:
        for seq in range(5):
            intake.on_register("r0", encode(_reg(seq=seq, pose=(0.05 * seq, 0.0, 0.0))))
        deadline = time.monotonic() + 30
        while not (tmp_path / "tiles.msgpack").exists() or not link.acks or \
                link.acks[-1].seq != 4:
            assert time.monotonic() < deadline, "no ack of seq 4 / no periodic save"
            time.sleep(0.01)
    finally:
        stop.set()
        thread.join(30)
    assert [a.seq for a in link.acks] == sorted(a.seq for a in link.acks)  # contiguous acks
    assert writer.applied == 5 and counters.snapshot()[0] == {"r0": 5}
    assert set(link.tiles) == set(store.all_tiles())  # every changed tile went out
    # its tile puts counted by level (center_stats.json's tiles_published)
    assert writer.tiles_published == [sum(t[0] == 0 for t in link.tiles),
                                      sum(t[0] >= 1 for t in link.tiles)]
    assert min(writer.tiles_published) > 0  # the scans reached every level
    assert {t for t, _ in cache.items()} == set(store.all_tiles())  # and is answerable
    assert load_snapshot(tmp_path / "tiles.msgpack").all_tiles() == store.all_tiles()
    # each tile version is compressed once: the bytes put are the bytes the cache answers with
    last = dict(zip(link.tiles, link.tile_payloads, strict=True))
    for tile_id, payload in cache.items():
        assert payload is last[tile_id]
        body = msgpack.unpackb(payload)
        assert (body["v"], body["data"]["codec"]) == (2, "lz4")
        tile = decode(payload)
        data, version = store.tile(*tile_id)
        assert (tile.level, tile.tx, tile.ty) == tile_id and tile.data.dtype == np.float32
        assert tile.version <= version  # a rate-held newer version may not be out yet
        if tile.version == version:
            assert np.array_equal(tile.data, data)


class _OrderedWal:
    """A write-ahead log stand-in whose fsync lasts until a tile has gone out (or 10 s); the
    link waits for a sync to be under way before it records a tile (or 10 s), so a writer that
    syncs only after its tiles records "tile, no sync under way"."""

    def __init__(self):
        import threading

        self.sync_started = threading.Event()
        self.tile_out = threading.Event()
        self.syncing = False
        self.events: list[str] = []
        self._unsynced = 0

    def append(self, reg):
        self._unsynced += 1
        return encode(reg)

    def sync(self):
        if not self._unsynced:
            return
        self.syncing = True
        self.sync_started.set()
        self.tile_out.wait(10.0)
        self.syncing = False
        self.events.append("synced")
        self._unsynced = 0


def test_writer_publishes_tiles_during_the_wal_sync_and_acks_only_after_it():
    import threading

    from mrmap.center.writer import MapWriter, TileCache
    from mrmap.mapping.config import RegisterConfig

    intake, inbox, counters = _intake()
    wal = _OrderedWal()

    class Link(_RecordingLink):
        def publish_tile(self, tile, payload):
            super().publish_tile(tile, payload)
            wal.sync_started.wait(10.0)
            wal.events.append("tile during sync" if wal.syncing else "tile, no sync under way")
            wal.tile_out.set()

        def publish_ack(self, robot_id, payload):
            super().publish_ack(robot_id, payload)
            wal.events.append(self.order[-1])

    link = Link()
    writer = MapWriter(TileStore(), RegisterConfig(), inbox, intake._ledger, counters, link,
                       TileCache(), tile_max_rate_hz=0.0, stats_period_s=10.0, out_dir=None,
                       save_period_s=0.0, wal=wal)
    intake.on_register("r0", encode(_reg(seq=0)))
    stop = threading.Event()
    stop.set()  # drain what is queued, then stop
    writer.run(stop)
    assert link.tiles and [a.seq for a in link.acks] == [0]
    # the applied notice went out before the tiles, with the map version they hold
    assert [a.seq for a in link.notices] == [0] and link.order[0] == "notice"
    assert link.notices[0].map_version == writer.store.map_version >= 1
    tiles = [e for e in wal.events if e.startswith("tile")]
    assert tiles[0] == "tile during sync"  # the fsync overlapped the tiles (the first one
    # ends it: later tiles may go out after it)
    assert wal.events.index("ack") > wal.events.index("synced")  # the ack waited for it
