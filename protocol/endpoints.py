"""Zenoh 1.x session configuration from command-line arguments (text only: no zenoh import).

The process turns the text into a config with ``zenoh.Config.from_json5(text)``.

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
import math
import re
from collections.abc import Sequence
from enum import Enum
from pathlib import Path

from .errors import EndpointConfigError
from .tls import CENTER_IDENTITY, ROUTER_IDENTITY, secure_config_json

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


def _check_endpoints(name: str, endpoints: Sequence[str]) -> list[str]:
    if isinstance(endpoints, str):
        raise EndpointConfigError(f"{name}: expected a list of endpoints, got the string "
                                  f"{endpoints!r}")
    out = []
    for ep in endpoints:
        if not isinstance(ep, str) or not _ENDPOINT.match(ep):
            raise EndpointConfigError(f"{name}: endpoint {ep!r} is not '<proto>/<address>' "
                                      "(e.g. tcp/127.0.0.1:7447)")
        out.append(ep)
    return out


def zenoh_config_json(mode: str | None = "peer", connect: Sequence[str] = (),
                      listen: Sequence[str] = (), config_file: str | Path | None = None,
                      multicast: bool | None = False) -> str:
    """Build a Zenoh 1.x json5 config text.

    Without ``config_file``: mode (None means "peer"), connect/listen endpoints exactly as
    given (empty listen = Zenoh's own default), multicast scouting on or off (None = off).
    With ``config_file``: start from that json5 file and override only what was passed:
    ``mode`` and ``multicast`` when not None, and connect/listen when non-empty. (Callers that
    want the file's own mode/multicast pass None for them.)
    Raises EndpointConfigError for a bad mode, endpoint or file.
    """
    if config_file is not None:
        path = Path(config_file)
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as exc:
            raise EndpointConfigError(f"zenoh config {path}: cannot read: {exc}") from None
        try:
            conf = parse_json5(text)
        except EndpointConfigError as exc:
            raise EndpointConfigError(f"zenoh config {path}: {exc}") from None
        if not isinstance(conf, dict):
            raise EndpointConfigError(f"zenoh config {path}: top level must be an object")
    else:
        conf = {}
        if mode is None:
            mode = "peer"
        if multicast is None:
            multicast = False
    if mode is not None:
        if mode not in MODES:
            raise EndpointConfigError(f"mode: {mode!r} not one of {', '.join(MODES)}")
        conf["mode"] = mode
    connect = _check_endpoints("connect", connect)
    listen = _check_endpoints("listen", listen)
    if connect or config_file is None:
        _section(conf, "connect")["endpoints"] = connect
    if listen:
        _section(conf, "listen")["endpoints"] = listen
    if multicast is not None:
        _section(_section(conf, "scouting"), "multicast")["enabled"] = bool(multicast)
    return json.dumps(conf, indent=2)


def _section(conf: dict, key: str) -> dict:
    sub = conf.get(key)
    if not isinstance(sub, dict):
        sub = {}
        conf[key] = sub
    return sub


def add_endpoint_arguments(parser: argparse.ArgumentParser, role: Role = Role.MEMBER) -> None:
    """Add --connect/--listen (repeatable), --mode, --multicast and --zenoh-config."""
    group = parser.add_argument_group("zenoh")
    group.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                       help="endpoint to connect to, e.g. tcp/10.0.0.1:7447 (repeatable); "
                       + ("default: none" if role is not Role.MEMBER
                          else f"default: {DEFAULT_CENTER_ENDPOINT}"))
    group.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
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


def config_from_args(args: argparse.Namespace, role: Role | None = None) -> str:
    """The json5 config text for arguments added by `add_endpoint_arguments`."""
    role = role or getattr(args, "zenoh_role", Role.MEMBER)
    connect = list(args.connect or [])
    listen = list(args.listen or [])
    mode = args.mode
    certs_dir = getattr(args, "secure", None)
    if certs_dir is not None and role is Role.CENTER:
        # a secure center is a client of the fleet router, found where agents find it
        listen, role_defaults = [], Role.MEMBER
    else:
        role_defaults = role
    if args.zenoh_config is None:
        if role_defaults is Role.MEMBER:
            connect = connect or [DEFAULT_CENTER_ENDPOINT]
            listen = listen or [LOOPBACK_EPHEMERAL_ENDPOINT]
        else:
            listen = listen or [DEFAULT_CENTER_ENDPOINT]
        mode = mode or ("router" if role is Role.ROUTER else "peer")
    text = zenoh_config_json(mode=mode, connect=connect, listen=listen,
                             config_file=args.zenoh_config,
                             multicast=True if args.multicast else None)
    if certs_dir is None:
        return text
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


# ---------------------------------------------------------------------------------------
# a small JSON5 reader (comments, unquoted keys, single quotes, trailing commas, hex, ±Infinity)


_IDENT = re.compile(r"[A-Za-z_$][A-Za-z0-9_$]*")
_NUM = re.compile(r"[+-]?(0[xX][0-9a-fA-F]+|(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?|Infinity|NaN)")
_ESCAPES = {"b": "\b", "f": "\f", "n": "\n", "r": "\r", "t": "\t", "v": "\v", "0": "\0"}


def parse_json5(text: str):
    """Parse JSON5 text into Python objects; EndpointConfigError with the line on bad input."""
    parser = _Json5(text)
    value = parser.value()
    parser.skip()
    if parser.pos != len(text):
        parser.fail("trailing characters")
    return value


class _Json5:
    def __init__(self, text: str):
        self.text = text
        self.pos = 0

    def fail(self, what: str):
        line = self.text.count("\n", 0, self.pos) + 1
        raise EndpointConfigError(f"json5 line {line}: {what}")

    def skip(self) -> None:
        t, n = self.text, len(self.text)
        while self.pos < n:
            c = t[self.pos]
            if c.isspace():
                self.pos += 1
            elif t.startswith("//", self.pos):
                end = t.find("\n", self.pos)
                self.pos = n if end < 0 else end + 1
            elif t.startswith("/*", self.pos):
                end = t.find("*/", self.pos + 2)
                if end < 0:
                    self.fail("unterminated comment")
                self.pos = end + 2
            else:
                return

    def value(self):
        self.skip()
        if self.pos >= len(self.text):
            self.fail("unexpected end")
        c = self.text[self.pos]
        if c == "{":
            return self.obj()
        if c == "[":
            return self.arr()
        if c in "'\"":
            return self.string()
        for word, val in (("true", True), ("false", False), ("null", None)):
            if self.text.startswith(word, self.pos):
                self.pos += len(word)
                return val
        m = _NUM.match(self.text, self.pos)
        if not m:
            self.fail(f"unexpected {c!r}")
        self.pos = m.end()
        s = m.group(0)
        sign = -1 if s.startswith("-") else 1
        body = s.lstrip("+-")
        if body == "Infinity":
            return sign * math.inf
        if body == "NaN":
            return math.nan
        if body[:2] in ("0x", "0X"):
            return sign * int(body, 16)
        return float(s) if any(ch in s for ch in ".eE") else int(s)

    def string(self) -> str:
        quote = self.text[self.pos]
        self.pos += 1
        out = []
        t = self.text
        while True:
            if self.pos >= len(t):
                self.fail("unterminated string")
            c = t[self.pos]
            self.pos += 1
            if c == quote:
                return "".join(out)
            if c == "\\":
                if self.pos >= len(t):
                    self.fail("unterminated string")
                e = t[self.pos]
                self.pos += 1
                if e == "u":
                    try:
                        out.append(chr(int(t[self.pos:self.pos + 4], 16)))
                    except ValueError:
                        self.fail("bad \\u escape")
                    self.pos += 4
                elif e == "\n":
                    continue  # line continuation
                else:
                    out.append(_ESCAPES.get(e, e))
            elif c == "\n":
                self.fail("newline in string")
            else:
                out.append(c)

    def obj(self) -> dict:
        self.pos += 1
        out = {}
        while True:
            self.skip()
            if self.text.startswith("}", self.pos):
                self.pos += 1
                return out
            if self.pos < len(self.text) and self.text[self.pos] in "'\"":
                key = self.string()
            else:
                m = _IDENT.match(self.text, self.pos)
                if not m:
                    self.fail("expected a key")
                key = m.group(0)
                self.pos = m.end()
            self.skip()
            if not self.text.startswith(":", self.pos):
                self.fail(f"expected ':' after key {key!r}")
            self.pos += 1
            out[key] = self.value()
            self.skip()
            if self.text.startswith(",", self.pos):
                self.pos += 1
            elif not self.text.startswith("}", self.pos):
                self.fail("expected ',' or '}'")

    def arr(self) -> list:
        self.pos += 1
        out = []
        while True:
            self.skip()
            if self.text.startswith("]", self.pos):
                self.pos += 1
                return out
            out.append(self.value())
            self.skip()
            if self.text.startswith(",", self.pos):
                self.pos += 1
            elif not self.text.startswith("]", self.pos):
                self.fail("expected ',' or ']'")
