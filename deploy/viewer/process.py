"""`run_viewer`: the viewer's process body, a client of the fleet like an agent.

It opens one Zenoh session, subscribes (deploy.viewer.fleet), and serves what it sees to
the built-in page (deploy.viewer.web) and, when asked, to Foxglove (deploy.viewer.foxglove)
and an MCAP file. Its loop drains the tile channel every DRAIN_PERIOD_S and the pose and
registration channels every ROBOTS_DRAIN_PERIOD_S until `stop`, and tells the page at once
when tiles changed.
`lower_priority` is for the command that runs it as its own process: a viewer must never
take an agent's turn on the CPU.
"""

from __future__ import annotations

import logging
import os
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import zenoh

from .fleet import POSES_FROM_REGISTRATIONS, POSES_STREAM, FleetSubscriptions
from .foxglove_out import FoxgloveOutputs
from .idle_policy import is_zenoh_runtime_thread, use_idle_policy
from .raw_record import RawRecorder
from .state import ViewState
from .web import PageServer

log = logging.getLogger("mrmap.viewer")

# a quiet tile reaches the page within this, a busy one within fleet.TILE_MIN_INTERVAL_S
# more (target 0.5 s); the decode rate is bounded by that interval, not by this period
DRAIN_PERIOD_S = 0.03
# poses and scans are drained (each robot's newest decoded) at most this often: the page's
# JSON state and Foxglove's transforms go at 10 Hz, and a drain decodes 12 poses at 12 robots
ROBOTS_DRAIN_PERIOD_S = 0.1
# the viewer's process niceness: CFS then gives an agent ~9x its weight on a busy machine
DEFAULT_NICE = 10


def lower_thread_priority(increment: int) -> int | None:
    """Raise the calling thread's niceness by `increment` (Linux: a thread's own; threads
    it starts inherit it); returns its niceness now, None where threads have none."""
    if not sys.platform.startswith("linux") or increment <= 0:
        return None
    tid = threading.get_native_id()
    try:
        os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + increment)
        return os.getpriority(os.PRIO_PROCESS, tid)
    except OSError as e:
        log.warning("could not lower the viewer outputs' priority: %s", e)
        return None


def on_lowered_thread(increment: int, make):
    """make() on a thread of its own at `increment` more niceness (lower_thread_priority),
    so that every thread it starts (the Foxglove bridge, the recorder, the SDK's server and
    MCAP threads) runs niced; returns make()'s result or raises its exception."""
    if increment <= 0:
        return make()
    result: dict = {}

    def body() -> None:
        lower_thread_priority(increment)
        try:
            result["value"] = make()
        except BaseException as e:  # noqa: BLE001 - raised again on the caller's thread
            result["error"] = e

    thread = threading.Thread(target=body, name="viewer-outputs-start")
    thread.start()
    thread.join()
    if "error" in result:
        raise result["error"]
    return result["value"]


def lower_priority(increment: int = DEFAULT_NICE) -> int:
    """Raise this process's niceness by `increment` (0: leave it); returns the niceness now.
    Only for a viewer or recorder process of its own (it nices the whole process)."""
    if increment <= 0 or not hasattr(os, "nice"):
        return os.nice(0) if hasattr(os, "nice") else 0
    try:
        return os.nice(increment)
    except OSError as e:  # not allowed here: run as it is
        log.warning("could not lower the viewer's priority: %s", e)
        return os.nice(0)


@dataclass(frozen=True)
class ViewerConfig:
    fleet: str = "default"
    level: int = 0  # the map level shown (0: finest)
    http: tuple[str, int] | None = ("127.0.0.1", 8080)
    foxglove: tuple[str, int] | None = None
    record: Path | None = None
    viewer_id: str | None = None
    # the mapping preset the fleet runs (mapping.presets), written into a recording's
    # metadata for `mrmap replay FILE.mcap`; None: not known, not written
    preset: str | None = None
    mapping_config: str | None = None  # the resolved MappingConfig (JSON), when known
    # Foxglove and the recording at this much more niceness than the tile -> page path
    # (the drain loop, the page's thread, Zenoh's): on a saturated machine the page keeps
    # its turns while the outputs that can wait give theirs up
    outputs_nice: int = 0
    # every Python thread under SCHED_IDLE (idle_policy), Zenoh's own at the niceness: the
    # commands' --sched idle (their default); False for a viewer run inside another process
    idle_policy: bool = False
    # fleet.POSE_SOURCES: the robots' poses from their pose stream or their registrations
    poses: str = POSES_FROM_REGISTRATIONS
    # the finest tiles on the agents' keys, every version (`--agents-tiles`, for benchmarks)
    agents_tiles: bool = False


@dataclass
class ViewerAddresses:
    """Where the viewer serves (ports resolved when 0 was asked)."""

    http_url: str | None = None
    foxglove_url: str | None = None


def run_viewer(conf_json5: str, config: ViewerConfig, stop: threading.Event,
               on_ready=None, state: ViewState | None = None) -> ViewState:
    """Serve until `stop` is set; on_ready(ViewerAddresses) once every server is up.
    state: the ViewState to fill (a benchmark's, to watch it; None: a new one). Returns the
    final state."""
    state = ViewState(config.level) if state is None else state
    page = foxglove = raw = None
    with zenoh.open(zenoh.Config.from_json5(conf_json5)) as session:
        # a recording asks for no pose stream: its /pose and /truth come with the raw frames
        # (raw_record), and its Foxglove topics show the poses the page shows (decision 0013)
        fleet = FleetSubscriptions(session, config.fleet, state, config.viewer_id,
                                   pose_stream=config.poses == POSES_STREAM,
                                   agents_tiles=config.agents_tiles)
        if config.idle_policy:
            # after the session is up, so Zenoh's threads keep the process's niceness;
            # before the page's, Foxglove's and the recorder's threads, which inherit it
            use_idle_policy(keep=is_zenoh_runtime_thread)
        try:
            addresses = ViewerAddresses()
            if config.http is not None:
                page = PageServer(state, *config.http)
                page.start()
                addresses.http_url = page.url
            if config.foxglove is not None or config.record is not None:
                metadata = {k: v for k, v in (("preset", config.preset),
                                              ("mapping_config", config.mapping_config)) if v}
                foxglove = on_lowered_thread(config.outputs_nice, lambda: FoxgloveOutputs(
                    state, config.foxglove, config.record, metadata))
                addresses.foxglove_url = foxglove.url
                if config.record is not None:
                    raw = on_lowered_thread(config.outputs_nice, lambda: RawRecorder(
                        session, config.fleet, foxglove.context, fleet.viewer_id))
            if on_ready is not None:
                on_ready(addresses)
            robots_due = 0.0  # monotonic [s]
            while not stop.is_set():
                if time.monotonic() >= robots_due:
                    robots_due = time.monotonic() + ROBOTS_DRAIN_PERIOD_S
                    fleet.drain_small()
                    fleet.drain_poses()
                    fleet.drain_scans()
                if fleet.drain_tiles() and page is not None:
                    page.notify()
                stop.wait(DRAIN_PERIOD_S)
        finally:  # the recording first: a slow page must not keep the MCAP file open
            if raw is not None:
                raw.close()
            if foxglove is not None:
                foxglove.close()
            if page is not None:
                page.close()
            fleet.close()
    return state
