"""The collector paused for loading kernels: off while loading, on again at a compile."""

import gc

import numba
import pytest

from mrmap.mapping.kernel_load_collector import collector_paused_for_kernel_loads

pytestmark = pytest.mark.usefixtures("collector_restored")


def test_a_compile_turns_it_on_and_nothing_is_frozen_then_a_load_keeps_it_off():
    @numba.njit(cache=False)
    def twice(x):
        return 2.0 * x

    gc.enable()
    frozen_before = gc.get_freeze_count()
    with collector_paused_for_kernel_loads():
        assert not gc.isenabled()
        assert twice(1.5) == 3.0  # compiled here: numba's compile event
        assert gc.isenabled()
    assert gc.isenabled()
    assert gc.get_freeze_count() == frozen_before

    with collector_paused_for_kernel_loads():
        assert twice(2.0) == 4.0  # nothing to compile
        assert not gc.isenabled()
    assert gc.isenabled()
    assert gc.get_freeze_count() > frozen_before


def test_a_collector_off_at_entry_stays_off_through_a_compile():
    @numba.njit(cache=False)
    def plus_one(x):
        return x + 1

    gc.disable()
    with collector_paused_for_kernel_loads():
        assert plus_one(1) == 2
        assert not gc.isenabled()
    assert not gc.isenabled()
