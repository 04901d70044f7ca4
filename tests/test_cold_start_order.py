"""What a cold `mrmap demo` compiles before its first registration, and in which order: the
agents' warm-up matches before it registers (RegisterScan's single-scan kernel then comes
from the cache the center fills meanwhile, not compiled twice at once), and the center's
loop-closure search is warmed on its loop thread at its first registration, not before its
token. Why: docs/results.md, "a cold start's first registration"."""

from __future__ import annotations

import math
import time

from mrmap.center import loop_closure_thread, server
from mrmap.center.config import CenterConfig
from mrmap.center.corrections import FrameBook
from mrmap.center.loop_closure_thread import CenterLoopCloser
from mrmap.mapping import warm_up
from mrmap.mapping.config import MappingConfig, RegisterConfig
from mrmap.mapping.loop_closure import LoopClosureConfig
from mrmap.mapping.matching import MatcherKind
from mrmap.mapping.warm_up import stand_in_scan, warm_kernels
from mrmap.protocol.geometry import TileGeometry
from mrmap.protocol.messages import Registration


def test_the_agents_warm_up_matches_before_it_registers(monkeypatch):
    calls = []

    class Tracker:
        def __init__(self, *args):
            pass

        def step(self, store, scan, odom):
            calls.append(("track", len(store.all_tiles())))

    monkeypatch.setattr(warm_up, "RobotTracker", Tracker)
    monkeypatch.setattr(warm_up, "register_scan",
                        lambda store, *a, **k: calls.append(("register", None)))
    warm_kernels(MappingConfig(), stand_in_scan(), MatcherKind.HECTOR, batch=False)
    assert calls[0] == ("track", 0)  # the empty map: no RegisterScan needed for it
    first_register = calls.index(("register", None))
    assert all(c[0] == "track" for c in calls[:first_register]) and first_register >= 2
    assert calls[-1][0] == "track"  # and matched once more on the registered map


def test_the_centers_warm_up_before_its_token_leaves_loop_closure_out(monkeypatch):
    warmed = []
    monkeypatch.setattr(server, "warm_kernels", lambda *a, **k: None)
    monkeypatch.setattr(server, "warm_loop_closure", lambda *a: warmed.append(a))
    server.warm_up(CenterConfig(), loop_closure=False)
    assert warmed == []
    server.warm_up(CenterConfig())  # everything, as the demo's own compile asks
    assert len(warmed) == 1


def _registration(seq: int) -> Registration:
    return Registration("r0", "boot", seq, float(seq), (0.1 * seq, 0.0, 0.0),
                        (0.1 * seq, 0.0, 0.0), stand_in_scan(181))


def test_the_loop_thread_warms_its_kernels_at_its_first_registration(monkeypatch):
    warmed = []
    added = []
    monkeypatch.setattr(loop_closure_thread, "warm_loop_kernels",
                        lambda config, stop=None: warmed.append((config, len(added))))
    config = LoopClosureConfig()
    loops = CenterLoopCloser(config, RegisterConfig(), TileGeometry(0.05, 3, 64), math.inf,
                             FrameBook(None))
    monkeypatch.setattr(loops, "_add", lambda reg, live: added.append(reg.seq))
    loops.start()
    try:
        time.sleep(0.2)  # idle: nothing warmed yet
        assert warmed == []
        loops.offer(_registration(0))
        loops.offer(_registration(1))
        deadline = time.monotonic() + 30
        while len(added) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        loops._stop.set()
        loops._thread.join(30)
    assert added == [0, 1]
    assert warmed == [(config, 0)]  # once, before the first registration was added
    assert not loops._thread.is_alive()


def test_beside_a_compiling_center_the_demo_registers_only_after_loading_its_kernel(
        monkeypatch):
    """prepare_kernels(center=False): the matcher compiles on empty maps, RegisterScan is left
    to the center until it is in numba's cache (deploy.kernels._center_register_loaded), and
    the simulation's kernels come after; nothing here registers before that."""
    from mrmap.deploy import kernel_helper, kernels
    from mrmap.deploy.demo_options import DemoOptions
    from mrmap.deploy.serial import mapping_config

    calls = []

    class Tracker:
        def __init__(self, *args):
            pass

        def step(self, store, scan, odom):
            calls.append("track")

    monkeypatch.setattr(warm_up, "RobotTracker", Tracker)
    monkeypatch.setattr(warm_up, "register_scan", lambda *a, **k: calls.append("register"))
    monkeypatch.setattr(warm_up, "register_scans", lambda *a, **k: calls.append("register"))
    monkeypatch.setattr(kernels, "_center_register_loaded",
                        lambda mapping, running: calls.append(f"center {running()}") or True)
    monkeypatch.setattr(kernel_helper, "warm_sim_kernels", lambda *a, **k: calls.append("sim"))
    monkeypatch.setattr(kernels, "mark_cached", lambda *a: None)  # the cache is not complete
    opts = DemoOptions(robots=2, duration=1.0)
    kernels.prepare_kernels(opts, mapping_config(opts), lambda _line: None, center=False,
                            center_running=lambda: True)
    assert calls == ["track"] * 4 + ["center True", "sim"]


_GIVE_UP = """
from mrmap.deploy.demo_options import DemoOptions
from mrmap.deploy.kernels import _center_register_loaded
from mrmap.deploy.serial import mapping_config
from mrmap.mapping.register import raster
o = DemoOptions(robots=2, duration=1.0)
print(_center_register_loaded(mapping_config(o), lambda: False), raster._raster_scan.signatures)
"""


def test_with_the_center_gone_the_demo_stops_waiting_having_compiled_nothing(tmp_path):
    import os
    import subprocess
    import sys

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}  # empty: not cached
    out = subprocess.run([sys.executable, "-c", _GIVE_UP], env=env, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["False", "[]"]
