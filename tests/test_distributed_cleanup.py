"""`mrmap demo` leaves no child process behind: not on Ctrl-C (SIGINT to the demo), not when
one of its agents dies."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mrmap.deploy.distributed import wait_for

pytestmark = pytest.mark.slow  # ~40 s each: three paced agents start up

ROOT = Path(__file__).resolve().parents[1]


def _ours(marker: str) -> list[int]:
    """Pids of processes whose command line mentions marker (our unique tmp folder)."""
    pids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        try:
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if marker in cmd:
            pids.append(int(entry))
    return pids


def _start_demo(out: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "mrmap.deploy.cli", "demo", "--duration", "300",
                             "--quiet", "--out", str(out)], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _wait_running(out: Path, demo: subprocess.Popen) -> None:
    # demo + center + 3 agents, and the agents past their start-up (alive in their logs)
    def up():
        assert demo.poll() is None, demo.stderr.read().decode()[-2000:]
        logs = [out / "logs" / f"agent_r{k}.log" for k in range(3)]
        return len(_ours(str(out))) >= 5 and all(
            p.exists() and "map replica" in p.read_text() for p in logs)
    wait_for(up, 120, "the demo's processes")


def test_ctrl_c_stops_every_child(tmp_path):
    out = tmp_path / "demo"
    demo = _start_demo(out)
    try:
        _wait_running(out, demo)
        demo.send_signal(signal.SIGINT)
        demo.wait(60)
        wait_for(lambda: _ours(str(out)) == [], 30, "every child gone")
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait()


def test_a_dead_agent_stops_the_demo_and_every_child(tmp_path):
    out = tmp_path / "demo"
    demo = _start_demo(out)
    try:
        _wait_running(out, demo)
        agent = next(p for p in _ours(str(out)) if "--robot r1" in
                     Path(f"/proc/{p}/cmdline").read_bytes().replace(b"\0", b" ").decode())
        os.kill(agent, signal.SIGKILL)
        assert demo.wait(60) != 0
        assert b"agent_r1 exited" in demo.stderr.read()
        deadline = time.monotonic() + 30
        while _ours(str(out)) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _ours(str(out)) == []
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait()
