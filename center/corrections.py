"""Each robot's map frames: the corrections the center's loop closer sent it, kept durably.

A robot starts in frame 0 (its known start). Correction g (1, 2, ...) maps frame g-1 to frame
g; `since_start[g]` maps frame 0 to frame g. A registration says in which frame its pose was
estimated (Registration.frame), so a registration still in flight when a correction went out
is moved into the newest frame by since_start[newest] (+) inverse(since_start[frame]) (+)
pose. The corrections are appended to `<out>/corrections.jsonl` (fsynced before the
correction is sent): a restarted center must read its write-ahead log's poses in the same
frames as the robots, who keep theirs across its restart.
"""

from __future__ import annotations

import json
import logging
import os
import threading
from pathlib import Path

from mrmap.protocol import se2

from .errors import CenterError

log = logging.getLogger("mrmap.center")

CORRECTIONS_NAME = "corrections.jsonl"
_IDENTITY = (0.0, 0.0, 0.0)


class FrameBook:
    """Per robot since_start[0..G] (G: its newest frame). The loop closer's thread adds and
    reads; the writer adds a robot's placement (center/joining.py), so `add` holds a lock;
    `path` None: kept in memory only."""

    def __init__(self, path: Path | None = None):
        self._path = Path(path) if path is not None else None
        self._lock = threading.Lock()
        self._since: dict[str, list[tuple]] = {}
        if self._path is not None and self._path.exists():
            self._load()

    def generation(self, robot: str) -> int:
        """The robot's newest frame (0: never corrected)."""
        return len(self._since.get(robot, [_IDENTITY])) - 1

    def since_start(self, robot: str, frame: int | None = None) -> tuple:
        """The transform frame 0 -> `frame` (None: the newest) of a robot."""
        chain = self._since.get(robot, [_IDENTITY])
        return chain[-1 if frame is None else frame]

    def to_newest(self, robot: str, pose, frame: int) -> tuple:
        """A pose (x [m], y [m], theta [rad]) estimated in `frame` moved into the robot's
        newest frame. A frame newer than any known (a robot ahead of a center that lost its
        corrections file) is taken as the newest: nothing better is known."""
        g = self.generation(robot)
        pose = tuple(float(v) for v in pose)
        if frame >= g:
            if frame > g:
                log.warning("robot %s: a registration in frame %d, the newest known is %d",
                            robot, frame, g)
            return pose
        chain = self._since[robot]
        return se2.compose(chain[g], se2.compose(se2.inverse(chain[frame]), pose))

    def to_start(self, robot: str, pose, frame: int) -> tuple:
        """A pose estimated in `frame` moved into the robot's frame 0 (a frame newer than
        any known: taken as the newest)."""
        chain = self._since.get(robot, [_IDENTITY])
        since = chain[min(int(frame), len(chain) - 1)]
        return se2.compose(se2.inverse(since), tuple(float(v) for v in pose))

    def add(self, robot: str, transform) -> tuple[int, tuple]:
        """A new correction of a robot (frame G -> G+1): written down (durably, if a path
        is set) before anyone is told; returns (its generation, since_start)."""
        with self._lock:
            return self._add(robot, tuple(float(v) for v in transform))

    def _add(self, robot: str, transform: tuple) -> tuple[int, tuple]:
        chain = list(self._since.get(robot, [_IDENTITY]))
        since = se2.compose(transform, chain[-1])
        chain.append(since)
        self._since[robot] = chain  # a new list: a reader on another thread sees old or new
        generation = len(chain) - 1
        if self._path is not None:
            line = json.dumps({"robot": robot, "generation": generation,
                               "transform": list(transform), "since_start": list(since)})
            try:
                self._path.parent.mkdir(parents=True, exist_ok=True)
                with open(self._path, "a") as f:
                    f.write(line + "\n")
                    f.flush()
                    os.fsync(f.fileno())
            except OSError as e:
                raise CenterError(f"corrections file {self._path}: {e}") from e
        return generation, since

    def as_dict(self) -> dict:
        """robot -> since_start of every frame, [[x, y, theta], ...] (frame 0 first)."""
        return {r: [list(p) for p in chain] for r, chain in sorted(self._since.items())}

    def _load(self) -> None:
        try:
            lines = self._path.read_text().splitlines()
        except OSError as e:
            raise CenterError(f"corrections file {self._path}: {e}") from e
        for k, line in enumerate(lines):
            try:
                entry = json.loads(line)
                robot, generation = str(entry["robot"]), int(entry["generation"])
                since = tuple(float(v) for v in entry["since_start"])
            except (ValueError, KeyError, TypeError):
                log.warning("corrections file %s line %d: unreadable, ignored (a torn "
                            "last write)", self._path, k + 1)
                continue
            chain = self._since.setdefault(robot, [_IDENTITY])
            if generation == len(chain) and len(since) == 3:
                chain.append(since)
