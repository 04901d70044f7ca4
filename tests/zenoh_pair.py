"""Two real Zenoh peer sessions on loopback, and a bounded wait, for the viewer's tests."""

import contextlib
import time

import zenoh

from mrmap.deploy.distributed import free_port
from mrmap.protocol.endpoints import zenoh_config_json


def peer_sessions() -> tuple[zenoh.Session, zenoh.Session]:
    """(a, b): a listens on a free loopback port, b connects to it (multicast scouting off)."""
    port = free_port()
    a = zenoh.open(zenoh.Config.from_json5(zenoh_config_json(
        "peer", listen=[f"tcp/127.0.0.1:{port}"])))
    b = zenoh.open(zenoh.Config.from_json5(zenoh_config_json(
        "peer", connect=[f"tcp/127.0.0.1:{port}"], listen=["tcp/127.0.0.1:0"])))
    return a, b


def until(predicate, timeout_s: float = 10.0) -> bool:
    """Poll predicate every 50 ms until it holds (True) or timeout_s [s] passed (False)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return False


@contextlib.contextmanager
def recorder_on_peers(path=None):
    """(agent session, viewer session, recorder): a RawRecorder (fleet "default", id "rec1")
    on the viewer's session, a peer of the agent's, writing an MCAP at path (None: no file);
    the recorder, the file and both sessions closed after, in that order."""
    import foxglove

    from mrmap.deploy.viewer.raw_record import RawRecorder

    agent, viewer = peer_sessions()
    context = foxglove.Context()
    writer = foxglove.open_mcap(str(path), context=context) if path is not None else None
    recorder = RawRecorder(viewer, "default", context, "rec1")
    try:
        yield agent, viewer, recorder
    finally:
        recorder.close()
        if writer is not None:
            writer.close()
        viewer.close()
        agent.close()
