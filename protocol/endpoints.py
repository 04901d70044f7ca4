"""Zenoh 1.x session configuration from command-line arguments (text only: no zenoh import).

The process turns the text into a config with ``zenoh.Config.from_json5(text)``; a
``--zenoh-config`` file is read by Zenoh's own loader (``deploy.zenoh_config``), so it means
exactly what it means to zenohd.

How processes find each other with no flags (one host, multicast scouting off)
-----------------------------------------------------------------------------
Multicast scouting is off by default: the loopback interface usually has no multicast, and
a shared machine must not leak discovery traffic. Instead, a rendezvous port:

* the center (``Role.CENTER``) listens on ``tcp/127.0.0.1:7447`` (DEFAULT_CENTER_ENDPOINT);
* every other process (``Role.MEMBER``: agents, sim robots, replay, evaluation) connects to
  that endpoint and listens on ``tcp/127.0.0.1:0`` (an ephemeral port).

Zenoh 1.x peers retry a failed connect in the background (``connect.exit_on_failure`` is
false for peers) so an agent started before the center joins it when it appears, and
re-joins after a center restart. Gossip scouting (on by default in Zenoh 1.x) tells each peer
the others' locators, so members also link to each other directly (an agent sees other
agents' poses without relaying through the center). Across hosts, pass ``--connect`` to a
router's or the center's address (and ``--listen`` on a routable address), use
``--zenoh-config FILE``, or ``--multicast`` on a LAN that allows it.

Defaults fill each list independently: the center listens on the rendezvous port unless
``--listen`` is given; a member connects to it unless ``--connect`` is given, and listens on
an ephemeral loopback port unless ``--listen`` is given. With ``--zenoh-config`` no defaults
are applied: the file decides and only flags actually passed override it.

Keys used (Zenoh 1.x): ``mode``, ``connect/endpoints``, ``listen/endpoints``,
``scouting/multicast/enabled``.
"""

from __future__ import annotations

import argparse
import json
import re
from collections.abc import Sequence
from enum import Enum

from .errors import EndpointConfigError
from .tls import CENTER_IDENTITY, ROUTER_IDENTITY, config_section, secure_config_json

DEFAULT_CENTER_PORT = 7447
DEFAULT_CENTER_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_CENTER_PORT}"
LOOPBACK_EPHEMERAL_ENDPOINT = "tcp/127.0.0.1:0"
MODES = ("peer", "client", "router")
_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream|unixpipe|serial|vsock)/\S+$")


class Role(Enum):
    """Who the process is, for the no-flags defaults."""

    CENTER = "center"  # the rendezvous: listens on DEFAULT_CENTER_ENDPOINT
    MEMBER = "member"  # agents, sim robots, replay, evaluation: connect to the center
    ROUTER = "router"  # a zenoh router: listens on DEFAULT_CENTER_ENDPOINT, router mode


_HOST_PORT = re.compile(r"^(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.\-_]+):(\S*)$")
IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")  # their address is host:port


def check_endpoint(ep: str) -> str:
    """`ep` if it is a Zenoh endpoint '<proto>/<address>', with host:port (port 0-65535) for
    the IP protocols; EndpointConfigError otherwise (Zenoh itself would accept a missing
    port at start and then wait forever in silence)."""
    if not isinstance(ep, str) or not _ENDPOINT.match(ep):
        raise EndpointConfigError(f"endpoint {ep!r} is not '<proto>/<address>' "
                                  "(e.g. tcp/127.0.0.1:7447)")
    proto, address = ep.split("/", 1)
    if proto in IP_PROTOCOLS:
        address = re.split(r"[?#]", address, maxsplit=1)[0]  # Zenoh's ?metadata / #config
        m = _HOST_PORT.match(address)
        if not m:
            raise EndpointConfigError(f"endpoint {ep!r} has no port: give '{proto}/<host>:"
                                      "<port>', e.g. tcp/127.0.0.1:7447")
        port = m.group(2)
        if not port.isdigit() or int(port) > 65535:
            raise EndpointConfigError(f"endpoint {ep!r}: port {port!r} is not a number "
                                      "0-65535")
    return ep


def endpoint_argument(text: str) -> str:
    """argparse type for --connect/--listen: refused at parse time, with the reason."""
    try:
        return check_endpoint(text)
    except EndpointConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def check_endpoints(name: str, endpoints: Sequence[str]) -> list[str]:
    if isinstance(endpoints, str):
        raise EndpointConfigError(f"{name}: expected a list of endpoints, got the string "
                                  f"{endpoints!r}")
    out = []
    for ep in endpoints:
        try:
            out.append(check_endpoint(ep))
        except EndpointConfigError as exc:
            raise EndpointConfigError(f"{name}: {exc}") from None
    return out


