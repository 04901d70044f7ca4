"""The center's per-stage instants (center/stage_clock.py) through a real writer thread, and
bench.latency_stages' join of them with an agent's timeline."""

import json
import queue
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from mrmap.center.intake import RegistrationIntake
from mrmap.center.ledger import RegistrationLedger
from mrmap.center.stage_clock import STAGES, StageClock
from mrmap.center.stats import CenterCounters
from mrmap.center.writer import MapWriter, TileCache
from mrmap.mapping.config import RegisterConfig
from mrmap.mapping.grid import TileStore
from mrmap.protocol.codec import encode
from mrmap.protocol.messages import Registration, Scan


class _Link:
    def __init__(self):
        self.acked_at: dict[int, float] = {}

    def publish_tile(self, tile, payload):
        pass

    def publish_ack(self, robot_id, payload):
        from mrmap.protocol.codec import decode

        ack = decode(payload)
        if ack.durable:
            self.acked_at.setdefault(ack.seq, time.time())

    def publish_stats(self, payload):
        pass

    def publish_meta(self, payload):
        pass


def _reg(seq, sent_at):
    scan = Scan(0.0, -1.0, 2.0 / 30, 0.1, 30.0, np.full(31, 2.0, dtype=np.float32))
    return Registration("r0", "b1", seq, float(seq), (0.05 * seq, 0.0, 0.0), (0.0, 0.0, 0.0),
                        scan, sent_at=sent_at)


def test_writer_records_each_registration_in_stage_order():
    inbox, counters = queue.Queue(), CenterCounters()
    intake = RegistrationIntake(frozenset({"r0"}), RegistrationLedger(), inbox, counters, 100)
    link = _Link()
    writer = MapWriter(TileStore(), RegisterConfig(), inbox, intake._ledger, counters, link,
                       TileCache(), tile_max_rate_hz=20.0, stats_period_s=1.0, out_dir=None,
                       save_period_s=0.0)
    writer.stage_clock = StageClock()
    stop = threading.Event()
    thread = threading.Thread(target=writer.run, args=(stop,))
    thread.start()
    try:
        for seq in range(6):
            intake.on_register("r0", encode(_reg(seq, time.time() - 0.01)))
            time.sleep(0.01)
        deadline = time.monotonic() + 30
        while 5 not in link.acked_at:
            assert time.monotonic() < deadline, "no ack of seq 5"
            time.sleep(0.01)
    finally:
        stop.set()
        thread.join(30)
    summary = writer.stage_clock.summary()
    records = summary["records"]
    assert [r[1] for r in records] == list(range(6))  # every registration, in order, once
    for _rid, seq, sent, received, taken, applied, tiles, synced, acked in records:
        assert sent < received <= taken <= applied <= tiles <= synced <= acked
        # the ack covering it (acks are cumulative) went out in its ack stage
        covered_at = min(at for s, at in link.acked_at.items() if s >= seq)
        assert synced <= covered_at <= acked
        assert received - sent >= 0.01  # its capture stamp is the agent's, 10 ms earlier
    assert set(summary["stages_ms"]) == set(STAGES)
    assert all(v["n"] == 6 and v["p50"] <= v["p99"] <= v["max"]
               for v in summary["stages_ms"].values())


def test_stage_clock_keeps_only_its_first_records():
    clock = StageClock(max_records=3)

    class _Item:
        def __init__(self, seq):
            self.registration = _reg(seq, 0.0)
            self.received_at = 1.0

    clock.record_batch([_Item(0), _Item(1)], 1.0, 1.1, 1.2, 1.3, 1.4)
    clock.record_batch([_Item(2), _Item(3)], 2.0, 2.1, 2.2, 2.3, 2.4)
    summary = clock.summary()
    assert [r[1] for r in summary["records"]] == [0, 1, 2]
    assert "to_center" not in summary["stages_ms"]  # no capture stamp (sent_at 0)
    assert summary["stages_ms"]["apply"]["max"] == 100.0


