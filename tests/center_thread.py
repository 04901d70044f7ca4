"""A center (center.server.run_center) on a thread of the test's process, listening on a
loopback port: for tests that drive it with their own Zenoh sessions."""

from __future__ import annotations

import threading

from mrmap.center.config import CenterConfig
from mrmap.center.server import run_center
from mrmap.protocol.endpoints import zenoh_config_json


class CenterThread:
    """run_center(config) on a daemon thread; `close()` stops it and re-raises nothing but
    asserts it stopped cleanly. `result`: what run_center returned."""

    def __init__(self, config: CenterConfig, port: int):
        self.stop = threading.Event()
        self.result = None
        self.error = None
        conf = zenoh_config_json("peer", listen=[f"tcp/127.0.0.1:{port}"])

        def body():
            try:
                self.result = run_center(conf, config, self.stop)
            except BaseException as e:  # noqa: BLE001 - the test reports it
                self.error = e

        self.thread = threading.Thread(target=body, daemon=True)
        self.thread.start()

    def close(self, timeout_s: float = 120.0) -> None:
        self.stop.set()
        self.thread.join(timeout_s)
        assert not self.thread.is_alive(), "the center did not stop"
        assert self.error is None, self.error
