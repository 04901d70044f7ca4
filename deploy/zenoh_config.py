"""Zenoh session config text from command-line arguments, a --zenoh-config file read by
Zenoh's own json5 loader (so a file means here what it means to zenohd) with the flags given
laid over it."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import zenoh

from mrmap.deploy.user_errors import zenoh_error_text
from mrmap.protocol.endpoints import (
    MODES,
    Role,
    check_endpoints,
    endpoints_from_args,
    secured,
    zenoh_config_json,
)
from mrmap.protocol.errors import EndpointConfigError


def config_file_json(path: str | Path, mode: str | None = None, connect=(), listen=(),
                     multicast: bool | None = None) -> str:
    """The config of a json5 file (Zenoh's loader), with `mode` and `multicast` when not
    None and connect/listen when non-empty put over it; EndpointConfigError names the file."""
    path = Path(path)
    if not path.is_file():
        raise EndpointConfigError(f"zenoh config {path}: no such file")
    if mode is not None and mode not in MODES:
        raise EndpointConfigError(f"mode: {mode!r} not one of {', '.join(MODES)}")
    connect = check_endpoints("connect", connect)
    listen = check_endpoints("listen", listen)
    try:
        conf = zenoh.Config.from_file(str(path))
        if mode is not None:
            conf.insert_json5("mode", json.dumps(mode))
        if connect:
            conf.insert_json5("connect/endpoints", json.dumps(connect))
        if listen:
            conf.insert_json5("listen/endpoints", json.dumps(listen))
        if multicast is not None:
            conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast)))
    except zenoh.ZError as exc:
        raise EndpointConfigError(f"zenoh config {path}: "
                                  f"{zenoh_error_text(str(exc))}") from None
    return str(conf)


def config_from_args(args: argparse.Namespace, role: Role | None = None) -> str:
    """The json5 config text for arguments added by protocol.endpoints.add_endpoint_arguments."""
    mode, connect, listen = endpoints_from_args(args, role)
    if args.zenoh_config is None:
        text = zenoh_config_json(mode=mode, connect=connect, listen=listen,
                                 multicast=bool(args.multicast))
    else:
        text = config_file_json(args.zenoh_config, mode=mode, connect=connect, listen=listen,
                                multicast=True if args.multicast else None)
    return secured(text, args, role)


def config_value(conf_json5: str, key: str):
    """One key of a config text ("connect/endpoints"), as Python; None if unreadable."""
    try:
        return json.loads(zenoh.Config.from_json5(conf_json5).get_json(key))
    except (zenoh.ZError, ValueError):
        return None
