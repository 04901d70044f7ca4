"""Helper processes a benchmark ends by closing their stdin.

The rule: such a child runs until its stdin closes (the benchmark is done, or gone), so a
crashed benchmark never leaves one behind; the benchmark closes every child's stdin first,
so they wind down together, then waits for each and kills one that outlives the timeout.
"""

from __future__ import annotations

import subprocess


def close_and_wait(procs: list[subprocess.Popen], timeout_s: float) -> None:
    """Close each child's stdin, then wait up to timeout_s [s] for each; kill a straggler."""
    for proc in procs:
        proc.stdin.close()
    for proc in procs:
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
