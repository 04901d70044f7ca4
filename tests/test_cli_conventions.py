"""Conventions of every command: --log-level and -q on the long-running ones, Zenoh's own
log when RUST_LOG asks for it."""

import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mrmap.deploy.cli import build_parser, log_level
from mrmap.deploy.distributed import free_port

ROOT = Path(__file__).resolve().parents[1]
LONG_RUNNING = ["demo", "center", "agent", "router", "sim-robot", "replay", "faults"]
REQUIRED = {"agent": ["--robot", "r0"], "sim-robot": ["--robot", "r0"], "replay": ["x.log"]}


@pytest.mark.parametrize("command", LONG_RUNNING)
def test_log_level_and_quiet_on_long_running_commands(command):
    parse = build_parser(command).parse_args
    base = [command, *REQUIRED.get(command, [])]
    assert log_level(parse(base + ["--log-level", "error"])) == logging.ERROR
    assert log_level(parse(base + ["-q"])) == logging.WARNING
    assert log_level(parse(base + ["-v"])) == logging.DEBUG


@pytest.mark.integration  # a real router process
def test_rust_log_shows_zenoh_own_log():
    port = free_port()
    env = {**os.environ, "RUST_LOG": "info", "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "mrmap.deploy.cli", "router", "--listen",
                             f"tcp/127.0.0.1:{port}", "--relink-after", "0"], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 60
        seen = []
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            seen.append(line)
            if "mrmap.router" in line and " up" in line:
                break
    finally:
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=30)
    text = "".join(seen) + rest
    assert "zenoh::" in text, text[-2000:]
