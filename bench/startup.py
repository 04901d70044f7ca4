"""How long a user waits for `mrmap demo`'s first registration: on a cold start (numba's
kernel cache and the route memo empty, as on a fresh clone) and a warm one (both filled by
the cold run), side by side in one run; with --baseline, the same for another checkout of
the code (e.g. `git archive <rev> | tar -x -C /tmp/base`), the runs interleaved.

    python3 -m bench.startup [--robots 3] [--timeout 300] [--baseline DIR] [--warm-runs 1]
                             [--cache-root DIR] [--cold-follow S]

Each run is the paced `mrmap demo` (what a new user types) in a fresh process with
NUMBA_CACHE_DIR and MRMAP_CACHE_DIR pointed at the variant's own folders; the time is from
the launch to the first progress line that shows a registration (lines come once a
second), then the demo is stopped with SIGINT. --cache-root keeps those folders between
invocations (a later invocation then has no cold figure: its caches are not empty);
--default-caches: warm runs only, against each checkout's own (filled) __pycache__.
--cold-follow S: the cold run goes on S s past its first registration, and
`cold_longest_stall_s` is the longest the registered count stood still in them (a cold
center compiling its loop-closure search on its loop thread stalled its writer's acks).
Targets: cold <= 30 s, warm <= 5 s on this machine. Last line: one JSON object
(first_registration_cold_s, first_registration_warm_s (median of the warm runs),
*_target_met, the launch-to-line times of the demo's own messages, and with --baseline the
baseline's figures and warm_over_baseline).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if not __package__:  # run as `python bench/NAME.py`: `bench` lives in the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.checkouts import code_variants

ROOT = Path(__file__).resolve().parents[1]
COLD_TARGET_S = 30.0
WARM_TARGET_S = 5.0
_REGISTERED = re.compile(r"registered (\d+)")


def first_registration_s(cache: Path | None, out: Path, robots: int, timeout_s: float,
                         code: Path = ROOT, import_dir: Path | None = None,
                         follow_s: float = 0.0) -> dict:
    """Launch one paced demo of the checkout `code` (import_dir: a folder whose `mrmap` is
    that checkout; None: this one, as installed) with its caches in `cache` (None: numba's
    and the route memo's default places); seconds to its first registration (None: not
    within timeout_s) and to each of its first messages. follow_s > 0: the demo runs that
    much longer, and `longest_stall_s` is the longest time [s] the registered count shown
    by the progress lines stood still in it (a center whose writer waits, e.g. behind a
    compile holding its GIL, stops acknowledging)."""
    env = {**os.environ, "PYTHONPATH": str(import_dir if import_dir is not None else code)}
    if cache is not None:
        env.update(NUMBA_CACHE_DIR=str(cache / "numba"), MRMAP_CACHE_DIR=str(cache / "routes"))
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-m", "mrmap.deploy.cli", "demo", "--robots",
                             str(robots), "--duration", "60", "--out", str(out)], cwd=code,
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    found, messages, tail, counts = None, {}, [], []
    try:
        while time.monotonic() - t0 < timeout_s + follow_s:
            line = proc.stderr.readline()
            if not line:
                break
            elapsed = round(time.monotonic() - t0, 2)
            tail = (tail + [line.rstrip()[:200]])[-5:]
            if "[demo]" in line and "robots alive" not in line and len(messages) < 8:
                messages[line.strip()[:80]] = elapsed
            if "robots alive" in line and "first_progress_line" not in messages:
                messages["first_progress_line"] = elapsed
            m = _REGISTERED.search(line)
            if m and int(m.group(1)) > 0:
                if found is None:
                    found = elapsed
                counts.append((elapsed, int(m.group(1))))
                if elapsed - found >= follow_s:
                    break
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
    out = {"first_registration_s": found, "messages": messages}
    if follow_s > 0 and counts:
        out.update(followed_s=round(counts[-1][0] - counts[0][0], 2),
                   registered_followed=counts[-1][1], longest_stall_s=_longest_stall(counts))
    if found is None:
        out["exit"] = proc.returncode
        out["stderr_tail"] = tail
    return out


def _longest_stall(counts: list[tuple[float, int]]) -> float:
    """The longest time [s] between a rise of the registered count and the next (or the
    last line), of (seconds, registered) pairs from progress lines."""
    longest, since, last = 0.0, counts[0][0], counts[0][1]
    for t, n in counts[1:]:
        longest = max(longest, t - since)
        if n > last:
            since, last = t, n
    return round(longest, 2)


def _load() -> float:
    return round(os.getloadavg()[0], 1)


def _variant_runs(name: str, code: Path, import_dir: Path | None, cache: Path, work: Path,
                  args) -> dict:
    """The cold run (only when the variant's cache is empty) of one variant."""
    cold_possible = not args.default_caches and not (cache / "numba").exists()
    load = _load()
    cold = first_registration_s(cache, work / f"{name}-cold", args.robots, args.timeout, code,
                                import_dir, args.cold_follow) if cold_possible else None
    print(f"{name} cold (load {load}): {cold}", file=sys.stderr)
    return {"cold": cold, "cold_load": load, "warm": [], "warm_load": []}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=3)
    parser.add_argument("--timeout", type=float, default=300.0, metavar="S")
    parser.add_argument("--baseline", type=Path, default=None, metavar="DIR",
                        help="another checkout of mrmap, measured the same way, interleaved")
    parser.add_argument("--warm-runs", type=int, default=1, metavar="N")
    parser.add_argument("--cache-root", type=Path, default=None, metavar="DIR",
                        help="keep the variants' caches here (default: a temporary folder)")
    parser.add_argument("--default-caches", action="store_true",
                        help="warm runs only, each checkout with numba's cache in its own "
                             "__pycache__ folders (already filled: no cold run)")
    parser.add_argument("--cold-follow", type=float, default=0.0, metavar="S",
                        help="the cold run goes on S s after its first registration: the "
                             "longest stall of the registered count in them")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="mrmap-startup-") as tmp:
        work = Path(tmp)
        caches = args.cache_root or work / "cache"
        variants = code_variants(work, args.baseline)
        runs = {name: _variant_runs(name, code, imp, caches / name, work, args)
                for name, (code, imp) in variants.items()}
        for k in range(args.warm_runs):  # interleaved, so load swings hit both alike
            for name, (code, imp) in variants.items():
                load = _load()
                cache = None if args.default_caches else caches / name
                warm = first_registration_s(cache, work / f"{name}-warm{k}",
                                            args.robots, args.timeout, code, imp)
                print(f"{name} warm {k} (load {load}): {warm}", file=sys.stderr)
                runs[name]["warm"].append(warm)
                runs[name]["warm_load"].append(load)
    print(json.dumps(_summary(runs, args)))
    return 0


