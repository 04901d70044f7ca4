"""The center as a real process over real Zenoh on loopback (multicast off, own port): bad
input on register keys is refused and counted, the map stays untouched, the center keeps
serving; SIGTERM shuts it down cleanly with the map saved."""

import signal
import threading

import msgpack
import numpy as np
import pytest
import zenoh

from mrmap.center.config import CenterConfig, RobotEntry
from mrmap.deploy.distributed import (
    ChildProcesses,
    center_argv,
    free_port,
    member_conf,
    wait_for,
)
from mrmap.protocol import keys
from mrmap.protocol.codec import decode, encode
from mrmap.protocol.messages import Registration, Scan, Stats

pytestmark = pytest.mark.integration  # real processes / Zenoh sessions (pyproject markers)

FLEET = "default"


def _registration(robot="r0", seq=0, boot="bootA"):
    n = 181
    scan = Scan(0.0, -1.5, 3.0 / (n - 1), 0.1, 30.0, np.full(n, 2.0, dtype=np.float32))
    return Registration(robot, boot, seq, float(seq), (0.5, 0.5, 0.0), (0.0, 0.0, 0.0), scan)


class _Watcher:
    def __init__(self, session):
        self.lock = threading.Lock()
        self.stats: Stats | None = None
        self.tiles = 0
        self.center_up = False

        def on_stats(sample):
            with self.lock:
                self.stats = decode(sample.payload.to_bytes(), expected_type=Stats)

        def on_tile(_sample):
            with self.lock:
                self.tiles += 1

        def on_alive(sample):
            self.center_up = sample.kind == zenoh.SampleKind.PUT

        self.subs = [session.declare_subscriber(keys.center_stats_key(FLEET), on_stats),
                     session.declare_subscriber(keys.tile_wildcard_key(FLEET), on_tile),
                     session.liveliness().declare_subscriber(keys.alive_center_key(FLEET),
                                                             on_alive, history=True)]

    def rejected(self) -> dict:
        with self.lock:
            return dict(self.stats.rejected) if self.stats else {}

    def registered(self) -> dict:
        with self.lock:
            return dict(self.stats.registered) if self.stats else {}


def _map_tiles(session) -> int:
    replies = session.get(keys.map_query_key(FLEET), timeout=5)
    return sum(1 for r in replies if r.ok is not None and "/map/tile/" in str(r.ok.key_expr))


@pytest.fixture
def center(tmp_path):
    port = free_port()
    cfg = CenterConfig(robots=(RobotEntry("r0", (0.0, 0.0, 0.0)),
                               RobotEntry("r1", (1.0, 0.0, 0.0))),
                       out_dir=tmp_path / "center", save_period_s=0.0, stats_period_s=0.1)
    toml = tmp_path / "center.toml"
    toml.write_text(cfg.to_toml())
    children = ChildProcesses(tmp_path / "logs")
    children.start("center", center_argv(toml, port))
    try:
        with zenoh.open(zenoh.Config.from_json5(member_conf(port))) as session:
            watcher = _Watcher(session)
            wait_for(lambda: watcher.center_up, 60, "the center", children)
            yield session, watcher, children, tmp_path
    finally:
        children.stop_all()


def test_bad_registrations_are_refused_counted_and_never_reach_the_map(center):
    session, watcher, children, tmp_path = center
    reg_key = keys.register_key(FLEET, "r0")
    nan_reg = msgpack.unpackb(encode(_registration()), raw=False)
    nan_reg["pose"] = [float("nan"), 0.0, 0.0]
    bad = [
        (reg_key, b"\xc1\xff not msgpack"),
        (reg_key, b""),
        (reg_key, encode(_registration(robot="r1"))),  # wrong robot for the key
        (reg_key, msgpack.packb(nan_reg)),  # NaN pose
        (reg_key, encode(_registration(seq=7))),  # far ahead of the expected seq 0
        (keys.register_key(FLEET, "r9"), encode(_registration(robot="r9"))),  # not in roster
        (reg_key, encode(Stats(0.0, 0))),  # a valid message of the wrong type
    ]
    for key, payload in bad:
        session.put(key, payload)
    wait_for(lambda: sum(watcher.rejected().values()) >= len(bad), 20, "refusals counted")
    rejected = watcher.rejected()
    assert rejected.get("decode", 0) == 4
    assert rejected.get("robot_mismatch") == 1
    assert rejected.get("unknown_robot") == 1
    assert rejected.get("seq_gap") == 1
    assert watcher.registered() == {}
    assert _map_tiles(session) == 0 and watcher.tiles == 0
    assert children.procs["center"].poll() is None

    # still serving: a valid registration goes in, a replay of it does not go in twice
    good = encode(_registration(seq=0))
    session.put(reg_key, good)
    session.put(reg_key, good)
    wait_for(lambda: watcher.registered().get("r0") == 1 and _map_tiles(session) > 0, 20,
             "the valid registration")
    wait_for(lambda: watcher.rejected().get("duplicate") == 1, 20, "the replay refused")
    assert watcher.registered() == {"r0": 1}

    # one tile asked for by its key (an agent's tile coming into view): that tile only
    everything = [r.ok for r in session.get(keys.map_query_key(FLEET), timeout=5)
                  if r.ok is not None and "/map/tile/" in str(r.ok.key_expr)]
    one = everything[len(everything) // 2]
    replies = [r.ok for r in session.get(str(one.key_expr), timeout=5) if r.ok is not None]
    assert [str(r.key_expr) for r in replies] == [str(one.key_expr)]
    assert replies[0].payload.to_bytes() == one.payload.to_bytes()
    assert [r.ok for r in session.get(keys.tile_key(FLEET, 0, 999, 999), timeout=5)
            if r.ok is not None] == []


def test_sigterm_saves_the_final_map(center):
    session, watcher, children, tmp_path = center
    session.put(keys.register_key(FLEET, "r1"), encode(_registration(robot="r1")))
    wait_for(lambda: watcher.registered().get("r1") == 1, 20, "the registration")
    children.signal("center", signal.SIGTERM)
    assert children.procs["center"].wait(30) == 0
    out = tmp_path / "center"
    assert {"map.pgm", "map.yaml", "map.png", "tiles.msgpack"} <= {p.name for p in out.iterdir()}
