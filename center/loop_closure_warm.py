"""The loop-closure search's kernels for the center's loop thread, compiled in a child process
when numba's cache does not have them.

A compile holds the GIL for seconds (the search's kernels: ~12 s of CPU on a cold start), so
compiling them on the loop thread stalled the writer thread beside it: a cold center's first
acks waited for it. `warm_loop_kernels` loads them when they are cached (a warm start: well
under a second); otherwise a child process (`python -m mrmap.center.loop_closure_warm`, at a
lower priority than the fleet) compiles them into the cache while this process only waits on
it, and then loads them. Should the child fail, they are compiled here, as before.

    python -m mrmap.center.loop_closure_warm '<LoopClosureConfig fields as JSON>'
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import signal
import subprocess
import sys

from mrmap.mapping.loop_closure import LoopClosureConfig
from mrmap.mapping.warm_up import warm_loop_closure
from mrmap.protocol.kernel_probe import NotCached, cache_only
from mrmap.protocol.parent_death import die_with_parent

log = logging.getLogger("mrmap.center")

CHILD_TIMEOUT_S = 600.0  # a child not done by then is stopped; the kernels compile here
STOP_GRACE_S = 5.0  # [s] after a child ended by a signal, how long a stop may take to come
_SIGNALLED = "the child was ended by signal"
CHILD_NICE = 10  # the child yields the cores to the fleet's processes (agents, writer)


def warm_loop_kernels(config: LoopClosureConfig, timeout_s: float = CHILD_TIMEOUT_S,
                      stop=None) -> str:
    """Load the search's kernels for `config`, compiling them in a child process when they are
    not cached. Which way it went: "cached", "child", "here" (the child failed) or "stopped"
    (the child failed while `stop`, a threading.Event, was set: the center is shutting down,
    which also ends the child, and nothing is compiled here)."""
    try:
        with cache_only():
            warm_loop_closure(config)
        return "cached"
    except NotCached as missing:
        log.info("loop closure: compiling its kernels in a child process (%s)", missing)
    why = _compile_in_child(config, timeout_s)
    if why is None:
        try:
            with cache_only():
                warm_loop_closure(config)
            return "child"
        except NotCached as missing:  # e.g. an unwritable cache folder
            why = str(missing)
    # a child ended by a signal: most likely the center's stop (its process group is
    # signalled), which reaches this thread a moment later
    if stop is not None and (stop.is_set() or
                             (why.startswith(_SIGNALLED) and stop.wait(STOP_GRACE_S))):
        return "stopped"
    log.warning("loop closure: its kernels compile on the loop thread (%s)", why)
    warm_loop_closure(config)
    return "here"


def child_argv(config: LoopClosureConfig) -> list[str]:
    """The child's command line for `config`."""
    return [sys.executable, "-m", "mrmap.center.loop_closure_warm",
            json.dumps(dataclasses.asdict(config))]


def _compile_in_child(config: LoopClosureConfig, timeout_s: float) -> str | None:
    """Run the child to its end (this thread waits without the GIL); None when it compiled
    the kernels, else why not."""
    try:
        done = subprocess.run(child_argv(config), stdin=subprocess.DEVNULL,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                              timeout=timeout_s, check=False)
    except subprocess.TimeoutExpired:  # run() has killed and reaped it
        return f"the child took over {timeout_s:.0f} s"
    except OSError as e:
        return f"the child did not start: {e}"
    if done.returncode < 0:
        return f"{_SIGNALLED} {-done.returncode}"
    if done.returncode != 0:
        last = (done.stderr or "").strip().splitlines()[-1:] or [f"exit {done.returncode}"]
        return f"the child failed: {last[0]}"
    return None


def config_from_json(text: str) -> LoopClosureConfig:
    """A LoopClosureConfig from child_argv's JSON (lists back into tuples)."""
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in json.loads(text).items()}
    return LoopClosureConfig(**fields)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    try:
        config = config_from_json(argv[0])
        die_with_parent(signal.SIGKILL)  # a stopped center leaves no compile behind
        os.nice(CHILD_NICE)
        warm_loop_closure(config)
    except Exception as e:  # noqa: BLE001 - the center compiles them itself after this line
        print(f"mrmap loop_closure_warm: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
