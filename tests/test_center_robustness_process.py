"""Issue 18 against a live `mrmap center` process over real Zenoh on loopback (multicast off,
own port): registrations the codec accepts but no robot produces (a pose of 1e300 m, one at
(1e6, 1e6) m, sent_at = 1e308, a 1 MiB type tag) are refused and counted, the center stays
up, every Stats it publishes decodes, its log lines stay short, and the stream goes on."""

import signal
import threading

import msgpack
import numpy as np
import zenoh

from mrmap.center.config import CenterConfig, RobotEntry
from mrmap.deploy.distributed import ChildProcesses, center_argv, free_port, member_conf, wait_for
from mrmap.protocol import keys
from mrmap.protocol.codec import decode, encode
from mrmap.protocol.errors import DecodeError
from mrmap.protocol.messages import Ack, Registration, Scan, Stats

FLEET = "default"


def _registration(seq, pose=(0.5, 0.5, 0.0), sent_at=0.0):
    n = 181
    scan = Scan(0.0, -1.5, 3.0 / (n - 1), 0.1, 30.0, np.full(n, 2.0, dtype=np.float32))
    return Registration("r0", "bootA", seq, 0.1 * seq, pose, (0.0, 0.0, 0.0), scan,
                        sent_at=sent_at)


class _Watcher:
    def __init__(self, session):
        self.lock = threading.Lock()
        self.stats: Stats | None = None
        self.undecodable = 0
        self.acked = -1
        self.center_up = False

        def on_stats(sample):
            try:
                stats = decode(sample.payload.to_bytes(), expected_type=Stats)
            except DecodeError:
                with self.lock:
                    self.undecodable += 1
                return
            with self.lock:
                self.stats = stats

        def on_ack(sample):
            ack = decode(sample.payload.to_bytes(), expected_type=Ack)
            if ack.durable:
                with self.lock:
                    self.acked = max(self.acked, ack.seq)

        def on_alive(sample):
            self.center_up = sample.kind == zenoh.SampleKind.PUT

        self.subs = [session.declare_subscriber(keys.center_stats_key(FLEET), on_stats),
                     session.declare_subscriber(keys.ack_key(FLEET, "r0"), on_ack),
                     session.liveliness().declare_subscriber(keys.alive_center_key(FLEET),
                                                             on_alive, history=True)]

    def counts(self):
        with self.lock:
            s = self.stats
            return (dict(s.registered), dict(s.rejected)) if s else ({}, {})


def test_a_live_center_survives_absurd_registrations_and_keeps_the_stream_moving(tmp_path):
    port = free_port()
    cfg = CenterConfig(robots=(RobotEntry("r0", (0.0, 0.0, 0.0)),),
                       out_dir=tmp_path / "center", save_period_s=0.0, stats_period_s=0.1)
    toml = tmp_path / "center.toml"
    toml.write_text(cfg.to_toml())
    children = ChildProcesses(tmp_path / "logs")
    children.start("center", center_argv(toml, port))
    try:
        with zenoh.open(zenoh.Config.from_json5(member_conf(port))) as session:
            watcher = _Watcher(session)
            wait_for(lambda: watcher.center_up, 60, "the center", children)
            # the center's token can reach us before its registration subscriber does: a put
            # with no matching subscriber yet is dropped, so wait for the match
            pub = session.declare_publisher(keys.register_key(FLEET, "r0"))
            wait_for(lambda: pub.matching_status.matching, 60, "the center's subscriber",
                     children)
            tagged = msgpack.unpackb(encode(_registration(0)), raw=False)
            tagged["t"] = "x" * (1 << 20)
            pub.put(msgpack.packb(tagged))  # refused by the codec: no seq consumed
            pub.put(encode(_registration(0)))
            pub.put(encode(_registration(1, pose=(1e300, 0.0, 0.0))))
            pub.put(encode(_registration(2, pose=(1e6, 1e6, 0.0))))
            for seq in range(3, 8):
                pub.put(encode(_registration(seq, sent_at=1e308)))
            pub.put(encode(_registration(8, pose=(0.6, 0.5, 0.1))))
            # a cold center compiles its loop-closure search in a child process
            # (center.loop_closure_warm), not beside its writer; the wait is a bound for a
            # loaded machine, not a latency check
            wait_for(lambda: watcher.acked == 8, 120, "the ack past the refused ones", children)
            wait_for(lambda: sum(watcher.counts()[1].values()) == 8, 20, "the refusals")
            registered, rejected = watcher.counts()
            assert registered == {"r0": 2}
            assert rejected == {"decode": 1, "implausible_pose": 2, "implausible_clock": 5}
            assert watcher.undecodable == 0
            assert children.procs["center"].poll() is None
        children.signal("center", signal.SIGTERM)
        assert children.procs["center"].wait(30) == 0
    finally:
        children.stop_all()
    log = (tmp_path / "logs" / "center.log").read_text(errors="replace")
    assert "refused registration [decode]" in log
    assert max(len(line) for line in log.splitlines()) < 500
