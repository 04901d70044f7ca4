"""bench.run_settle: the next run of a block waits for the previous run's processes, an
orphaned grandchild too, and for the host's load to be back; the CPU the host spent beside a
run leaves this process's and its children's out."""

import json
import subprocess
import sys
import textwrap
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # `bench` is in the repo root

from bench.run_settle import ForeignCpu, quiet  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

# in a child interpreter, so that pytest's own process does not become a subreaper: an
# intermediate process starts a grandchild sleeping 1.5 s and exits at once, leaving it
# orphaned; settle must not return before it is gone
ORPHAN_SCRIPT = textwrap.dedent("""
    import json, os, subprocess, sys
    from bench.run_settle import become_subreaper, descendants, settle
    subreaper = become_subreaper()
    code = ("import subprocess, sys; p = subprocess.Popen([sys.executable, '-c', "
            "'import time; time.sleep(1.5)']); print(p.pid, flush=True)")
    grandchild = int(subprocess.run([sys.executable, "-c", code], check=True,
                                    capture_output=True, text=True).stdout)
    orphan_was_ours = grandchild in descendants()
    result = settle(start_share=1.0, max_wait_s=20.0)
    try:
        os.kill(grandchild, 0)
        alive = True
    except ProcessLookupError:
        alive = False
    print(json.dumps({"subreaper": subreaper, "orphan_was_ours": orphan_was_ours,
                      "alive_after": alive, **result}))
""")


def test_settle_waits_for_a_grandchild_orphaned_by_its_parent():
    out = subprocess.run([sys.executable, "-c", ORPHAN_SCRIPT], cwd=str(ROOT), check=True,
                         capture_output=True, text=True, timeout=60).stdout
    result = json.loads(out.strip().splitlines()[-1])
    assert result["subreaper"] and result["orphan_was_ours"]
    assert result["leftover_processes"] == 1
    assert not result["alive_after"]  # gone (and reaped) when the next run may start
    assert result["settled"]


def test_the_host_is_back_within_the_margin_of_the_block_start():
    assert quiet(0.45, 0.40)
    assert quiet(0.50, 0.40)
    assert not quiet(0.55, 0.40)
    assert quiet(0.95, 0.90, margin=0.10)
    assert not quiet(0.30, 0.10, margin=0.10)


def test_foreign_cpu_leaves_out_this_process_children():
    # a child burning ~0.6 s of CPU inside the block: the host's busy time holds it, the
    # foreign share does not (it is the host's minus ours)
    from bench.run_settle import host_jiffies

    burn = "import time\nt = time.process_time()\nwhile time.process_time() - t < 0.6: pass"
    import os
    import time

    ticks = os.sysconf("SC_CLK_TCK")
    total0, idle0 = host_jiffies()
    wall0 = time.monotonic()
    with ForeignCpu() as foreign:
        subprocess.run([sys.executable, "-c", burn], check=True, timeout=60)
    total1, idle1 = host_jiffies()
    host_percent = 100 * ((total1 - total0) - (idle1 - idle0)) / ticks \
        / (time.monotonic() - wall0)
    child_percent = 100 * 0.6 / (time.monotonic() - wall0)
    assert foreign.percent is not None and foreign.percent >= 0
    assert foreign.percent <= host_percent - 0.8 * child_percent
