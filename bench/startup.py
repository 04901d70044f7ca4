"""How long a user waits for `mrmap demo`'s first registration: on a cold start (numba's
kernel cache and the route memo empty, as on a fresh clone) and a warm one (both filled by
the cold run), side by side in one run.

    python3 -m bench.startup [--robots 3] [--timeout 300]

Each run is the paced `mrmap demo` (what a new user types) in a fresh process with
NUMBA_CACHE_DIR and MRMAP_CACHE_DIR pointed at this run's own folders; the time is from
the launch to the first progress line that shows a registration (lines come once a
second), then the demo is stopped with SIGINT. Targets: cold <= 30 s, warm <= 5 s on this
machine. Last line: one JSON object (first_registration_cold_s, first_registration_warm_s,
cold_target_met, warm_target_met, and the launch-to-line times of the demo's own messages).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COLD_TARGET_S = 30.0
WARM_TARGET_S = 5.0
_REGISTERED = re.compile(r"registered (\d+)")


def first_registration_s(cache: Path, out: Path, robots: int, timeout_s: float) -> dict:
    """Launch one paced demo; seconds to its first registration (None: not within
    timeout_s) and to each of its first messages."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache / "numba"),
           "MRMAP_CACHE_DIR": str(cache / "routes"), "PYTHONPATH": str(ROOT)}
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "mrmap.deploy.cli", "demo", "--robots",
                             str(robots), "--duration", "60", "--out", str(out)], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    found, messages, tail = None, {}, []
    try:
        while time.monotonic() - t0 < timeout_s:
            line = proc.stderr.readline()
            if not line:
                break
            elapsed = round(time.monotonic() - t0, 2)
            tail = (tail + [line.rstrip()[:200]])[-5:]
            if "[demo]" in line and "robots alive" not in line and len(messages) < 8:
                messages[line.strip()[:80]] = elapsed
            m = _REGISTERED.search(line)
            if m and int(m.group(1)) > 0:
                found = elapsed
                break
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
    out = {"first_registration_s": found, "messages": messages}
    if found is None:
        out["exit"] = proc.returncode
        out["stderr_tail"] = tail
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=3)
    parser.add_argument("--timeout", type=float, default=300.0, metavar="S")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="mrmap-startup-") as tmp:
        cache = Path(tmp) / "cache"
        cold = first_registration_s(cache, Path(tmp) / "cold", args.robots, args.timeout)
        print(f"cold: {cold}", file=sys.stderr)
        warm = first_registration_s(cache, Path(tmp) / "warm", args.robots, args.timeout)
        print(f"warm: {warm}", file=sys.stderr)
    c, w = cold["first_registration_s"], warm["first_registration_s"]
    print(json.dumps({
        "bench": "startup", "robots": args.robots,
        "first_registration_cold_s": c, "first_registration_warm_s": w,
        "cold_target_s": COLD_TARGET_S, "warm_target_s": WARM_TARGET_S,
        "cold_target_met": c is not None and c <= COLD_TARGET_S,
        "warm_target_met": w is not None and w <= WARM_TARGET_S,
        "cold_over_warm": round(c / w, 2) if c and w else None,
        "cold_messages": cold["messages"], "warm_messages": warm["messages"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
