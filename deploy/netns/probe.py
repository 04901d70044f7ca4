"""Tiny socket probes run inside host namespaces (there is no ping here).

`python -m deploy.netns.probe COMMAND ...`; every command prints JSON lines on stdout: servers
print {"ready": port} once bound, then one result object. Bounded in count and time.
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from mrmap.deploy.netns.process import ManagedProcess
    from mrmap.deploy.netns.topology import Host

REPO_ROOT = Path(__file__).resolve().parents[2]

RECV_BUFFER_BYTES = 4 << 20  # big enough that bursts of test datagrams never overflow it
CHUNK = 16 << 10


def _say(**fields) -> None:
    print(json.dumps(fields), flush=True)


def tcp_echo_server(port: int, seconds: float) -> None:
    """Echo every connection's bytes back, one connection at a time, for `seconds`."""
    with socket.create_server(("0.0.0.0", port), reuse_port=True) as srv:
        srv.settimeout(0.2)
        _say(ready=port)
        served = 0
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            try:
                conn, _ = srv.accept()
            except TimeoutError:
                continue
            with conn:
                conn.settimeout(2.0)
                data = conn.recv(CHUNK)
                conn.sendall(data)
                served += 1
        _say(served=served)


def tcp_echo(address: str, port: int, timeout: float) -> bool:
    """One round trip to a tcp echo server; True when the bytes came back within `timeout`."""
    try:
        with socket.create_connection((address, port), timeout=timeout) as conn:
            conn.settimeout(timeout)
            conn.sendall(b"mrmap-probe")
            return conn.recv(64) == b"mrmap-probe"
    except OSError:
        return False


def wait_port(address: str, port: int, timeout: float) -> bool:
    """True once a TCP connect to address:port succeeds (retried until `timeout` s)."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            with socket.create_connection((address, port), timeout=0.5):
                return True
        except OSError:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.05)


def udp_count(port: int, idle: float, seconds: float) -> None:
    """Count datagrams until `idle` s pass without one (after the first) or `seconds` total."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER_BYTES)
        sock.bind(("0.0.0.0", port))
        sock.settimeout(0.1)
        _say(ready=port)
        received, last = 0, None
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and (last is None or time.monotonic() - last < idle):
            try:
                sock.recv(2048)
            except TimeoutError:
                continue
            received += 1
            last = time.monotonic()
        _say(received=received)


def udp_send(address: str, port: int, count: int, pace_s: float) -> None:
    refused = 0  # an nftables drop on output fails the send with EPERM
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for i in range(count):
            try:
                sock.sendto(i.to_bytes(4, "little") * 16, (address, port))
            except PermissionError:
                refused += 1
            time.sleep(pace_s)
    _say(sent=count, refused_locally=refused)


def tcp_sink(port: int, seconds: float) -> None:
    """Accept one connection, read to EOF; report bytes and the rate from first byte to EOF."""
    with socket.create_server(("0.0.0.0", port), reuse_port=True) as srv:
        srv.settimeout(seconds)
        _say(ready=port)
        conn, _ = srv.accept()
        with conn:
            conn.settimeout(seconds)
            total, first = 0, None
            while chunk := conn.recv(CHUNK):
                first = first or time.monotonic()
                total += len(chunk)
            span = time.monotonic() - first if first else 0.0
        _say(bytes=total, seconds=span, bytes_per_s=total / span if span > 0 else 0.0)


def tcp_blast(address: str, port: int, seconds: float) -> None:
    """Send as fast as the link allows for `seconds`, then close."""
    payload = b"\0" * CHUNK
    sent = 0
    with socket.create_connection((address, port), timeout=5.0) as conn:
        conn.settimeout(seconds + 5.0)
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            sent += conn.send(payload)
    _say(sent=sent)


def probe_argv(command: str, *args: object) -> list[str]:
    """argv running this module's `command` with the current interpreter."""
    return [sys.executable, "-m", "mrmap.deploy.netns.probe", command, *map(str, args)]


def start_probe(host: Host, command: str, *args: object, name: str) -> ManagedProcess:
    """Spawn a probe server in `host` (importable from the repo root) and wait till ready."""
    proc = host.spawn(probe_argv(command, *args), env={"PYTHONPATH": str(REPO_ROOT)}, name=name)
    wait_for_json(proc, "ready", timeout=10.0)
    return proc


def run_probe(host: Host, command: str, *args: object, timeout: float = 10.0) -> dict:
    """Run a probe client in `host` to completion; its last JSON line."""
    done = host.run(["env", f"PYTHONPATH={REPO_ROOT}", *probe_argv(command, *args)], timeout)
    lines = [ln for ln in done.stdout.splitlines() if ln.startswith("{")]
    if not lines:
        raise RuntimeError(f"probe {command} in {host.name} printed nothing: {done.stderr}")
    return json.loads(lines[-1])


def wait_for_json(proc: ManagedProcess, key: str, timeout: float) -> dict:
    """Poll `proc`'s log until a JSON line with `key` appears; that object. Deadline-bound."""
    deadline = time.monotonic() + timeout
    while True:
        alive = proc.alive  # read before the log: a process that just exited has flushed it
        for line in proc.log_text(current_run=True).splitlines():
            if line.startswith("{") and key in (obj := json.loads(line)):
                return obj
        if not alive or time.monotonic() > deadline:
            state = "exited" if not alive else f"printed nothing within {timeout} s"
            raise TimeoutError(f"{proc!r} {state} without {key!r}:\n{proc.log_text()[-2000:]}")
        time.sleep(0.02)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m deploy.netns.probe")
    sub = parser.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("tcp-echo-server")
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--seconds", type=float, default=30.0)
    p = sub.add_parser("tcp-echo")
    p.add_argument("address")
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--timeout", type=float, default=1.0)
    p = sub.add_parser("wait-port")
    p.add_argument("address")
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--timeout", type=float, default=10.0)
    p = sub.add_parser("udp-count")
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--idle", type=float, default=1.0)
    p.add_argument("--seconds", type=float, default=10.0)
    p = sub.add_parser("udp-send")
    p.add_argument("address")
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--count", type=int, default=500)
    p.add_argument("--pace", type=float, default=0.0005)
    p = sub.add_parser("tcp-sink")
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--seconds", type=float, default=10.0)
    p = sub.add_parser("tcp-blast")
    p.add_argument("address")
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--seconds", type=float, default=1.0)
    a = parser.parse_args(argv)
    if a.cmd == "tcp-echo-server":
        tcp_echo_server(a.port, a.seconds)
    elif a.cmd == "tcp-echo":
        ok = tcp_echo(a.address, a.port, a.timeout)
        _say(ok=ok)
        return 0 if ok else 1
    elif a.cmd == "wait-port":
        ok = wait_port(a.address, a.port, a.timeout)
        _say(ok=ok)
        return 0 if ok else 1
    elif a.cmd == "udp-count":
        udp_count(a.port, a.idle, a.seconds)
    elif a.cmd == "udp-send":
        udp_send(a.address, a.port, a.count, a.pace)
    elif a.cmd == "tcp-sink":
        tcp_sink(a.port, a.seconds)
    elif a.cmd == "tcp-blast":
        tcp_blast(a.address, a.port, a.seconds)
    return 0


if __name__ == "__main__":
    sys.exit(main())
