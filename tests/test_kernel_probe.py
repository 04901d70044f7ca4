"""protocol.kernel_probe.cache_only: a kernel missing from numba's cache is refused, not
compiled, in the probing thread only; a cached one loads."""

import importlib.util
import sys
import threading

import pytest

from mrmap.protocol.kernel_probe import NotCached, cache_only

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
