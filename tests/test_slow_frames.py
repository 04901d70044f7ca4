"""robot_agent.slow_frames: the loop's frames longer than the threshold kept with their stages
and what they did; shorter ones only counted."""

from __future__ import annotations

from mrmap.robot_agent.slow_frames import SlowFrames


def test_a_frame_over_the_threshold_is_kept_with_its_stages_in_order():
    clock = SlowFrames(slow_s=0.0, max_kept=2)  # every frame is slow
    for k in range(3):
        clock.start()
        clock.mark("installs")
        sum(range(1000))
        clock.mark("match")
        clock.end(scan=k, installed=k)
    out = clock.summary()
    assert out["frames"] == 3 and out["slow"] == 3 and len(out["kept"]) == 2
    first = out["kept"][0]
    assert list(first["stages_ms"]) == ["installs", "match"]
    assert first["scan"] == 0 and first["installed"] == 0 and out["kept"][1]["scan"] == 1
    assert first["wall_ms"] >= first["stages_ms"]["match"] >= 0.0
    assert first["collections"] >= 0 and first["at_epoch_s"] > 0
    assert first["runq_ms"] is None or first["runq_ms"] >= 0.0


def test_frames_within_the_threshold_are_counted_not_kept():
    clock = SlowFrames(slow_s=3600.0)
    clock.start()
    clock.mark("match")
    clock.end(scan=0)
    assert clock.summary() == {"slow_ms": 3_600_000.0, "frames": 1, "slow": 0, "kept": []}


def test_the_run_queue_counter_is_the_measuring_threads_read_from_its_kept_file():
    import os
    import threading

    import pytest

    from mrmap.robot_agent.slow_frames import _SCHEDSTAT, _runq_ns

    if not os.path.exists(_SCHEDSTAT):
        pytest.skip(f"{_SCHEDSTAT} absent: the kernel keeps no run-queue counter")
    clock = SlowFrames(slow_s=0.0)
    got: dict = {}

    def other_thread():  # a thread of its own: its counter, not the test thread's
        clock.start()
        clock.end(scan=0)
        with open(_SCHEDSTAT, "rb") as f:
            got["fresh"] = int(f.read().split()[1])
        got["kept"] = _runq_ns(clock._schedstat)
        got["tid"] = threading.get_native_id()

    worker = threading.Thread(target=other_thread)
    worker.start()
    worker.join(timeout=10)
    assert got["tid"] != threading.get_native_id()
    # the file opened in that thread still reads that thread's counter (it only grows)
    assert 0 <= got["fresh"] <= got["kept"]
    assert clock.summary()["kept"][0]["runq_ms"] >= 0.0
    clock.close()
    assert clock._schedstat is None and _runq_ns(None) is None


def test_a_frames_collections_are_the_collector_runs_inside_it_until_closed():
    import gc

    clock = SlowFrames(slow_s=0.0)
    clock.start()
    before = gc.get_stats()
    gc.collect(0)
    gc.collect(2)
    ran = sum(a["collections"] - b["collections"] for a, b in zip(gc.get_stats(), before,
                                                                   strict=True))
    clock.end(scan=0)
    clock.start()
    clock.end(scan=1)
    kept = clock.summary()["kept"]
    assert ran >= 2 and kept[0]["collections"] == ran and kept[1]["collections"] == 0
    clock.close()
    counted = clock.collections
    gc.collect(0)
    assert clock.collections == counted  # closed: no longer counting