def _summary(runs: dict, args) -> dict:
    def figures(r: dict) -> dict:
        cold = r["cold"]["first_registration_s"] if r["cold"] else None
        warms = [w["first_registration_s"] for w in r["warm"]]
        warm = statistics.median(warms) if warms and None not in warms else None
        return {"first_registration_cold_s": cold, "first_registration_warm_s": warm,
                "warm_runs_s": warms, "load_cold": r["cold_load"], "load_warm": r["warm_load"],
                "cold_messages": r["cold"]["messages"] if r["cold"] else None,
                "cold_longest_stall_s": (r["cold"] or {}).get("longest_stall_s"),
                "cold_followed_s": (r["cold"] or {}).get("followed_s"),
                "warm_messages": [w["messages"] for w in r["warm"]]}

    cur = figures(runs["current"])
    c, w = cur["first_registration_cold_s"], cur["first_registration_warm_s"]
    out = {"bench": "startup", "robots": args.robots, **cur,
           "cold_target_s": COLD_TARGET_S, "warm_target_s": WARM_TARGET_S,
           "cold_target_met": c is not None and c <= COLD_TARGET_S,
           "warm_target_met": w is not None and w <= WARM_TARGET_S,
           "cold_over_warm": round(c / w, 2) if c and w else None}
    if "baseline" in runs:
        base = figures(runs["baseline"])
        bw, bc = base["first_registration_warm_s"], base["first_registration_cold_s"]
        out["baseline"] = base
        out["warm_over_baseline"] = round(w / bw, 2) if w and bw else None
        out["cold_over_baseline"] = round(c / bc, 2) if c and bc else None
    return out


if __name__ == "__main__":
    sys.exit(main())
