"""The agent's side of the center's loop closure: robot/<id>/correction moves its map frame.

A Correction (protocol.messages) arrives on a Zenoh thread and is queued; the matching
thread applies it between scans (`apply_due`): the tracker moves into the new frame
(RobotTracker.reframe) and every later registration says it is in that frame
(Registration.frame). It is applied once the replica holds a tile of the map version it
applies from (the center's re-rendered tiles: matched against the old-frame tiles, the
corrected pose would be pulled back), or HOLD_S after it came, whichever is first. A
correction that skips frames (one lost) is applied through since_start.
"""

from __future__ import annotations

import logging
import queue
import time

from mrmap.protocol import keys
from mrmap.protocol.codec import decode_for_key
from mrmap.protocol.errors import DecodeError
from mrmap.protocol.messages import Correction
from mrmap.protocol.se2 import compose, inverse

log = logging.getLogger("mrmap.agent")

HOLD_S = 1.0  # [s] the longest a correction waits for the re-rendered tiles


class CorrectionInbox:
    """The robot's corrections: subscribed on `session`, applied by `apply_due`.
    frame: the map frame the tracker is in (0: its start frame, or `frame` when resuming
    from a registration made in that frame); applied: [scan index, generation] per
    correction applied (agent summary: which live poses are in which frame)."""

    def __init__(self, session, fleet: str, robot_id: str, frame: int = 0):
        self._robot_id = robot_id
        self._queue: queue.Queue = queue.Queue()
        self.frame = int(frame)
        self._since_start = (0.0, 0.0, 0.0) if self.frame == 0 else None  # None: unknown
        self._pending: Correction | None = None
        self._pending_at = 0.0
        self.applied: list[list[int]] = []
        self._sub = session.declare_subscriber(keys.correction_key(fleet, robot_id),
                                               self._on_sample)

    @property
    def since_start(self):
        """The transform frame 0 -> the tracker's frame (None: unknown, a resumed agent)."""
        return self._since_start

    def resume_in(self, frame: int) -> None:
        """The tracker resumes from a registration made in `frame` (a restarted agent)."""
        self.frame = int(frame)
        self._since_start = (0.0, 0.0, 0.0) if self.frame == 0 else None

    def _on_sample(self, sample) -> None:
        try:
            _, msg = decode_for_key(str(sample.key_expr), sample.payload.to_bytes())
        except DecodeError as e:
            log.warning("robot %s: refused a correction: %s", self._robot_id, e)
            return
        self._queue.put(msg)

    def apply_due(self, tracker, newest_map_version: int, scan_index: int,
                  now: float | None = None) -> bool:
        """Move the tracker into the newest frame received, if due (see the module
        docstring); True when it did."""
        now = time.monotonic() if now is None else now
        while not self._queue.empty():  # (the usual frame: nothing, no Empty raised)
            try:
                c = self._queue.get_nowait()
            except queue.Empty:
                break
            if c.generation > max(self.frame, self._pending.generation if self._pending
                                  else 0):
                self._pending, self._pending_at = c, now
        c = self._pending
        if c is None or tracker is None:
            return False
        if newest_map_version < c.map_version and now - self._pending_at < HOLD_S:
            return False
        if c.generation == self.frame + 1 or self._since_start is None:
            step = c.transform
        else:  # one or more lost: from ours through frame 0 to the newest
            step = compose(c.since_start, inverse(self._since_start))
        tracker.reframe(step)
        self.frame, self._since_start, self._pending = c.generation, c.since_start, None
        self.applied.append([int(scan_index), int(c.generation)])
        log.info("robot %s: moved into map frame %d (%.3f m, %.4f rad)", self._robot_id,
                 c.generation, (step[0] ** 2 + step[1] ** 2) ** 0.5, step[2])
        return True

    def close(self) -> None:
        self._sub.undeclare()
