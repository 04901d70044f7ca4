"""A center writer's path run once on scratch state: the "warmed" variant of
bench.writer_first_batches (not in the center: measured, it does not make a fresh center's
first batches cheaper; docs/results.md, session 11).

`warm_writer_path` drives a MapWriter of its own (its own empty TileStore, ledger, counters,
a link that publishes nothing, a write-ahead log in a temporary folder deleted afterwards)
through a few batches of stand-in registrations: RegisterScan's batch kernel with real tile
allocations on every level, the coalescer, each tile's encode, the WAL's append, the acks'
encode. Nothing of it reaches a map, a WAL or the network.
"""

from __future__ import annotations

import queue
import tempfile
import threading
import time

from mrmap.center.config import CenterConfig
from mrmap.center.intake import QueuedRegistration
from mrmap.center.ledger import RegistrationLedger
from mrmap.center.stage_clock import StageClock
from mrmap.center.stats import CenterCounters
from mrmap.center.wal import CenterWal, LastRegistrations
from mrmap.center.writer import MapWriter, TileCache
from mrmap.mapping.grid import TileStore
from mrmap.mapping.warm_up import stand_in_scan
from mrmap.protocol.geometry import TileGeometry
from mrmap.protocol.messages import Registration

# stand-in registrations: (x, y) [m] of each, in batches; 10 m apart, so each allocates
# tiles of its own on every level, as a fleet's first scans on an empty map do
_POSES = ((0.0, 0.0), (10.0, 0.0), (0.0, 10.0), (10.0, 10.0), (20.0, 0.0), (0.0, 20.0))
_BATCHES = ((0,), (1, 2), (3, 4, 5))
_WARM_ROBOT = "warm-up"  # a robot id no roster holds (the registrations never leave here)
WARM_TIMEOUT_S = 60.0  # [s] the scratch writer's drain, bounded (a few ms when warm)


class _NoLink:
    """A CenterLink that publishes nothing (counts what it was given)."""

    def __init__(self):
        self.tiles = 0
        self.acks = 0

    def publish_tile(self, tile, payload: bytes) -> None:
        self.tiles += 1

    def publish_ack(self, robot_id: str, payload: bytes) -> None:
        self.acks += 1

    def publish_stats(self, payload: bytes) -> None:
        pass

    def publish_meta(self, payload: bytes) -> None:
        pass


def warm_writer_path(config: CenterConfig) -> dict:
    """Run a scratch MapWriter's thread over the stand-in batches (module docstring) and
    stop it; returns what it did ({"applied", "tiles", "acks"}). Raises what the writer
    raised, so a broken writer path shows at start-up, not at the first registration."""
    g = config.grid
    scan = stand_in_scan()
    with tempfile.TemporaryDirectory(prefix="mrmap_writer_warm_") as scratch:
        # its records framed and written as the center's are; no fsync (the disk's time, not
        # a first call: it would only delay the center's start)
        wal = CenterWal(scratch, fsync=False)
        wal.recover()  # opens its first segment, as the center's does
        inbox: queue.Queue = queue.Queue()
        ledger = RegistrationLedger()
        link = _NoLink()
        writer = MapWriter(TileStore(TileGeometry(g.resolution, g.levels, g.tile_size)),
                           config.register, inbox, ledger, CenterCounters(), link,
                           TileCache(), 0.0, 3600.0, None, 0.0, wal=wal,
                           last=LastRegistrations())
        writer.stage_clock = StageClock()
        stop = threading.Event()
        thread = threading.Thread(target=writer.run, args=(stop,), name="center-writer-warm",
                                  daemon=True)
        thread.start()
        try:
            seq = 0
            deadline = time.monotonic() + WARM_TIMEOUT_S
            for batch in _BATCHES:  # one batch at a time: one scan, then several at once
                for k in batch:
                    x, y = _POSES[k]
                    reg = Registration(_WARM_ROBOT, "0" * 32, seq, float(seq), (x, y, 0.0),
                                       (x, y, 0.0), scan)
                    ledger.admit(reg.robot_id, reg.boot_id, reg.seq)
                    inbox.put(QueuedRegistration(reg, 0.0))
                    seq += 1
                while writer.applied < seq and thread.is_alive() and \
                        time.monotonic() < deadline:
                    time.sleep(0.001)
        finally:
            stop.set()  # the writer drains its queue, then returns
            thread.join(WARM_TIMEOUT_S)
            wal.close()
    if writer.error is not None:
        raise writer.error
    return {"applied": writer.applied, "tiles": link.tiles, "acks": link.acks}
