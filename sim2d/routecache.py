"""A disk memo of generated robot specs, so that planning routes (A* over the world, seconds
for a dozen robots) happens once per (world, seed), not in every process of a run.

The key hashes what the plan depends on: the world's geometry, given robots and known area,
the seed, and the source text of the planner (routes.py, gridtools.py), so any change to
the planning code or its constants invalidates old entries. An entry holds the specs of
robots r0..r{m-1}; robot k's spec never depends on how many robots follow, so a request
for n <= m robots is the entry's first n. Entries are written atomically (temp file +
rename), so processes starting together at worst plan twice and never read half a file.

Location: $MRMAP_CACHE_DIR, else $XDG_CACHE_HOME/mrmap, else ~/.cache/mrmap; a folder that
cannot be written only costs the re-planning. MRMAP_CACHE_DIR=off disables the memo.
"""

from __future__ import annotations

import hashlib
import logging
import os
import tempfile
from pathlib import Path

import numpy as np

log = logging.getLogger("mrmap.sim2d")

_PLANNER_SOURCES = ("routes.py", "gridtools.py")


def cache_dir() -> Path | None:
    """The folder of the route memo, or None when disabled (MRMAP_CACHE_DIR=off)."""
    explicit = os.environ.get("MRMAP_CACHE_DIR")
    if explicit:
        return None if explicit.lower() == "off" else Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "mrmap"


def routes_key(world, seed: int) -> str:
    """Hex digest of everything a generated fleet depends on."""
    h = hashlib.sha256()
    here = Path(__file__).resolve().parent
    for name in _PLANNER_SOURCES:
        h.update((here / name).read_bytes())
    h.update(repr((world.bounds, int(seed) & 0xFFFFFFFF)).encode())
    for poly in world.solids:
        h.update(np.ascontiguousarray(poly, dtype=np.float64).tobytes())
        h.update(b"|")
    h.update(np.ascontiguousarray(world.thin, dtype=np.float64).tobytes())
    for spec in world.robots:
        h.update(repr((spec.robot_id, tuple(spec.start_pose))).encode())
        h.update(np.ascontiguousarray(spec.route, dtype=np.float64).tobytes())
    if world.known is not None:
        h.update(repr((world.known.resolution, tuple(world.known.origin))).encode())
        h.update(np.ascontiguousarray(world.known.trinary).tobytes())
    return h.hexdigest()[:32]


def load_specs(world, seed: int, n: int) -> list | None:
    """The memoised specs r0..r{n-1} of (world, seed), or None if there are fewer."""
    folder = cache_dir()
    if folder is None:
        return None
    path = folder / f"routes-{routes_key(world, seed)}.npz"
    try:
        with np.load(path, allow_pickle=False) as z:
            ids, starts, lengths, points = z["ids"], z["starts"], z["lengths"], z["points"]
    except (OSError, KeyError, ValueError) as e:
        if path.exists():
            log.warning("route memo %s unreadable (%s); planning again", path, e)
        return None
    if len(ids) < n:
        return None
    from .world import RobotSpec

    ends = np.cumsum(lengths)
    specs = []
    for k in range(n):
        route = points[ends[k] - lengths[k]:ends[k]].copy()
        specs.append(RobotSpec(str(ids[k]), tuple(float(v) for v in starts[k]), route))
    return specs


def store_specs(world, seed: int, specs: list) -> None:
    """Memoise specs r0..r{m-1} (kept only if more than the entry already holds)."""
    folder = cache_dir()
    if folder is None or not specs:
        return
    path = folder / f"routes-{routes_key(world, seed)}.npz"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with np.load(path, allow_pickle=False) as z:
            if len(z["ids"]) >= len(specs):
                return
    except (OSError, KeyError, ValueError):
        pass
    routes = [np.asarray(s.route, dtype=np.float64).reshape(-1, 2) for s in specs]
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".routes-", suffix=".npz")
        with os.fdopen(fd, "wb") as f:
            np.savez(f, ids=np.array([s.robot_id for s in specs]),
                     starts=np.array([s.start_pose for s in specs], dtype=np.float64),
                     lengths=np.array([len(r) for r in routes], dtype=np.int64),
                     points=np.concatenate(routes, axis=0))
        os.chmod(tmp, 0o644)  # mkstemp's 0600 would hide the memo from other users
        os.replace(tmp, path)
    except OSError as e:
        log.debug("route memo not written to %s: %s", folder, e)
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
