"""The default port shared with ROS 2: rmw_zenohd (the rmw_zenoh router) listens on
tcp/[::]:7447, mrmap's center on tcp/127.0.0.1:7447. When `mrmap center` is given no endpoint
flags and that port is already taken, --ros2 joins the router there (peer, connected to it,
listening on an ephemeral loopback port): agents that connect to 7447 reach the center
through the router, and ROS 2 nodes see the bridge's topics. Without --ros2 it stops with
one line saying what to do."""

from __future__ import annotations

import argparse
import json
import socket

from mrmap.protocol.endpoints import (
    DEFAULT_CENTER_PORT,
    LOOPBACK_EPHEMERAL_ENDPOINT,
    config_from_args,
    zenoh_config_json,
)
from mrmap.protocol.errors import EndpointConfigError


def port_taken(host: str = "127.0.0.1", port: int = DEFAULT_CENTER_PORT,
               timeout_s: float = 0.5) -> bool:
    """Something accepts TCP connections on host:port."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


def with_timestamping(conf_json: str) -> str:
    """The config with sample timestamps on: a transient-local ROS 2 publisher (rmw_zenoh's
    AdvancedPublisher with a cache, for /map) needs them, as rmw_zenoh's own config has."""
    conf = json.loads(conf_json)
    conf["timestamping"] = {"enabled": {"router": True, "peer": True, "client": True}}
    return json.dumps(conf, indent=2)


def default_port_conf(args: argparse.Namespace, port: int = DEFAULT_CENTER_PORT) -> str:
    """The center's config text (see the module docstring); port: the default one."""
    ros2 = getattr(args, "ros2", False)
    flags = args.connect or args.listen or args.zenoh_config or args.mode
    if flags or not port_taken(port=port):
        conf = config_from_args(args)
        return with_timestamping(conf) if ros2 else conf
    endpoint = f"tcp/127.0.0.1:{port}"
    if ros2:
        return with_timestamping(zenoh_config_json(
            mode="peer", connect=[endpoint], listen=[LOOPBACK_EPHEMERAL_ENDPOINT],
            multicast=True if args.multicast else None))
    raise EndpointConfigError(
        f"{endpoint} is already in use (a Zenoh router such as rmw_zenohd?): add --ros2 or "
        f"--connect {endpoint} to join it, or --listen tcp/127.0.0.1:<port> for a port of "
        "its own")
