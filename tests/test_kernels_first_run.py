"""The demo compiles numba's kernels once, in its own process, before any child starts, and
tells the user what is happening."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from mrmap.deploy.demo_options import DemoOptions
from mrmap.deploy.kernels import FIRST_RUN_NOTE, prepare_kernels
from mrmap.deploy.serial import mapping_config

ROOT = Path(__file__).resolve().parents[1]


def test_prepare_kernels_says_what_it_does():
    lines = []
    opts = DemoOptions(robots=2, duration=1.0)
    took = prepare_kernels(opts, mapping_config(opts), lines.append)
    assert lines[0] == f"[demo] {FIRST_RUN_NOTE}" and "first run only" in lines[0]
    assert lines[1].startswith("[demo] kernels ready in") and took >= 0


def test_the_demo_prepares_kernels_before_starting_children():
    """The order in the source of run_distributed_demo: prepare, then the fleet (the center
    and the agents, deploy.fleet.run_fleet)."""
    import inspect

    from mrmap.deploy import distributed

    src = inspect.getsource(distributed.run_distributed_demo)
    assert src.index("prepare_kernels(") < src.index("run_fleet(")


@pytest.mark.slow
def test_one_process_fills_the_cache_for_the_others(tmp_path):
    """After prepare_kernels in one process, a second process loading the agent's and the
    center's kernels compiles nothing (numba's cache index is complete)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba"),
           "MRMAP_CACHE_DIR": str(tmp_path / "routes"), "PYTHONPATH": str(ROOT)}
    prepare = ("from deploy.demo_options import DemoOptions; from deploy.kernels import "
               "prepare_kernels; from deploy.serial import mapping_config; o = DemoOptions("
               "robots=2, duration=1.0); prepare_kernels(o, mapping_config(o), print)")
    subprocess.run([sys.executable, "-c", prepare], env=env, cwd=ROOT, check=True,
                   timeout=900)
    probe = ("from numba.core import event\ncompiled = []\n"
             "class L(event.Listener):\n"
             "    def on_start(self, e): compiled.append(e.data['dispatcher'].py_func.__name__)\n"
             "    def on_end(self, e): pass\n"
             "event.register('numba:compile', L())\n" + prepare.replace("; ", "\n") +
             "\nprint('COMPILED', compiled)")
    done = subprocess.run([sys.executable, "-c", probe], env=env, cwd=ROOT, timeout=900,
                          capture_output=True, text=True, check=True)
    assert "COMPILED []" in done.stdout, done.stdout[-2000:]
