"""The start-up pause of the cyclic collector: no collection inside, frozen and on again after."""

import gc

import pytest

from mrmap.protocol.start_up_collector import collector_paused_for_start_up

pytestmark = pytest.mark.usefixtures("collector_restored")


class _Collections:
    def __init__(self):
        self.count = 0

    def __call__(self, phase, info):
        if phase == "start":
            self.count += 1


def _cycles(n):
    out = []
    for _ in range(n):
        a = []
        a.append(a)
        out.append(a)
    return out


def test_no_collection_inside_then_frozen_and_on_again():
    gc.enable()
    seen = _Collections()
    gc.callbacks.append(seen)
    try:
        frozen_before = gc.get_freeze_count()
        with collector_paused_for_start_up():
            assert not gc.isenabled()
            kept = _cycles(50 * gc.get_threshold()[0])  # 50 young collections' worth
            assert seen.count == 0
        assert gc.isenabled()
        assert gc.get_freeze_count() > frozen_before + len(kept)
        _cycles(5 * gc.get_threshold()[0])
        assert seen.count > 0  # collecting again
    finally:
        gc.callbacks.remove(seen)


def test_nested_pause_and_exception_leave_the_outer_state():
    gc.enable()
    with collector_paused_for_start_up():
        with collector_paused_for_start_up():
            pass
        assert not gc.isenabled()  # the inner one does not end the outer pause
    assert gc.isenabled()
    with pytest.raises(ValueError), collector_paused_for_start_up():
        raise ValueError("start-up failed")
    assert gc.isenabled()


def test_a_collector_off_at_entry_stays_off():
    gc.disable()
    with collector_paused_for_start_up():
        pass
    assert not gc.isenabled()
