"""Compile numba's kernels once, in the demo's own process, before the center and the agents
start: they then load them from numba's on-disk cache instead of compiling the same kernels
in every process at once (a fresh clone's first `mrmap demo`: four processes compiling on
two cores printed nothing for 43 s). The route memo (sim2d.routecache) is filled on the way.

"compiling kernels, first run only" is said only when numba really compiles (its
`numba:compile` event fires on a cache miss only), and once every kernel is in the cache a
marker (`kernels_cached`) lets the next demo start its children at once, without loading the
kernels in its own process first.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from mrmap.deploy.demo_options import DemoOptions

FIRST_RUN_NOTE = ("compiling kernels, first run only (a minute or more on 2 cores; later runs "
                  "load them in seconds)")
# the package folders whose sources hold (or feed) the kernels the demo's processes run
_KERNEL_PACKAGES = ("protocol", "mapping", "sim2d", "center", "robot_agent")
_PACKAGE_ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class KernelsReady:
    """What prepare_kernels did: seconds it took, kernels numba compiled (0: all loaded from
    its cache)."""

    took_s: float
    compiled: int


STILL_COMPILING_PERIOD_S = 20.0  # a line at most this often while compiling: not hung


class CompileWatch:
    """While inside: counts numba's compilations (cache misses; a kernel loaded from the cache
    is none), calls on_first_compile() once, when the first one starts, and from then on
    on_progress(compiled so far, seconds since) every period_s [s] from a thread of its own
    (one kernel can take minutes), until the block ends."""

    def __init__(self, on_first_compile: Callable[[], None] = lambda: None,
                 on_progress: Callable[[int, float], None] | None = None,
                 period_s: float = STILL_COMPILING_PERIOD_S):
        self.compiled = 0
        self._on_first, self._on_progress, self._period_s = on_first_compile, on_progress, period_s
        self._stop = threading.Event()
        self._ticker: threading.Thread | None = None
        self._installed = None
        self._paused = False

    @contextlib.contextmanager
    def paused(self) -> Iterator[None]:
        """While inside, compile events are not counted: a probe refused by
        protocol.kernel_probe.cache_only starts one (and compiles nothing)."""
        self._paused = True
        try:
            yield
        finally:
            self._paused = False

    def _started(self) -> None:
        if self._paused:
            return
        self.compiled += 1
        if self.compiled == 1:
            self._on_first()
            if self._on_progress is not None:
                self._ticker = threading.Thread(target=self._tick, args=(time.monotonic(),),
                                                name="compile-progress", daemon=True)
                self._ticker.start()

    def _tick(self, t0: float) -> None:
        while not self._stop.wait(self._period_s):
            self._on_progress(self.compiled, time.monotonic() - t0)

    def __enter__(self) -> CompileWatch:
        from numba.core import event

        watch = self

        class _Listener(event.Listener):
            def on_start(self, _event) -> None:
                watch._started()

            def on_end(self, _event) -> None:
                pass

        self._installed = event.install_listener("numba:compile", _Listener())
        self._installed.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self._installed.__exit__(*exc)
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join()


def prepare_kernels(opts: DemoOptions, mapping, say: Callable[[str], None],
                    fleet_bodies: bool = True, center: bool = True,
                    sim_helper: bool = False,
                    center_running: Callable[[], bool] = lambda: True) -> KernelsReady:
    """Compile (or load) the kernels the center and an agent of this demo run: RegisterScan's
    batch kernel, the matcher's, the replica's paths and the lidar caster. `say` gets
    FIRST_RUN_NOTE when the first kernel has to be compiled and, then, one line when all are
    ready (nothing when every kernel came from the cache). fleet_bodies: as the agents will
    simulate (the whole fleet's routes are then planned and memoized here). center: the
    center's kernels too (False: a center already started compiles its own meanwhile, on the
    other core; RegisterScan is then not compiled here but loaded once that center has put it
    in the cache, while center_running() says it is still there). sim_helper: at the first
    compile (a cold cache), the simulation's kernels go to a helper process
    (deploy.kernel_helper) while this one compiles the matcher's.
    Marks the cache complete for `kernels_cached`."""
    from mrmap.center.config import CenterConfig
    from mrmap.center.server import warm_up as warm_center
    from mrmap.mapping.matching import MatcherKind
    from mrmap.mapping.warm_up import stand_in_scan, warm_kernels, warm_tracker
    from mrmap.protocol.startup_marks import mark
    from mrmap.robot_agent.agent import _warm_replica
    from mrmap.robot_agent.config import AgentConfig

    from .kernel_helper import start_helper, warm_sim_kernels

    t0 = time.monotonic()
    helpers: list = []  # the helper process, started at the first compile

    def first_compile() -> None:
        say(f"[demo] {FIRST_RUN_NOTE}")
        if sim_helper:
            helpers.append(start_helper(opts, fleet_bodies))

    def still(compiled: int, seconds: float) -> None:
        say(f"[demo] still compiling kernels: {compiled} so far, {seconds:.0f} s")

    try:
        with CompileWatch(first_compile, still) as watch:
            # the matcher's kernels on a stand-in scan: they depend on the ranges' dtype, not
            # on the sensor (robot_agent.agent.warm_up)
            if center:  # RegisterScan's batch form, then its single form loaded from it
                warm_center(CenterConfig(grid=mapping.grid, register=mapping.register))
                warm_kernels(mapping, stand_in_scan(), MatcherKind(opts.matcher),
                             opts.use_odometry, batch=False)
            else:
                warm_tracker(mapping, stand_in_scan(), MatcherKind(opts.matcher),
                             opts.use_odometry)
            mark("matcher_kernels")
            if not center:
                with watch.paused():
                    if _center_register_loaded(mapping, center_running):
                        mark("center_kernels")
            if helpers and _helper_done(helpers[0], say):
                mark("helper_done")
                # the replica's other paths: RegisterScan, by now loaded from the center's
                _warm_replica(AgentConfig(robot_id="r0", world=opts.world,
                                          fleet_size=opts.robots, mapping=mapping),
                              stand_in_scan())
            else:
                warm_sim_kernels(opts, fleet_bodies)
    finally:
        for helper in helpers:  # an interrupted demo leaves no helper behind
            if helper.poll() is None:
                helper.kill()
                helper.communicate()
    took = time.monotonic() - t0
    mark("kernels_ready")
    if watch.compiled:
        say(f"[demo] kernels ready in {took:.0f} s ({watch.compiled} compiled)")
    mark_cached(opts, mapping)
    return KernelsReady(took, watch.compiled)


def _center_register_loaded(mapping, center_running: Callable[[], bool]) -> bool:
    """Wait for the center's RegisterScan in numba's cache (the center compiles it at its
    start) and load it: True; False, compiling nothing, if the center ends first. Why: this
    process, done with the matcher first, compiled the same 15 CPU s kernel beside it."""
    from mrmap.mapping.grid import TileStore
    from mrmap.mapping.register import register_scan
    from mrmap.mapping.warm_up import stand_in_scan, writable
    from mrmap.protocol.geometry import TileGeometry
    from mrmap.protocol.kernel_probe import load_when_cached

    g = mapping.grid

    def register_once() -> None:  # the single-scan form, as an agent's replica registers
        register_scan(TileStore(TileGeometry(g.resolution, g.levels, g.tile_size)),
                      (0.0, 0.0, 0.0), writable(stand_in_scan()), mapping.register)

    return load_when_cached(register_once, center_running)


HELPER_TIMEOUT_S = 900.0  # a helper not done by then is stopped; the demo compiles its part


def _helper_done(helper, say: Callable[[str], None]) -> bool:
    """Wait for the helper; True when it compiled its part (else why, said once)."""
    import subprocess

    try:
        _out, err = helper.communicate(timeout=HELPER_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        helper.kill()
        helper.communicate()
        say(f"[demo] the simulation's kernels took over {HELPER_TIMEOUT_S:.0f} s in a helper; "
            "compiling them here")
        return False
    if helper.returncode != 0:
        why = (err or "").strip().splitlines()[-1:] or [f"exit {helper.returncode}"]
        say(f"[demo] the simulation's kernels did not compile in a helper ({why[0]}); "
            "compiling them here")
        return False
    return True


def kernels_cached(opts: DemoOptions, mapping) -> bool:
    """Whether a prepare_kernels of this demo's kernels ran to its end against this cache
    (same numba, Python and sources, and every cache index file it saw still there): the
    children can then load every kernel themselves and the demo's own process need not.
    Index files written since (the center compiles its loop-closure search after its first
    registration) do not unmark it: they add kernels, they take none away."""
    marker = _marker(opts, mapping)
    if marker is None:
        return False
    try:
        listed = marker.read_text().splitlines()
    except OSError:
        return False
    return bool(listed) and all(os.path.exists(path) for path in listed)


def mark_cached(opts: DemoOptions, mapping) -> None:
    """Remember that this demo's kernels are all in the cache as it is now (the marker
    lists numba's index files)."""
    marker = _marker(opts, mapping)
    index_files = _cache_index_files()
    if marker is None or not index_files:
        return
    try:
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.write_text("".join(f"{path}\n" for path in index_files))
    except OSError:
        pass  # an unwritable cache folder only costs the parent's load next time


