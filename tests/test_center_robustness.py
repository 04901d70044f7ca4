"""One registration must never take the center down (issue 18), without Zenoh: the
plausibility refusals, the writer refusing what RegisterScan cannot write and moving the
stream on, latency statistics under disagreeing clocks, bounded error texts, the WAL's
refused records, and a property test over everything the codec accepts."""

import logging
import math
import queue
import threading
import time

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mrmap.center.config import (
    CenterConfig,
    RobotEntry,
    center_config_from_dict,
    load_center_config,
)
from mrmap.center.errors import CenterError
from mrmap.center.intake import QueuedRegistration, RegistrationIntake
from mrmap.center.ledger import RegistrationLedger
from mrmap.center.plausibility import PlausibilityCheck, PlausibilityLimits
from mrmap.center.stats import CenterCounters
from mrmap.center.wal import CenterWal
from mrmap.center.writer import MapWriter, TileCache
from mrmap.mapping.config import RegisterConfig
from mrmap.mapping.grid import TileStore
from mrmap.protocol.codec import decode, encode
from mrmap.protocol.errors import DecodeError
from mrmap.protocol.messages import Ack, Registration, Scan, Stats
from mrmap.protocol.registration_records import RegistrationRecords, applied_path


def _scan(n=61, r=2.0):
    return Scan(0.0, -1.5, 3.0 / (n - 1), 0.1, 30.0, np.full(n, r, dtype=np.float32))


def _reg(seq=0, pose=(0.5, 0.5, 0.0), stamp=None, sent_at=0.0, boot="b1", scan=None,
         robot="r0"):
    return Registration(robot, boot, seq, float(seq) * 0.1 if stamp is None else stamp, pose,
                        (0.0, 0.0, 0.0), scan or _scan(), sent_at=sent_at)


class _Link:
    def __init__(self):
        self.tiles, self.acks, self.stats = [], [], []

    def publish_tile(self, tile, payload):
        self.tiles.append(tile)

    def publish_ack(self, robot_id, payload):
        ack = decode(payload, expected_type=Ack)
        if ack.durable:
            self.acks.append(ack)

    def publish_stats(self, payload):
        self.stats.append(decode(payload, expected_type=Stats))  # every one must decode

    def publish_meta(self, payload):
        pass


class _Center:
    """Intake + writer on one store, the writer run to drain the queue (no Zenoh)."""

    def __init__(self, store=None, limits=None, wal=None):
        self.counters = CenterCounters()
        self.inbox = queue.Queue()
        self.ledger = RegistrationLedger()
        self.intake = RegistrationIntake(frozenset({"r0", "r1"}), self.ledger, self.inbox,
                                         self.counters, 1000,
                                         plausibility=PlausibilityCheck(limits))
        self.store = store or TileStore()
        self.link = _Link()
        self.writer = MapWriter(self.store, RegisterConfig(), self.inbox, self.ledger,
                                self.counters, self.link, TileCache(), tile_max_rate_hz=0.0,
                                stats_period_s=0.0, out_dir=None, save_period_s=0.0, wal=wal)

    def send(self, reg, robot="r0"):
        self.intake.on_register(robot, encode(reg))

    def drain(self):
        stop = threading.Event()
        stop.set()
        self.writer.run(stop)  # drains the queue, publishes acks and stats, returns
        assert self.writer.clean_exit

    def rejected(self):
        return self.counters.snapshot()[1]


def _snapshot(store):
    return {t: (store.tile(*t)[0].tobytes(), store.tile(*t)[1]) for t in store.all_tiles()}


# -- plausibility -------------------------------------------------------------------------

