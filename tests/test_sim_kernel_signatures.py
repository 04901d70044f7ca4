"""The simulation's kernels (the follower's reaction, the lidar's cast, the replica's view: what
the cold demo's helper compiles) compile each of the package's kernels once, with no
specialisation for a literal argument. Why: every extra signature is a whole compile more on
a fresh clone's first `mrmap demo` (`array_sum`'s `near = 0` and `pairwise_sum(a, 0, n)`
compiled the summation three times)."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

_LISTEN = textwrap.dedent("""
    import json, sys
    from numba.core import event

    sigs = []

    class Listener(event.Listener):
        def on_start(self, ev):
            d = ev.data["dispatcher"]
            if d.py_func.__module__.startswith("mrmap."):
                sigs.append([f"{d.py_func.__module__}.{d.py_func.__qualname__}",
                             [str(a) for a in ev.data["args"]]])

        def on_end(self, ev):
            pass

    with event.install_listener("numba:compile", Listener()):
        run()
    print(json.dumps(sigs))
""")

_REACT = textwrap.dedent("""
    import numpy as np
    from mrmap.sim2d.reaction_kernel import react

    def run():
        angles = np.linspace(-2.35, 2.35, 541)
        blocked = np.full(541, 0.3, np.float32)  # blocked ahead, obstacles beside: every sum
        react(blocked, 30.0, np.cos(angles), np.sin(angles), 0.3, 0.2, 1.0, 1.0, 0.6, 0.3,
              0.3, 0.5, 0.0, 0.1)
""")

_HELPER = textwrap.dedent("""
    from mrmap.deploy.demo_options import DemoOptions
    from mrmap.deploy.kernel_helper import warm_sim_kernels

    def run():
        warm_sim_kernels(DemoOptions(robots=3, duration=5.0), True, whole_replica=False)
""")


def _compiled(tmp_path, program: str) -> list:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba"),
           "MRMAP_CACHE_DIR": str(tmp_path / "routes")}
    out = subprocess.run([sys.executable, "-c", program + _LISTEN], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def _assert_once_each(sigs: list) -> None:
    names = [name for name, _ in sigs]
    twice = sorted({n for n in names if names.count(n) > 1})
    assert twice == [], f"compiled more than once: {twice}: {sigs}"
    literal = [(n, a) for n, a in sigs if any("Literal" in t for t in a)]
    assert literal == [], f"specialised on a literal argument: {literal}"


def test_the_reaction_compiles_each_summation_kernel_once(tmp_path):
    sigs = _compiled(tmp_path, _REACT)
    names = {name.rsplit(".", 1)[1] for name, _ in sigs}
    assert {"_react", "array_sum", "pairwise_sum", "_block_sum"} <= names
    _assert_once_each(sigs)


@pytest.mark.slow
def test_the_helpers_kernels_compile_once_each(tmp_path):
    sigs = _compiled(tmp_path, _HELPER)
    names = {name.rsplit(".", 1)[1] for name, _ in sigs}
    assert {"_cast_rays", "_react", "_view_tiles_kernel"} <= names
    _assert_once_each(sigs)
