"""center.loop_closure_warm: on an empty kernel cache the loop-closure search compiles in a
child process, nothing of it in the center's own (where a compile holds the GIL the writer
needs), and it is loaded from the cache afterwards."""

import json
import os
import subprocess
import sys

import pytest

from mrmap.center.loop_closure_warm import config_from_json
from mrmap.mapping.loop_closure import LoopClosureConfig

PROBE = """
import json, threading
from numba.core import event
from mrmap.center.loop_closure_warm import warm_loop_kernels
from mrmap.mapping.loop_closure import LoopClosureConfig

compiled = []  # compiles that ran to their end here (cache_only's refusals are not)
class Count(event.Listener):
    def on_start(self, ev):
        pass
    def on_end(self, ev):  # compiled: the signature is the dispatcher's now
        if tuple(ev.data["args"]) in ev.data["dispatcher"].overloads:
            compiled.append(ev.data["dispatcher"].py_func.__qualname__)
with event.install_listener("numba:compile", Count()):
    first = warm_loop_kernels(LoopClosureConfig())
    again = warm_loop_kernels(LoopClosureConfig())
print(json.dumps({"first": first, "again": again, "compiled_here": compiled}))
"""


@pytest.mark.slow
def test_a_cold_center_compiles_its_search_in_a_child_not_on_its_own_threads(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    done = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True,
                          text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result == {"first": "child", "again": "cached", "compiled_here": []}


def test_the_child_gets_the_same_config():
    config = LoopClosureConfig(radius_max=6.0, resolution=0.1)
    from mrmap.center.loop_closure_warm import child_argv

    argv = child_argv(config)
    assert argv[1:3] == ["-m", "mrmap.center.loop_closure_warm"]
    assert config_from_json(argv[3]) == config
    assert json.loads(argv[3])["radius_max"] == 6.0