@pytest.mark.parametrize("reg,reason", [
    (_reg(pose=(1e300, 0.0, 0.0)), "implausible_pose"),
    (_reg(pose=(1e6, 1e6, 0.0)), "implausible_pose"),
    (_reg(pose=(0.0, -10_001.0, 0.0)), "implausible_pose"),
    (_reg(sent_at=1e308), "implausible_clock"),
    (_reg(sent_at=time.time() + 3600), "implausible_clock"),
    (_reg(sent_at=1.0), "implausible_clock"),  # 1970: a robot whose clock was never set
    (_reg(scan=Scan(0.0, -1.0, 0.01, 0.1, 5000.0, np.full(10, 2.0, np.float32))),
     "implausible_scan"),
    (_reg(scan=Scan(0.0, -1.0, 0.01, 0.1, 30.0, np.full(10, 2e4, np.float32))),
     "implausible_scan"),
    (_reg(scan=Scan(0.0, 10.0, 0.01, 0.1, 30.0, np.full(10, 2.0, np.float32))),
     "implausible_scan"),
])
def test_implausible_registrations_are_refused_counted_and_never_reach_the_map(reg, reason):
    center = _Center()
    center.send(reg)
    center.send(_reg(seq=1))  # the stream moves on past the refused seq
    center.drain()
    assert center.rejected() == {reason: 1}
    assert center.counters.snapshot()[0] == {"r0": 1}
    assert center.link.acks[-1].seq == 1
    expected = TileStore()
    from mrmap.mapping.register import register_scans
    register_scans(expected, [_reg(seq=1).pose], [_reg().scan])
    assert _snapshot(center.store) == _snapshot(expected)


def test_plausible_edge_values_are_accepted():
    now = time.time()
    check = PlausibilityCheck()
    for k, reg in enumerate([_reg(pose=(9_999.0, -9_999.0, 0.0)), _reg(sent_at=now - 3600),
                             _reg(sent_at=now + 10)]):
        assert check.check(_reg(seq=k, pose=reg.pose, sent_at=reg.sent_at, boot=f"b{k}"),
                           now) is None


def test_motion_beyond_the_top_speed_is_refused_once_for_an_outlier_and_once_for_a_jump():
    check = PlausibilityCheck(PlausibilityLimits(max_speed_m_s=2.0, jump_slack_m=1.0))
    now = time.time()
    assert check.check(_reg(0, (0.0, 0.0, 0.0), stamp=0.0), now) is None
    assert check.check(_reg(1, (2.5, 0.0, 0.0), stamp=1.0), now) is None  # 2.5 <= 1 + 2
    outlier = check.check(_reg(2, (500.0, 0.0, 0.0), stamp=1.1), now)
    assert outlier[0] == "implausible_motion" and "moved 497.5 m" in outlier[1]
    assert check.check(_reg(3, (2.6, 0.0, 0.0), stamp=1.2), now) is None  # back on track
    assert check.check(_reg(4, (300.0, 0.0, 0.0), stamp=1.3), now)[0] == "implausible_motion"
    assert check.check(_reg(5, (300.1, 0.0, 0.0), stamp=1.4), now) is None  # carried there
    assert check.check(_reg(6, (300.2, 0.0, 0.0), stamp=1.5), now) is None
    # a new boot has no reference: it may start anywhere within the extent
    assert check.check(_reg(0, (0.0, 0.0, 0.0), stamp=0.0, boot="b2"), now) is None


def test_limits_come_from_the_center_toml_and_bad_ones_name_the_field(tmp_path):
    cfg = CenterConfig(robots=(RobotEntry("r0", (0.0, 0.0, 0.0)),),
                       limits=PlausibilityLimits(max_extent_m=500.0, max_speed_m_s=3.0))
    path = tmp_path / "c.toml"
    path.write_text(cfg.to_toml())
    assert load_center_config(path) == cfg
    with pytest.raises(CenterError, match="max_extent_m"):
        center_config_from_dict({"limits": {"max_extent_m": -1.0}}, "x.toml")
    with pytest.raises(CenterError, match="x.toml"):
        center_config_from_dict({"limits": {"nope": 1.0}}, "x.toml")


# -- the writer ---------------------------------------------------------------------------