def test_latency_stages_joins_agent_and_center_by_seq(tmp_path: Path):
    from bench.latency_stages import STAGES as JOINED
    from bench.latency_stages import joined_stages, stage_summary

    (tmp_path / "center").mkdir()
    (tmp_path / "agents").mkdir()
    t = 1000.0
    center = {"records": [["r0", 0, t, t + 0.004, t + 0.005, t + 0.007, t + 0.009, t + 0.010,
                           t + 0.011],
                          ["r0", 1, t + 1, t + 1.002, t + 1.003, t + 1.004, t + 1.005,
                           t + 1.006, t + 1.007]]}
    (tmp_path / "center" / "center_stages.json").write_text(json.dumps(center))
    agent = {"robot_id": "r0", "registration_timeline": [[0, t, t + 0.001, t + 0.013],
                                                          [1, t + 1, t + 1.001, t + 1.008],
                                                          [2, t + 2, t + 2.001, t + 2.01]]}
    (tmp_path / "agents" / "agent_r0.json").write_text(json.dumps(agent))
    rows = joined_stages(tmp_path)
    assert [r["seq"] for r in rows] == [0, 1]  # seq 2 never reached the center's records
    first = rows[0]
    assert abs(first["total"] - 13.0) < 1e-6
    assert abs(sum(first[s] for s in JOINED) - first["total"]) < 1e-6
    assert abs(first["link_in"] - 3.0) < 1e-6 and abs(first["link_out"] - 2.0) < 1e-6
    assert rows[1]["t"] == 1.0
    summary = stage_summary(rows)
    assert summary["n"] == 2 and summary["total"]["p99"] == 13.0
    assert abs(summary["total_after_first"]["p99"] - 8.0) < 1e-6  # seq 1 alone
    assert summary["link_in"]["tail_mean"] == 3.0  # the tail is seq 0 alone


def test_a_planned_stop_counts_only_what_was_captured_before_it(tmp_path: Path):
    from bench.fleet_stop import STOP_FILE, latencies_before
    from bench.latency_stages import joined_stages, stage_summary

    (tmp_path / "center").mkdir()
    (tmp_path / "agents").mkdir()
    t = 1000.0
    records, timeline = [], []
    for seq in range(30):  # one registration every 0.1 s, 10 ms capture -> ack
        c = t + 0.1 * seq
        records.append(["r0", seq, c, c + 0.002, c + 0.003, c + 0.004, c + 0.005, c + 0.006,
                        c + 0.007])
        timeline.append([seq, c, c + 0.001, c + (0.5 if seq == 29 else 0.01)])
    (tmp_path / "center" / "center_stages.json").write_text(json.dumps({"records": records}))
    summary = {"robot_id": "r0", "registration_timeline": timeline}
    (tmp_path / "agents" / "agent_r0.json").write_text(json.dumps(summary))
    assert max(latencies_before([summary], None)) == pytest.approx(500.0)  # no stop: all
    stop_at = t + 2.85  # seq 29 (captured at 2.9 s, acked while the fleet closed) is after it
    (tmp_path / STOP_FILE).write_text(json.dumps({"stop_at": stop_at}))
    assert len(latencies_before([summary], stop_at)) == 29
    assert max(latencies_before([summary], stop_at)) == pytest.approx(10.0)
    rows = joined_stages(tmp_path)
    assert [r["seq"] for r in rows] == list(range(29))
    assert [r["where"] for r in rows[:15]] == ["start"] * 15 and rows[15]["where"] == "mid"
    assert {r["where"] for r in rows if r["t"] > 2.8 - 0.6} == {"end"}
    summary = stage_summary(rows)
    assert set(summary["tail_where"]) == {"start", "mid", "install", "save", "end"}
    assert sum(summary["tail_largest"].values()) == sum(summary["tail_where"].values())
    assert summary["after_first_end"]["n"] == 0  # one robot: nothing after its own end


def test_install_summary_reads_the_loop_closers_counts(tmp_path: Path):
    from bench.latency_stages import install_summary

    assert install_summary(tmp_path) == {}  # no loop closure in the run
    (tmp_path / "center").mkdir()
    summary = {"installs": 4, "install_s": 0.05, "late_on_writer": 3, "caught_up": 40,
               "rerenders": 5}
    (tmp_path / "center" / "loop_closure.json").write_text(json.dumps({"summary": summary}))
    assert install_summary(tmp_path) == {"n": 4, "writer_ms_mean": 12.5, "late_on_writer": 3,
                                         "caught_up": 40}
