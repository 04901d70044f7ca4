"""Managed processes in a namespace: kill -9, restart, terminate, own process group."""

import subprocess
import sys
import time

import pytest

from mrmap.deploy.netns import NetnsError, Topology, missing_tools

pytestmark = [
    pytest.mark.netns,
    pytest.mark.skipif(bool(missing_tools()), reason=f"netns needs {missing_tools()}"),
]

SLEEPER = [sys.executable, "-c", "import time; print('up' + 'per', flush=True); time.sleep(60)"]


def _wait(predicate, timeout=10.0):
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


@pytest.fixture()
def host(tmp_path):
    with Topology(robots=1, log_dir=tmp_path) as topo:
        yield topo.robots[0]


def _ns_pids(host):
    out = subprocess.run(["ip", "netns", "pids", host.namespace], capture_output=True, text=True)
    return set(out.stdout.split())


def _printed(proc, line):
    """`line` printed by the program itself (the log header also quotes the argv)."""
    return line in proc.log_text().splitlines()


def test_kill9_then_restart(host):
    proc = host.spawn(SLEEPER, name="sleeper")
    assert _wait(lambda: _printed(proc, "upper"))
    first_pid = proc.pid
    assert str(first_pid) in _ns_pids(host)  # it runs inside the namespace, as itself
    assert proc.kill9() == -9
    assert not proc.alive
    proc.restart()
    assert proc.alive and proc.pid != first_pid and proc.starts == 2
    assert _wait(lambda: proc.log_text().count("=== start") == 2)  # one log, appended
    assert proc.terminate(timeout=5) == -15


def test_kill9_takes_the_children_with_it(host):
    proc = host.spawn(["sh", "-c", "sleep 60 & sleep 60 & wait"], name="parent")
    assert _wait(lambda: len(_ns_pids(host)) >= 3)
    proc.kill9()
    assert _wait(lambda: not _ns_pids(host))


def test_terminate_escalates_to_sigkill(host):
    stubborn = [sys.executable, "-c", "import signal, time; "
                "signal.signal(signal.SIGTERM, signal.SIG_IGN); print('re' + 'ady', flush=True); "
                "time.sleep(60)"]
    proc = host.spawn(stubborn, name="stubborn")
    assert _wait(lambda: _printed(proc, "ready"))
    assert proc.terminate(timeout=0.5) == -9


def test_restart_of_a_live_process_replaces_it(host):
    proc = host.spawn(SLEEPER, name="sleeper")
    old = proc.pid
    proc.restart(timeout=5)
    assert proc.alive and proc.pid != old


def test_start_while_running_is_refused(host):
    proc = host.spawn(SLEEPER, name="sleeper")
    with pytest.raises(NetnsError, match="already running"):
        proc.start()


def test_env_and_log(host, tmp_path):
    log = tmp_path / "custom.log"
    proc = host.spawn([sys.executable, "-c", "import os; print(os.environ['MRMAP_X'])"],
                      env={"MRMAP_X": "hello"}, log=log)
    assert proc.wait(10) == 0
    assert "hello" in log.read_text()
