"""center.thread_priority: the calling thread alone is lowered (its own nice value), and the
writer's background save runs on a lowered thread while the writer's own priority stays."""

import os
import threading

import pytest

from mrmap.center import writer as writer_module
from mrmap.center.thread_priority import BACKGROUND_NICE, lower_this_thread

pytestmark = pytest.mark.skipif(not hasattr(os, "setpriority"), reason="no setpriority")


def _nice(tid: int) -> int:
    return os.getpriority(os.PRIO_PROCESS, tid)


@pytest.fixture(autouse=True)
def _room_to_lower():
    if _nice(threading.get_native_id()) + BACKGROUND_NICE > 19:
        pytest.skip("this process already runs near nice 19: lowering would show nothing")


def test_lower_this_thread_lowers_only_the_caller():
    main_tid = threading.get_native_id()
    before = _nice(main_tid)
    seen = {}

    def body():
        seen["before"] = _nice(threading.get_native_id())
        seen["lowered"] = lower_this_thread()
        seen["after"] = _nice(threading.get_native_id())

    t = threading.Thread(target=body)
    t.start()
    t.join(10)
    assert seen["lowered"] is True
    assert seen["after"] == min(19, seen["before"] + BACKGROUND_NICE)
    assert _nice(main_tid) == before  # the caller's sibling threads keep theirs


def test_background_save_thread_is_lowered(monkeypatch):
    caller = threading.get_native_id()
    before = _nice(caller)
    seen = {}

    def fake_write(*args):  # stands in for the file writing; records where it ran
        seen["tid"] = threading.get_native_id()
        seen["nice"] = _nice(seen["tid"])

    monkeypatch.setattr(writer_module, "_write_files", fake_write)
    t = threading.Thread(target=writer_module._write_in_background, args=(None,))
    t.start()
    t.join(10)
    assert seen["tid"] != caller
    assert seen["nice"] == min(19, before + BACKGROUND_NICE)
    assert _nice(caller) == before


def test_the_loop_closure_thread_is_lowered_and_the_writer_is_not():
    import math
    import time

    from mrmap.center.corrections import FrameBook
    from mrmap.center.loop_closure_thread import LOOP_THREAD_NICE, CenterLoopCloser
    from mrmap.mapping.config import RegisterConfig
    from mrmap.mapping.grid import TileStore
    from mrmap.mapping.loop_closure import LoopClosureConfig

    caller = threading.get_native_id()
    before = _nice(caller)
    store = TileStore()
    loops = CenterLoopCloser(LoopClosureConfig(), RegisterConfig(), store.geometry, math.inf,
                             FrameBook(None))
    loops.start()
    try:
        for _ in range(200):  # the thread lowers itself first thing: 10 s at most
            if loops.thread_niced:
                break
            time.sleep(0.05)
        assert loops.thread_niced
        assert _nice(loops._thread.native_id) == min(19, before + LOOP_THREAD_NICE)
        assert _nice(caller) == before
    finally:
        loops.close(store)
    assert loops.summary()["thread_niced"] is True
