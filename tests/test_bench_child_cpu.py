"""bench.scaling.ChildCpu names a child by its own command line (the one it exec'd), the
name every benchmark's per-process CPU figure is looked up by."""

import subprocess
import sys
import time

from bench.scaling import ChildCpu


def test_a_child_is_named_by_its_own_command_line():
    with ChildCpu(period_s=0.1) as cpu:
        proc = subprocess.Popen([sys.executable, "-c",
                                 "import time\nt = time.time()\nwhile time.time() - t < 1.0: pass",
                                 "--robot", "r9"])
        time.sleep(1.8)  # it ends after 1 s (wall) and stays a zombie, unreaped, meanwhile
        proc.wait(timeout=30)  # (a zombie's command line is empty: it keeps its name)
    life = cpu.percent()
    assert "r9" in life, life  # a CPU figure under its name (its share: the load's)