def test_a_registration_registerscan_cannot_write_is_refused_and_the_writer_goes_on():
    store = TileStore()
    for grid in store.levels:
        grid.max_index_entries = 3000  # ~60 m of map: the one at 2 km cannot be indexed
    center = _Center(store)
    poses = [(0.5, 0.5, 0.0), (0.6, 0.5, 0.1), (2000.0, 0.0, 0.0), (0.7, 0.5, 0.2)]
    for seq, pose in enumerate(poses):
        center.send(_reg(seq=seq, pose=pose, stamp=1000.0 * seq))  # slow enough to be plausible
    center.drain()
    assert center.rejected() == {"register_error": 1}
    assert center.counters.snapshot()[0] == {"r0": 3}
    assert center.link.acks[-1].seq == 3  # acked past the refused one
    expected = TileStore()
    from mrmap.mapping.register import register_scans
    register_scans(expected, [poses[0], poses[1], poses[3]], [_scan()] * 3)
    assert _snapshot(center.store) == _snapshot(expected)
    # and the center keeps applying
    center.send(_reg(seq=4, pose=(0.8, 0.5, 0.0), stamp=4000.0))
    center.drain()
    assert center.counters.snapshot()[0] == {"r0": 4}


def test_stats_stay_decodable_and_exclude_latencies_of_disagreeing_clocks():
    center = _Center()
    now = time.time()
    # straight into the queue: the intake's clock check would refuse the absurd ones first
    sent = [1e308, 1e308, now + 0.05, -1e300, now - 0.010, now - 0.020, 1e308, 1e308, 1e308]
    for seq, sent_at in enumerate(sent):
        center.ledger.admit("r0", "b1", seq)
        center.inbox.put(QueuedRegistration(_reg(seq=seq, sent_at=sent_at), now))
    center.drain()
    stats = center.link.stats[-1]
    assert stats.registered == {"r0": 9}
    assert stats.latency_excluded == 6  # sent_at <= 0 means "not given": no latency
    assert 5.0 <= stats.latency_p50_ms <= stats.latency_p99_ms < 60_000.0
    assert all(math.isfinite(s.latency_p50_ms) for s in center.link.stats)


def test_a_dead_writer_is_an_error_of_run_center_not_a_clean_exit(monkeypatch):
    from mrmap.center import writer as writer_module
    from mrmap.center.server import run_center
    from mrmap.deploy.distributed import free_port
    from mrmap.protocol.endpoints import zenoh_config_json

    def broken(self):
        raise RuntimeError("injected writer fault")

    monkeypatch.setattr(writer_module.MapWriter, "_publish_meta", broken)
    conf = zenoh_config_json("peer", listen=[f"tcp/127.0.0.1:{free_port()}"])
    stop = threading.Event()
    timer = threading.Timer(60.0, stop.set)  # bound: a writer that did not die ends here
    timer.start()
    try:
        with pytest.raises(CenterError, match="writer thread died.*injected writer fault"):
            run_center(conf, CenterConfig(robots=(RobotEntry("r0", (0.0, 0.0, 0.0)),)),
                       stop)
    finally:
        timer.cancel()
    assert not stop.is_set()


def test_refused_registrations_are_logged_as_refused_and_never_replayed(tmp_path):
    wal = CenterWal(tmp_path, records=RegistrationRecords(applied_path(tmp_path)))
    wal.recover()
    center = _Center(wal=wal)
    center.send(_reg(seq=0))
    center.send(_reg(seq=1, pose=(1e9, 0.0, 0.0)))  # refused
    center.drain()
    wal.close()
    rec = CenterWal(tmp_path).recover()
    assert rec.streams == {("r0", "b1"): 1}  # the stream continues after the refused seq
    assert [r.seq for r in rec.tail] == [0]  # only the applied one is re-registered
    applied = applied_path(tmp_path).read_text().splitlines()
    assert len(applied) == 1


# -- bounded texts ------------------------------------------------------------------------

