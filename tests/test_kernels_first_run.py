"""The demo compiles numba's kernels once, in its own process, before any child starts, says
so only when it really compiles, and skips its own load once the cache is known complete."""

import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from mrmap.deploy.demo_options import DemoOptions
from mrmap.deploy.kernels import (
    FIRST_RUN_NOTE,
    CompileWatch,
    kernels_cached,
    mark_cached,
    prepare_kernels,
)
from mrmap.deploy.serial import mapping_config

ROOT = Path(__file__).resolve().parents[1]


def test_prepare_kernels_says_what_it_does_only_when_compiling():
    lines = []
    opts = DemoOptions(robots=2, duration=1.0)
    ready = prepare_kernels(opts, mapping_config(opts), lines.append)
    assert ready.took_s >= 0
    if ready.compiled:
        assert lines[0] == f"[demo] {FIRST_RUN_NOTE}" and "first run only" in lines[0]
        assert lines[-1].startswith("[demo] kernels ready in")
        # a compile longer than the progress period says so in between
        assert all(line.startswith("[demo] still compiling") for line in lines[1:-1])
    else:
        assert lines == []
    # in this process every kernel is now loaded: a second call compiles nothing, says nothing
    again = []
    assert prepare_kernels(opts, mapping_config(opts), again.append).compiled == 0
    assert again == []


def test_compile_watch_counts_a_compilation_and_calls_once():
    from numba import njit

    @njit
    def add_one(x):
        return x + 1

    calls, progress = [], []
    with CompileWatch(lambda: calls.append("first"),
                      lambda n, s: progress.append((n, s)), period_s=0.05) as watch:
        assert add_one(1) == 2
        assert add_one(2.5) == 3.5  # a second signature: a second compilation, no second call
        deadline = time.monotonic() + 30
        # a tick while inside the block that has seen both (one may come between the two)
        while not (progress and progress[-1][0] == 2) and time.monotonic() < deadline:
            time.sleep(0.01)
    assert watch.compiled == 2 and calls == ["first"]
    assert progress and progress[-1][0] == 2 and progress[-1][1] > 0
    ticks = len(progress)
    time.sleep(0.2)
    assert len(progress) == ticks  # no tick after the block
    with CompileWatch(lambda: calls.append("again")) as watch:
        add_one(3)  # already compiled in this process
    assert watch.compiled == 0 and calls == ["first"]


_CACHED_KERNEL = textwrap.dedent("""
    from numba import njit

    @njit(cache=True)
    def twice(x):
        return 2 * x
""")
_PROBE = textwrap.dedent("""
    import cached_kernel
    from mrmap.deploy.kernels import CompileWatch
    with CompileWatch(lambda: print("NOTE")) as watch:
        assert cached_kernel.twice(21) == 42
    print("COMPILED", watch.compiled)
""")


def test_a_kernel_loaded_from_numbas_cache_is_no_compilation(tmp_path):
    """The first process compiles and says so; the second loads it from the cache and is
    silent."""
    (tmp_path / "cached_kernel.py").write_text(_CACHED_KERNEL)
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba"),
           "PYTHONPATH": str(tmp_path)}
    outs = [subprocess.run([sys.executable, "-c", _PROBE], env=env, cwd=tmp_path, timeout=300,
                           capture_output=True, text=True, check=True).stdout
            for _ in range(2)]
    assert outs[0].split() == ["NOTE", "COMPILED", "1"], outs[0]
    assert outs[1].split() == ["COMPILED", "0"], outs[1]


def test_the_cache_marker_follows_numbas_index_files(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "numba"))
    monkeypatch.setenv("MRMAP_CACHE_DIR", str(tmp_path / "routes"))
    opts = DemoOptions(robots=2, duration=1.0)
    config = mapping_config(opts)
    mark_cached(opts, config)
    assert not kernels_cached(opts, config)  # no index file at all: never known complete
    index = tmp_path / "numba" / "mapping" / "grid.kernel-1.py311.nbi"
    index.parent.mkdir(parents=True)
    index.write_bytes(b"index")
    assert not kernels_cached(opts, config)
    mark_cached(opts, config)
    assert kernels_cached(opts, config)
    assert not kernels_cached(DemoOptions(robots=2, duration=1.0, matcher="gmapping"), config)
    index.write_bytes(b"index with a new overload")  # a process saved another kernel
    (index.parent / "correlative.kernel-2.py311.nbi").write_bytes(b"a kernel compiled later")
    assert kernels_cached(opts, config)  # kernels added, none taken away
    index.unlink()  # the cache deleted
    assert not kernels_cached(opts, config)


def test_the_demo_prepares_the_agents_kernels_before_starting_them():
    """In run_distributed_demo: unless the cache is known complete, the agents' kernels are
    prepared (run_fleet's before_agents: after the center's start, before the agents'), and
    the cache is marked complete after the run."""
    import inspect

    from mrmap.deploy import distributed

    src = inspect.getsource(distributed.run_distributed_demo)
    assert src.index("kernels_cached(") < src.index("prepare_kernels(") < src.index("run_fleet(")
    assert "before_agents=None if cached else compile_agent_kernels" in src
    assert src.index("run_fleet(") < src.index("mark_cached(")


@pytest.mark.slow
def test_one_process_fills_the_cache_for_the_others(tmp_path):
    """After prepare_kernels in one process, a second process loading the agent's and the
    center's kernels compiles nothing (numba's cache index is complete)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba"),
           "MRMAP_CACHE_DIR": str(tmp_path / "routes")}
    prepare = ("from mrmap.deploy.demo_options import DemoOptions; from mrmap.deploy.kernels "
               "import prepare_kernels; from mrmap.deploy.serial import mapping_config; o = "
               "DemoOptions(robots=2, duration=1.0); r = prepare_kernels(o, mapping_config(o), "
               "print)")
    subprocess.run([sys.executable, "-c", prepare], env=env, cwd=ROOT, check=True,
                   timeout=900)
    done = subprocess.run([sys.executable, "-c", prepare.replace("; ", "\n") +
                           "\nprint('COMPILED', r.compiled)"], env=env, cwd=ROOT, timeout=900,
                          capture_output=True, text=True, check=True)
    assert "COMPILED 0" in done.stdout and "first run only" not in done.stdout, \
        done.stdout[-2000:]
