"""The ROS 2 bridge (center.ros2_bridge) in a process of its own beside the center. Why: in
the center's process its Python work (decoding every finest tile and pose, building and
serializing CDR, converting the map) took turns of the GIL from the writer thread; the
registrations' acks came back ~4.5 ms later at p50 with the bridge than without it
(bench.latency --source ros2 --ros2-bridge, docs/results.md).

The child is a client of the fleet like any other: it opens its own session to the center's
connect endpoints (or, with none, to its listen endpoints on loopback), and lives as long as
its stdin pipe from the center: `close()` (or the center's death) ends it. A config that is
not plain JSON (a user's json5 file) or gives no endpoint to reach leaves the bridge in the
center's process (`bridge_conf` returns None).

    python -m mrmap.center.ros2_bridge_process '<json: conf, fleet, domain, resolution,
        tile_size>'
"""

from __future__ import annotations

import json
import logging
import signal
import subprocess
import sys
import threading

from .ros2_bridge import Ros2Bridge, Ros2BridgeConfig

log = logging.getLogger("mrmap.center.ros2")

STOP_WAIT_S = 10.0  # [s] for the child to stop after its pipe closes, then it is terminated
WILDCARD_HOSTS = {"0.0.0.0": "127.0.0.1", "[::]": "[::1]"}


def _reachable(endpoint: str) -> str | None:
    """A listen endpoint as a connect endpoint on this host (None: an ephemeral port)."""
    proto, _, address = endpoint.partition("/")
    host, _, port = address.rpartition(":")
    if not port or port.split("#")[0] in ("", "0"):
        return None
    return f"{proto}/{WILDCARD_HOSTS.get(host, host)}:{port}"


def bridge_conf(center_conf: str) -> str | None:
    """The child's Zenoh config from the center's: its connect endpoints (else its listen
    endpoints, reached on loopback), listening on an ephemeral loopback port; None when the
    center's config is not plain JSON or gives nothing to connect to."""
    try:
        conf = json.loads(center_conf)
    except ValueError:
        return None
    if not isinstance(conf, dict):
        return None
    connect = (conf.get("connect") or {}).get("endpoints") or []
    if isinstance(connect, dict):  # per-mode endpoints
        return None
    if not connect:
        listen = (conf.get("listen") or {}).get("endpoints") or []
        if isinstance(listen, dict):
            return None
        connect = [e for e in (_reachable(str(x)) for x in listen) if e]
    if not connect:
        return None
    conf["connect"] = {**(conf.get("connect") or {}), "endpoints": list(connect)}
    # an ephemeral loopback port of the center's link kind: ROS 2 peers on this host that
    # learn of the bridge by gossip connect to it directly, as to the center
    listen = (conf.get("listen") or {}).get("endpoints") or []
    proto = str(listen[0]).partition("/")[0] if listen and not isinstance(listen, dict) \
        else "tcp"
    conf["listen"] = {"endpoints": [f"{proto}/127.0.0.1:0"]}
    return json.dumps(conf)


def start_ros2_bridge_process(center_conf: str, config: Ros2BridgeConfig, resolution: float,
                              tile_size: int):
    """Start the child; returns a function that stops it (None: cannot run apart, see
    bridge_conf)."""
    conf = bridge_conf(center_conf)
    if conf is None:
        return None
    spec = json.dumps({"conf": conf, "fleet": config.fleet, "domain": config.domain,
                       "map_frame": config.map_frame, "resolution": resolution,
                       "tile_size": tile_size})
    proc = subprocess.Popen([sys.executable, "-m", "mrmap.center.ros2_bridge_process", spec],
                            stdin=subprocess.PIPE)
    log.info("ros2 bridge: process %d", proc.pid)

    def close() -> None:
        try:
            proc.stdin.close()  # the child's signal to stop
        except OSError:
            pass
        try:
            proc.wait(STOP_WAIT_S)
        except subprocess.TimeoutExpired:
            proc.terminate()
            proc.wait(STOP_WAIT_S)

    close.pid = proc.pid
    return close


def run_bridge(spec: dict, stop: threading.Event) -> int:
    """The child's body: the bridge on its own session until `stop`; returns maps sent."""
    import zenoh

    config = Ros2BridgeConfig(fleet=spec["fleet"], domain=int(spec["domain"]),
                              map_frame=spec.get("map_frame", "map"))
    with zenoh.open(zenoh.Config.from_json5(spec["conf"])) as session:
        bridge = Ros2Bridge(session, config, float(spec["resolution"]), int(spec["tile_size"]))
        try:
            bridge.ask_for_map()
            bridge.run(stop)
        finally:
            bridge.close()
    return bridge.maps_sent


def main(argv: list[str]) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    stop = threading.Event()

    def watch_pipe() -> None:  # EOF: the center closed the pipe or died
        try:
            while sys.stdin.buffer.read(4096):
                pass
        finally:
            stop.set()

    threading.Thread(target=watch_pipe, name="center-pipe", daemon=True).start()
    for sig in (signal.SIGINT, signal.SIGTERM):  # Ctrl-C reaches the center's group too
        signal.signal(sig, lambda *_: stop.set())
    try:
        run_bridge(json.loads(argv[0]), stop)
    except Exception as e:  # noqa: BLE001 - one line: the center goes on without /map
        print(f"mrmap center: the ROS 2 bridge stopped: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
