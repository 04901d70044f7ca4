"""Each robot's map frames: the corrections the center's loop closer sent it, kept durably.

A robot starts in frame 0 (its known start). Correction g (1, 2, ...) maps frame g-1 to frame
g; `since_start[g]` maps frame 0 to frame g. A registration says in which frame its pose was
estimated (Registration.frame), so a registration still in flight when a correction went out
is moved into the newest frame by since_start[newest] (+) inverse(since_start[frame]) (+)
pose. The corrections are appended to `<out>/corrections.jsonl` (fsynced before the
correction is sent): a restarted center must read its write-ahead log's poses in the same
frames as the robots, who keep theirs across its restart.

The loop closer records a correction when it optimizes (`add(..., sent=False)`: registrations
arriving meanwhile are moved into it at once) but sends it only with the re-render that holds
its tiles, and a shutdown may skip that re-render (center/shutdown.py) or a kill may come
first; so the writer marks a correction sent (`mark_sent`, fsynced) just before it publishes
it, and a restarted center drops every correction recorded but never marked sent (and
rewrites the file without them): it rebuilds in the frames the robots are in, and its next
correction of a robot follows the last one that robot was sent.
"""

from __future__ import annotations

import json
import logging
import os
import threading
from pathlib import Path

from mrmap.protocol import se2

from .errors import CenterError
from .wal_segments import fsync_path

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

    def add(self, robot: str, transform, sent: bool = True) -> tuple[int, tuple]:
        """A new correction of a robot (frame G -> G+1): written down (durably, if a path
        is set) before anyone is told; returns (its generation, since_start). sent=False:
        it goes out later, and counts after a restart only once `mark_sent`."""
        with self._lock:
            return self._add(robot, tuple(float(v) for v in transform), sent)

    def mark_sent(self, generations: dict[str, int]) -> None:
        """Each robot's corrections up to its generation are about to be sent (written down
        durably first: a restarted center keeps them). One line for all of a re-render's
        robots: the writer thread calls this, and each line costs it an fsync."""
        if not generations:
            return
        with self._lock:
            self._append({"sent": {str(r): int(g) for r, g in sorted(generations.items())}})

    def _add(self, robot: str, transform: tuple, sent: bool) -> tuple[int, tuple]:
        chain = list(self._since.get(robot, [_IDENTITY]))
        since = se2.compose(transform, chain[-1])
        chain.append(since)
        self._since[robot] = chain  # a new list: a reader on another thread sees old or new
        generation = len(chain) - 1
        entry = {"robot": robot, "generation": generation, "transform": list(transform),
                 "since_start": list(since)}
        self._append(entry if sent else {**entry, "unsent": True})
        return generation, since

    def _append(self, entry: dict) -> None:
        if self._path is None:
            return
        try:
            self._path.parent.mkdir(parents=True, exist_ok=True)
            with open(self._path, "a") as f:
                f.write(json.dumps(entry) + "\n")
                f.flush()
                os.fsync(f.fileno())
        except OSError as e:
            raise CenterError(f"corrections file {self._path}: {e}") from e

    def as_dict(self) -> dict:
        """robot -> since_start of every frame, [[x, y, theta], ...] (frame 0 first)."""
        return {r: [list(p) for p in chain] for r, chain in sorted(self._since.items())}

    def _load(self) -> None:
        try:
            lines = self._path.read_text().splitlines()
        except OSError as e:
            raise CenterError(f"corrections file {self._path}: {e}") from e
        waiting: dict[str, list[tuple]] = {}  # per robot: recorded, not yet marked sent
        kept: list[dict] = []
        marks = 0
        for k, line in enumerate(lines):
            try:
                entry = json.loads(line)
                if "sent" in entry:  # corrections up to each robot's generation went out
                    sent = {str(r): int(g) for r, g in dict(entry["sent"]).items()}
                else:
                    robot = str(entry["robot"])
                    generation = int(entry["generation"])
                    since = tuple(float(v) for v in entry["since_start"])
            except (ValueError, KeyError, TypeError, AttributeError):
                log.warning("corrections file %s line %d: unreadable, ignored (a torn "
                            "last write)", self._path, k + 1)
                continue
            if "sent" in entry:
                marks += 1
                for robot, up_to in sent.items():
                    chain = self._since.setdefault(robot, [_IDENTITY])
                    wait = waiting.setdefault(robot, [])
                    while wait and wait[0][0] <= up_to:
                        chain.append(wait[0][1])
                        kept.append(wait.pop(0)[2])
                continue
            chain = self._since.setdefault(robot, [_IDENTITY])
            wait = waiting.setdefault(robot, [])
            if len(since) != 3 or generation != len(chain) + len(wait):
                continue
            if entry.get("unsent"):
                wait.append((generation, since, {key: value for key, value in entry.items()
                                                 if key != "unsent"}))
            else:
                chain.append(since)
                kept.append(entry)
        dropped = sum(len(w) for w in waiting.values())
        if dropped:
            log.warning("corrections file %s: %d correction(s) recorded but never sent (the "
                        "center stopped first) dropped", self._path, dropped)
        if dropped or marks:  # the file as it counts: entries only, none unsent
            self._rewrite(kept)

    def _rewrite(self, entries: list[dict]) -> None:
        """The file as the corrections that count, atomically (a new file, then renamed)."""
        tmp = self._path.with_name(self._path.name + ".tmp")
        try:
            with open(tmp, "w") as f:
                f.write("".join(json.dumps(e) + "\n" for e in entries))
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self._path)
            fsync_path(self._path.parent)
        except OSError as e:
            raise CenterError(f"corrections file {self._path}: {e}") from e

