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