def test_refusal_texts_show_at_most_80_characters_of_a_value(caplog):
    center = _Center()
    tag = "x" * (1 << 20)
    body = msgpack.unpackb(encode(_reg()), raw=False)
    payloads = [msgpack.packb({**body, "t": tag}), msgpack.packb({**body, "v": tag}),
                msgpack.packb({**body, "scan": {**body["scan"], "ranges": {
                    "dtype": tag, "shape": [1], "data": b"\0" * 4}}}),
                msgpack.packb({**body, "scan": {**body["scan"], "ranges": {
                    "dtype": "<f4", "shape": list(range(1 << 16)), "data": b""}}})]
    with caplog.at_level(logging.WARNING, logger="mrmap.center"):
        for k, payload in enumerate(payloads):
            center.intake._log._last.clear()  # one line per payload, not one per second
            center.intake.on_register("r0", payload)
            with pytest.raises(DecodeError) as err:
                decode(payload, expected_type=Registration)
            assert len(str(err.value)) < 250, k
    assert center.rejected() == {"decode": 4}
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 4 and max(len(line) for line in lines) < 400


# -- the property -------------------------------------------------------------------------

_F32_MAX = float(np.finfo(np.float32).max)
_NOW0 = time.time()  # the strategy's clock: fixed, so that examples replay the same
_finite = st.floats(allow_nan=False, allow_infinity=False)
_coordinate = st.one_of(st.floats(-30.0, 30.0), _finite,
                        st.sampled_from([1e300, -1e6, 9_999.9, 2e4]))


@st.composite
def _codec_registrations(draw):
    """Registrations as they come off the wire: anything the codec accepts."""
    n = draw(st.integers(1, 48))
    inc = draw(st.floats(1e-6, 6.283185 / max(n - 1, 1)))
    range_min = draw(st.floats(0.0, 2.0))
    range_max = range_min + draw(st.one_of(st.floats(1e-3, 50.0), st.floats(1e-3, 1e30)))
    ranges = draw(st.lists(st.one_of(st.floats(0.0, 40.0, width=32),
                                     st.floats(0.0, _F32_MAX, width=32)), min_size=n, max_size=n))
    scan = Scan(draw(_finite), draw(st.floats(-12.5, 12.5)), inc, range_min, range_max,
                np.array(ranges, dtype=np.float32))
    sent_at = draw(st.one_of(st.just(0.0), st.floats(_NOW0 - 100.0, _NOW0 + 100.0), _finite))
    reg = Registration("r0", "b1", 0, draw(_finite),
                       (draw(_coordinate), draw(_coordinate), draw(_finite)),
                       (draw(_finite), draw(_finite), draw(_finite)), scan, sent_at=sent_at)
    try:
        return decode(encode(reg), expected_type=Registration)
    except DecodeError:
        return None


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(regs=st.lists(_codec_registrations(), min_size=1, max_size=4))
def test_any_registration_the_codec_accepts_applies_or_is_refused_and_the_center_lives(regs):
    store = TileStore()
    for grid in store.levels:
        grid.max_index_entries = 1 << 16  # the guard's logic, with cheap allocations
    center = _Center(store)
    center.send(_reg(seq=0))
    center.drain()
    seq = 1
    for reg in regs:
        if reg is None:
            continue
        reg = Registration(reg.robot_id, reg.boot_id, seq, reg.stamp, reg.pose, reg.odom,
                           reg.scan, reg.sent_at)
        before = _snapshot(center.store)
        registered = sum(center.counters.snapshot()[0].values())
        rejected = sum(center.rejected().values())
        center.send(reg)
        center.drain()
        now_registered = sum(center.counters.snapshot()[0].values())
        now_rejected = sum(center.rejected().values())
        assert (now_registered - registered, now_rejected - rejected) in ((1, 0), (0, 1))
        if now_rejected > rejected:
            assert _snapshot(center.store) == before  # a refusal leaves the map as it was
        assert center.link.acks[-1].seq == seq  # either way the stream moved on
        seq += 1
