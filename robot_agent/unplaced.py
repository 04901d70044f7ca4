"""An agent whose robot's start is unknown (`mrmap agent --unknown-start`; the center's
roster has no initial pose for it, center/joining.py).

It starts at (0, 0, 0) in its own frame and installs no center tile until it is placed: the
shared map's tiles are drawn in the shared frame, so its replica holds only its own
registrations (its private map, the one the center keeps for it). The center's placement
comes as its first correction (generation 1, shared <- own): applied at once (no re-rendered
tiles to wait for: the replica has none), then the replica is cleared, its own
registrations moved into the shared frame (replica.restart_in_frame) and the whole shared
map queried; from there the agent is any agent.

Restarted: a source whose odometry runs on (a driver's, a log) resumes from the center's last
registration as any robot does, in that registration's frame (placed when it is >= 1). The
in-process simulator restarts its body at its start, the own frame's origin, whose pose in
the shared frame this agent does not know: it starts afresh there (no resume), and the
center, seeing a new boot of a placed robot register in frame 0, sends it its placement
again (center/joining.py).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import replace

log = logging.getLogger("mrmap.agent")

OWN_FRAME_START = (0.0, 0.0, 0.0)  # [m, m, rad] an unknown-start robot's first pose
_ANY_VERSION = 1 << 62  # a correction is due whatever the replica holds


class UnplacedStart:
    """Whether the agent's robot is placed yet; `placed_by` handles its first correction.
    requery(): the whole shared map queried into the replica and installed."""

    def __init__(self, requery: Callable[[], None]):
        self._requery = requery
        self.placed = False
        self.placed_at_scan: int | None = None

    def installs_tiles(self) -> bool:
        """Center tiles go into the replica only once placed."""
        return self.placed

    def due_version(self, newest_map_version: int) -> int:
        """The map version CorrectionInbox.apply_due is told the replica holds: unplaced,
        any (the placement applies at once)."""
        return newest_map_version if self.placed else _ANY_VERSION

    def placed_by(self, frame: int, replica, transform, scan_index: int) -> bool:
        """After a correction moved the tracker into `frame`: the first one places the robot
        (transform: shared <- own); True when it did."""
        if self.placed or frame < 1:
            return False
        replica.restart_in_frame(transform)
        self._requery()
        self.placed = True
        self.placed_at_scan = int(scan_index)
        log.info("robot placed into the shared map at scan %d: (%.3f m, %.3f m, %.4f rad)",
                 scan_index, *transform)
        return True

    @staticmethod
    def resume_rule(config, odometry_survives_restart: bool):
        """The agent config for a restart (see the module docstring): no resume when the
        source restarts at the own frame's origin."""
        if odometry_survives_restart or not config.resume:
            return config
        return replace(config, resume=False)

    @staticmethod
    def placed_before(resume_from) -> bool:
        """Resuming from a registration made after the placement (frame >= 1)."""
        return resume_from is not None and int(resume_from.frame) >= 1
