"""A TCP relay that holds every byte for a fixed delay before forwarding it, in front of a
router it starts: a fleet made slower on one side, to show that `bench.latency --secure`
can report a miss (`--slow-mode MODE --slow-ms D`).

    python3 bench/delay_relay.py --listen-port P --to-port Q --delay-ms D -- ROUTER_ARGV...

It starts ROUTER_ARGV (a router listening on 127.0.0.1:Q) as its child, waits until Q
accepts, then listens on 127.0.0.1:P; each accepted connection is joined to a new one to Q
and each direction is forwarded in order, every chunk D ms after it was read. Bytes are
relayed as they are (TLS passes through: its ends are the client and the router), so every
link into that router is D ms longer each way, and a registration's capture -> ack crosses
four of them (agent -> router -> center -> router -> agent): about 4 D more. Ends on SIGTERM
or SIGINT (and its router with it), or when its router exits.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
import socket
import subprocess
import sys
import time

from mrmap.protocol.parent_death import die_with_parent

ROUTER_START_TIMEOUT_S = 60.0
CHUNK_BYTES = 65536


def wait_accepting(port: int, timeout_s: float, router: subprocess.Popen) -> bool:
    """Until 127.0.0.1:port accepts TCP (True), the router exits or timeout_s [s] pass."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and router.poll() is None:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.05)
    return False


async def _pump(reader: asyncio.StreamReader, writer: asyncio.StreamWriter,
                delay_s: float) -> None:
    """Forward reader -> writer, each chunk delay_s [s] after it was read, in order."""
    loop = asyncio.get_running_loop()
    queue: asyncio.Queue = asyncio.Queue()

    async def deliver() -> None:
        while True:
            due, chunk = await queue.get()
            wait = due - loop.time()
            if wait > 0:
                await asyncio.sleep(wait)
            if not chunk:  # end of stream, after everything before it
                with contextlib.suppress(OSError):
                    writer.close()
                return
            writer.write(chunk)
            await writer.drain()

    delivering = asyncio.ensure_future(deliver())
    try:
        while True:
            chunk = await reader.read(CHUNK_BYTES)
            queue.put_nowait((loop.time() + delay_s, chunk))
            if not chunk:
                break
        await delivering
    except (OSError, asyncio.IncompleteReadError):
        delivering.cancel()
        with contextlib.suppress(OSError):
            writer.close()


async def relay(listen_port: int, to_port: int, delay_s: float,
                router: subprocess.Popen) -> None:
    """Serve 127.0.0.1:listen_port until a stop signal or the router's exit."""
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for signum in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(signum, stop.set)

    async def joined(client_r, client_w) -> None:
        try:
            server_r, server_w = await asyncio.open_connection("127.0.0.1", to_port)
        except OSError:
            client_w.close()
            return
        await asyncio.gather(_pump(client_r, server_w, delay_s),
                             _pump(server_r, client_w, delay_s))

    server = await asyncio.start_server(joined, "127.0.0.1", listen_port)
    async with server:
        while not stop.is_set() and router.poll() is None:
            with contextlib.suppress(asyncio.TimeoutError):
                await asyncio.wait_for(stop.wait(), 0.5)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--listen-port", type=int, required=True)
    p.add_argument("--to-port", type=int, required=True)
    p.add_argument("--delay-ms", type=float, required=True, help="each way, per link [ms]")
    p.add_argument("router", nargs=argparse.REMAINDER, help="-- then the router's argv")
    args = p.parse_args(argv)
    router_argv = args.router[1:] if args.router[:1] == ["--"] else args.router
    if not router_argv or args.delay_ms < 0:
        p.error("give a delay >= 0 and the router's command line after --")
    router = subprocess.Popen(router_argv, preexec_fn=die_with_parent)
    try:
        if not wait_accepting(args.to_port, ROUTER_START_TIMEOUT_S, router):
            print(f"delay_relay: the router did not accept on {args.to_port}", file=sys.stderr)
            return 1
        asyncio.run(relay(args.listen_port, args.to_port, args.delay_ms / 1e3, router))
    finally:
        if router.poll() is None:
            router.terminate()
            try:
                router.wait(10)
            except subprocess.TimeoutExpired:
                router.kill()
                router.wait(10)
    return 0


if __name__ == "__main__":
    sys.exit(main())