def _marker(opts: DemoOptions, mapping) -> Path | None:
    from mrmap.sim2d.routecache import cache_dir

    folder = cache_dir()
    if folder is None:
        return None
    from importlib.metadata import version  # not `import numba`: the demo starts its
    # children before its own process imports numba (if it does at all)

    h = hashlib.sha256()
    h.update(repr((version("numba"), sys.version, sys.prefix,
                   os.environ.get("NUMBA_CACHE_DIR", ""), opts.matcher.value,
                   bool(opts.use_odometry), repr(mapping.grid), repr(mapping.register)))
             .encode())
    for path in _kernel_sources():
        try:
            st = path.stat()
        except OSError:
            continue
        h.update(f"{path}|{st.st_mtime_ns}|{st.st_size}\n".encode())
    return folder / f"kernels-{h.hexdigest()[:32]}.ready"


def _kernel_sources() -> list[Path]:
    return sorted(p for pkg in _KERNEL_PACKAGES for p in (_PACKAGE_ROOT / pkg).rglob("*.py"))


def _cache_index_files() -> list[Path]:
    """numba's cache index files (*.nbi) of our kernels: under NUMBA_CACHE_DIR when set, else
    in the __pycache__ folders beside the sources."""
    explicit = os.environ.get("NUMBA_CACHE_DIR")
    if explicit:
        return sorted(Path(explicit).rglob("*.nbi"))
    return sorted(p for pkg in _KERNEL_PACKAGES
                  for p in (_PACKAGE_ROOT / pkg).rglob("__pycache__/*.nbi"))
