"""Start-up marks (protocol.startup_marks): the exec time is this process's, every mark line
is what bench.startup_timeline parses, and a session opened on a thread (BackgroundOpen) is
the caller's, its failure raised in the caller."""

import json
import logging
import subprocess
import sys
import time

import pytest
import zenoh

from bench.startup_timeline import _marks
from mrmap.deploy.distributed import free_port
from mrmap.protocol.errors import MrmapError
from mrmap.protocol.session_wait import BackgroundOpen
from mrmap.protocol.startup_marks import MARK_PATTERN, exec_epoch, mark


def test_exec_epoch_is_when_the_process_began():
    before = time.time()
    done = subprocess.run([sys.executable, "-c", "import time; time.sleep(0.3); "
                           "from mrmap.protocol.startup_marks import exec_epoch; "
                           "print(exec_epoch(), time.time())"],
                          capture_output=True, text=True, check=True, timeout=60)
    after = time.time()
    began, now = (float(v) for v in done.stdout.split())
    # /proc's start time has a resolution of one clock tick (10 ms)
    assert before - 0.05 <= began <= now - 0.3 + 0.05
    assert now <= after


def test_every_mark_is_a_line_the_timeline_bench_reads(caplog):
    caplog.set_level(logging.INFO, logger="mrmap.startup")
    t0 = time.time()
    mark("kernels_loaded")
    mark("first_scan", at=t0 + 2.5)
    lines = [r.getMessage() for r in caplog.records if r.name == "mrmap.startup"]
    assert len(lines) == 2
    m = MARK_PATTERN.search(lines[0])
    assert m and m.group("stage") == "kernels_loaded" and float(m.group("cpu")) > 0
    at, cpu = _marks(lines, t0)
    assert set(at) == set(cpu) == {"kernels_loaded", "first_scan"}
    assert 0 <= at["kernels_loaded"] <= at["first_scan"] == pytest.approx(2.5, abs=1e-3)
    assert exec_epoch() <= t0


def _loopback_conf() -> zenoh.Config:
    return zenoh.Config.from_json5(json.dumps({
        "mode": "peer", "listen": {"endpoints": [f"tcp/127.0.0.1:{free_port()}"]},
        "scouting": {"multicast": {"enabled": False}}}))


def test_a_session_opened_on_a_thread_is_the_callers():
    opening = BackgroundOpen(lambda: zenoh.open(_loopback_conf()))
    with opening.result() as session:
        got = []
        sub = session.declare_subscriber("t/bg", lambda s: got.append(s.payload.to_bytes()))
        session.put("t/bg", b"x")
        deadline = time.monotonic() + 10
        while not got and time.monotonic() < deadline:
            time.sleep(0.01)
        sub.undeclare()
        assert got == [b"x"]
    opening.close_unused()  # taken: nothing to do
    assert session.is_closed()


def test_an_untaken_session_is_closed_and_a_failed_open_raises_in_the_caller():
    opening = BackgroundOpen(lambda: zenoh.open(_loopback_conf()))
    opening.close_unused()
    assert opening._value is not None and opening._value.is_closed()

    def refuse():
        raise MrmapError("no router answered")

    failing = BackgroundOpen(refuse)
    with pytest.raises(MrmapError, match="no router answered"):
        failing.result()
    failing.close_unused()  # nothing opened: nothing to close
