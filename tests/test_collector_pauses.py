import gc
import time

from mrmap.robot_agent.collector_pauses import CollectorPauses


def test_full_collections_are_counted_timed_and_stamped_until_closed():
    pauses = CollectorPauses()
    before = time.time()
    try:
        gc.collect(2)
        gc.collect(0)
    finally:
        pauses.close()
    s = pauses.summary()
    assert s["collections"][2] >= 1 and s["collections"][0] >= 1
    assert s["max_ms"][2] >= 0.0 and s["total_ms"][2] >= s["max_ms"][2]
    assert before - 1.0 <= s["full_at_epoch_s"][0] <= time.time() + 1.0
    gc.collect(2)
    assert pauses.summary()["collections"] == s["collections"]  # closed: no longer counted
