"""protocol.kernel_probe.cache_only: a kernel missing from numba's cache is refused, not
compiled, in the probing thread only; a cached one loads."""

import importlib.util
import sys
import threading

import pytest

from mrmap.protocol.kernel_probe import NotCached, cache_only, load_when_cached

KERNEL = """
from mrmap.protocol.kernel_cache import njit


@njit(cache=True)
def twice(x):
    return 2 * x
"""


def _fresh_module(path, name):
    """The kernel file imported anew: a new dispatcher with no compiled signature."""
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def test_a_missing_kernel_is_refused_uncompiled_and_a_cached_one_loads(tmp_path):
    source = tmp_path / "probe_kernel.py"
    source.write_text(KERNEL)
    try:
        first = _fresh_module(source, "probe_kernel_a")
        with cache_only(), pytest.raises(NotCached, match="twice"):
            first.twice(3)
        assert first.twice.signatures == []  # nothing was compiled
        assert first.twice(3) == 6  # outside: compiled (and saved) as usual
        second = _fresh_module(source, "probe_kernel_b")
        with cache_only():
            assert second.twice(4) == 8  # loaded from the cache
        assert second.twice.stats.cache_hits and not second.twice.stats.cache_misses
    finally:
        sys.modules.pop("probe_kernel_a", None)
        sys.modules.pop("probe_kernel_b", None)


def test_other_threads_still_compile(tmp_path):
    source = tmp_path / "probe_kernel_t.py"
    source.write_text(KERNEL)
    try:
        module = _fresh_module(source, "probe_kernel_t")
        results = []
        with cache_only():
            worker = threading.Thread(target=lambda: results.append(module.twice(5)))
            worker.start()
            worker.join(120)
        assert results == [10]
    finally:
        sys.modules.pop("probe_kernel_t", None)


def test_load_when_cached_waits_for_another_compile_then_loads(tmp_path):
    """A second dispatcher of the same file (another process's, as far as numba's cache
    goes) waits while the first one compiles, then loads it: never compiles it itself."""
    source = tmp_path / "probe_kernel_w.py"
    source.write_text(KERNEL)
    try:
        compiler = _fresh_module(source, "probe_kernel_w1")
        waiter = _fresh_module(source, "probe_kernel_w2")
        started = threading.Event()
        results, tries = [], []

        def compile_later() -> None:
            started.wait(60)  # the waiter has been refused once by then
            compiler.twice(1)

        worker = threading.Thread(target=compile_later)
        worker.start()

        def keep_waiting() -> bool:
            tries.append(1)
            started.set()
            return len(tries) < 2000

        assert load_when_cached(lambda: results.append(waiter.twice(6)), keep_waiting,
                                period_s=0.01, timeout_s=120.0)
        worker.join(60)
        assert results == [12] and tries
        # refused (a miss, nothing compiled) at least once, then loaded from the cache
        assert waiter.twice.stats.cache_misses and waiter.twice.stats.cache_hits
    finally:
        sys.modules.pop("probe_kernel_w1", None)
        sys.modules.pop("probe_kernel_w2", None)


def test_load_when_cached_gives_up_uncompiled_when_told_to(tmp_path):
    source = tmp_path / "probe_kernel_g.py"
    source.write_text(KERNEL)
    try:
        module = _fresh_module(source, "probe_kernel_g")
        assert not load_when_cached(lambda: module.twice(2), lambda: False, period_s=0.01)
        assert module.twice.signatures == []  # nothing compiled here
    finally:
        sys.modules.pop("probe_kernel_g", None)
