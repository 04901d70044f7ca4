"""`mrmap demo --secure DIR`: the distributed demo behind a secure router on its port (the
center and the agents become its TLS clients, the demo's own watch a viewer). The same
topology over plain tcp (`start_fleet_router(children, None, port)`) is what benchmarks
compare `--secure` with, so the router hop is in both."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

ROUTER_START_TIMEOUT_S = 60.0


def start_fleet_router(children, certs_dir: Path | None, port: int,
                       router_argv: Sequence[str] | None = None,
                       ) -> tuple[str, tuple[str, ...], tuple[str, ...]]:
    """Start `mrmap router` on 127.0.0.1:port, `--secure certs_dir` unless it is None (then
    plain tcp, every process a client of the router as a secure fleet has it); returns the
    watch's Zenoh config and the center's and an agent's extra arguments. router_argv: the
    router's command line instead (a benchmark's router variant listening on that port: TLS
    without the rules, the rules over tcp); the clients are configured as above."""
    from mrmap.protocol.endpoints import zenoh_config_json
    from mrmap.protocol.tls import secure_config_json

    from .distributed import cli_argv, wait_for_port

    endpoint = f"tcp/127.0.0.1:{port}"
    secure = ("--secure", str(certs_dir)) if certs_dir is not None else ()
    children.start("router", list(router_argv) if router_argv is not None else
                   cli_argv("router", *secure, "--listen", endpoint))
    wait_for_port(port, ROUTER_START_TIMEOUT_S, children)
    watch = zenoh_config_json("client", [endpoint])
    if certs_dir is None:
        client = ("--mode", "client")
        return watch, (*client, "--connect", endpoint), client
    watch = secure_config_json(watch, certs_dir, "viewer")
    return watch, (*secure, "--connect", endpoint), secure
