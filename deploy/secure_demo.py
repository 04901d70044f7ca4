"""`mrmap demo --secure DIR`: the distributed demo behind a secure router on its port (the
center and the agents become its TLS clients, the demo's own watch a viewer)."""

from __future__ import annotations

from pathlib import Path

ROUTER_START_TIMEOUT_S = 60.0


def start_secure_router(children, certs_dir: Path,
                        port: int) -> tuple[str, tuple[str, ...], tuple[str, ...]]:
    """Start `mrmap router --secure` on 127.0.0.1:port; returns the viewer's Zenoh config
    for the demo's watch, and the arguments that make the center and an agent its clients
    (the agents already connect to the port)."""
    from mrmap.protocol.endpoints import zenoh_config_json
    from mrmap.protocol.tls import secure_config_json

    from .distributed import cli_argv, wait_for_port

    endpoint = f"tcp/127.0.0.1:{port}"
    children.start("router", cli_argv("router", "--secure", str(certs_dir), "--listen",
                                      endpoint))
    wait_for_port(port, ROUTER_START_TIMEOUT_S, children)
    watch = secure_config_json(zenoh_config_json("client", [endpoint]), certs_dir, "viewer")
    secure = ("--secure", str(certs_dir))
    return watch, (*secure, "--connect", endpoint), secure