def zenoh_config_json(mode: str | None = "peer", connect: Sequence[str] = (),
                      listen: Sequence[str] = (), multicast: bool | None = False) -> str:
    """Build a Zenoh 1.x json5 config text: mode (None means "peer"), connect/listen endpoints
    exactly as given (empty listen = Zenoh's own default), multicast scouting on or off
    (None = off). A config file is read by Zenoh's own loader (deploy.zenoh_config).
    Raises EndpointConfigError for a bad mode or endpoint."""
    conf: dict = {}
    mode = "peer" if mode is None else mode
    if mode not in MODES:
        raise EndpointConfigError(f"mode: {mode!r} not one of {', '.join(MODES)}")
    conf["mode"] = mode
    config_section(conf, "connect")["endpoints"] = check_endpoints("connect", connect)
    listen = check_endpoints("listen", listen)
    if listen:
        config_section(conf, "listen")["endpoints"] = listen
    config_section(config_section(conf, "scouting"), "multicast")["enabled"] = bool(multicast)
    return json.dumps(conf, indent=2)


def add_endpoint_arguments(parser: argparse.ArgumentParser, role: Role = Role.MEMBER) -> None:
    """Add --connect/--listen (repeatable), --mode, --multicast and --zenoh-config."""
    group = parser.add_argument_group("zenoh")
    group.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                       type=endpoint_argument,
                       help="endpoint to connect to, e.g. tcp/10.0.0.1:7447 (repeatable); "
                       + ("default: none" if role is not Role.MEMBER
                          else f"default: {DEFAULT_CENTER_ENDPOINT}"))
    group.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                       type=endpoint_argument,
                       help="endpoint to listen on (repeatable); default: "
                       + (LOOPBACK_EPHEMERAL_ENDPOINT if role is Role.MEMBER
                          else DEFAULT_CENTER_ENDPOINT))
    group.add_argument("--mode", choices=MODES, default=None,
                       help="zenoh session mode (default: "
                       + ("router" if role is Role.ROUTER else "peer") + ")")
    group.add_argument("--multicast", action="store_true", default=None,
                       help="enable multicast scouting (default: off)")
    group.add_argument("--zenoh-config", default=None, metavar="FILE",
                       help="zenoh json5 config file; flags given override it")
    group.add_argument("--secure", default=None, metavar="DIR",
                       help="fleet directory from `mrmap certs`: TLS links only, mutual TLS "
                            "with this process's identity, no scouting, client of a router")
    group.add_argument("--identity", default=None, metavar="NAME",
                       help="with --secure: the certificate to use (default: the robot id, "
                            "'center' or 'router')")
    parser.set_defaults(zenoh_role=role)


def endpoints_from_args(args: argparse.Namespace,
                        role: Role | None = None) -> tuple[str | None, list[str], list[str]]:
    """(mode, connect, listen) for arguments added by `add_endpoint_arguments`: with a
    --zenoh-config file only what was passed (None / empty = the file's), else the role's
    defaults filled in."""
    role = role or getattr(args, "zenoh_role", Role.MEMBER)
    connect = list(args.connect or [])
    listen = list(args.listen or [])
    mode = args.mode
    role_defaults = role
    if getattr(args, "secure", None) is not None and role is Role.CENTER:
        # a secure center is a client of the fleet router, found where agents find it
        listen, role_defaults = [], Role.MEMBER
    if args.zenoh_config is None:
        if role_defaults is Role.MEMBER:
            connect = connect or [DEFAULT_CENTER_ENDPOINT]
            listen = listen or [LOOPBACK_EPHEMERAL_ENDPOINT]
        else:
            listen = listen or [DEFAULT_CENTER_ENDPOINT]
        mode = mode or ("router" if role is Role.ROUTER else "peer")
    return mode, connect, listen


def config_from_args(args: argparse.Namespace, role: Role | None = None) -> str:
    """The json5 config text for arguments added by `add_endpoint_arguments`, without a
    --zenoh-config file (a file needs Zenoh's loader: deploy.zenoh_config.config_from_args)."""
    if args.zenoh_config is not None:
        raise EndpointConfigError("--zenoh-config is read by deploy.zenoh_config."
                                  "config_from_args")
    mode, connect, listen = endpoints_from_args(args, role)
    return secured(zenoh_config_json(mode=mode, connect=connect, listen=listen,
                                     multicast=bool(args.multicast)), args, role)


def secured(text: str, args: argparse.Namespace, role: Role | None = None) -> str:
    """The config text made secure when --secure DIR was given (TLS only, mutual TLS with
    this process's identity, no scouting); unchanged otherwise."""
    certs_dir = getattr(args, "secure", None)
    if certs_dir is None:
        return text
    role = role or getattr(args, "zenoh_role", Role.MEMBER)
    if args.multicast:
        raise EndpointConfigError("--multicast and --secure: a secure fleet has no scouting")
    return secure_config_json(text, certs_dir, secure_identity(args, role),
                              router=role is Role.ROUTER)


def secure_identity(args: argparse.Namespace, role: Role) -> str:
    """--identity, else the role's own: "router", "center", or the process's --robot."""
    if getattr(args, "identity", None):
        return args.identity
    if role is Role.ROUTER:
        return ROUTER_IDENTITY
    if role is Role.CENTER:
        return CENTER_IDENTITY
    robot = getattr(args, "robot", None)
    if not robot:
        raise EndpointConfigError("--secure needs --identity NAME (the certificate to use)")
    return robot
