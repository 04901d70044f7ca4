"""A loop-closure center's shutdown: SIGTERM -> exit while its loop thread is behind.

    python3 -m bench.shutdown [--registrations 3000] [--rounds 1] [--baseline DIR]

A real `mrmap center` (loop closure on, an out folder: WAL, map, trajectories) gets one
robot's recorded registrations (bench/record.py, as bench.capacity's flood) flat out; once
the writer has applied them all (the loop thread is then far behind it), SIGTERM, and the
seconds to its exit. With --baseline (a checkout, e.g. `git archive <commit> | tar -x -C
DIR`) the same run of that code alternates with this one's (bench/checkouts.py), so the
ratio is side by side. The figure to meet: the exit within docker stop's 10 s grace
(`met`). Prints one JSON line last. Measures only; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

if not __package__:  # run as `python bench/NAME.py`: `bench` lives in the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

GRACE_S = 10.0  # [s] docker stop's default grace before its SIGKILL
KILL_AFTER_S = 90.0  # [s] a center still up this long after SIGTERM is killed (-9)


def stop_time(work: Path, registrations: int, import_dir: Path | None) -> dict:
    """One run of the code `import_dir` makes `mrmap` (None: this checkout): seconds from
    SIGTERM to the center's exit, its exit code and its graph's size at exit."""
    import zenoh

    from bench.capacity import _registrations
    from bench.record import load_or_record
    from mrmap.center.config import CenterConfig, RobotEntry
    from mrmap.deploy.distributed import (
        ChildProcesses,
        center_argv,
        free_port,
        member_conf,
        wait_for,
    )
    from mrmap.protocol import keys
    from mrmap.protocol.codec import decode, encode
    from mrmap.protocol.messages import Stats

    rec = load_or_record("office_maze", 3, 120.0, 0)
    port = free_port()
    out = work / "center"
    cfg = CenterConfig(robots=(RobotEntry("r0", (0.0, 0.0, 0.0)),), out_dir=out,
                       save_period_s=0.0, stats_period_s=0.1)
    toml = "\n".join(line for line in cfg.to_toml().splitlines()  # a baseline may not know it
                     if not line.startswith("shutdown_budget_s")) + "\n"
    (work / "center.toml").write_text(toml)
    children = ChildProcesses(work / "logs")
    env = {"PYTHONPATH": str(import_dir)} if import_dir is not None else None
    children.start("center", center_argv(work / "center.toml", port), env=env)
    applied = [0]
    lock = threading.Lock()

    def on_stats(sample):
        stats = decode(sample.payload.to_bytes(), expected_type=Stats)
        with lock:
            applied[0] = sum(stats.registered.values()) + sum(stats.rejected.values())

    try:
        with zenoh.open(zenoh.Config.from_json5(member_conf(port))) as session:
            sub = session.declare_subscriber(keys.center_stats_key("default"), on_stats)
            wait_for(lambda: any(r.ok is not None for r in session.liveliness().get(
                keys.alive_center_key("default"), timeout=1.0)), 180, "the center", children)
            pub = session.declare_publisher(keys.register_key("default", "r0"),
                                            reliability=zenoh.Reliability.RELIABLE,
                                            congestion_control=zenoh.CongestionControl.BLOCK)
            time.sleep(0.5)  # the center's subscriber reaches this peer
            gen = _registrations(rec, 0, uuid.uuid4().hex[:16], True)
            for _ in range(registrations):
                pub.put(encode(next(gen)))
            wait_for(lambda: applied[0] >= registrations, 120, "the registrations applied",
                     children)
            sub.undeclare()
        t0 = time.monotonic()
        code = children.stop("center", KILL_AFTER_S)
        stop_s = time.monotonic() - t0
    finally:
        children.stop_all()
    summary = {}
    if (out / "loop_closure.json").is_file():
        summary = json.loads((out / "loop_closure.json").read_text())["summary"]
    return {"stop_s": round(stop_s, 2), "exit_code": code, "nodes": summary.get("nodes"),
            "final_render": summary.get("final_render"), "map_saved": (out / "map.pgm").is_file()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--registrations", type=int, default=4500,
                   help="published (the recording holds 4,800; applied or refused)")
    p.add_argument("--rounds", type=int, default=1, help="runs of each variant, alternating")
    p.add_argument("--baseline", type=Path, default=None, metavar="DIR",
                   help="a checkout of the code to compare with (run side by side)")
    args = p.parse_args(argv)
    import os

    from bench.checkouts import code_variants

    work = Path(tempfile.mkdtemp(prefix="mrmap_shutdown_"))
    runs: dict[str, list[dict]] = {}
    try:
        variants = code_variants(work, args.baseline)
        for r in range(args.rounds):
            for name, (_code, import_dir) in variants.items():
                run_dir = work / f"{name}_{r}"
                run_dir.mkdir()
                runs.setdefault(name, []).append(stop_time(run_dir, args.registrations,
                                                           import_dir))
                print(f"{name}: {runs[name][-1]}", file=sys.stderr)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    worst = max(run["stop_s"] for run in runs["current"])
    result = {"registrations": args.registrations, "grace_s": GRACE_S,
              "stop_s": worst, "met": worst <= GRACE_S and
              all(run["exit_code"] == 0 for run in runs["current"]), "runs": runs,
              "load_avg_1min": os.getloadavg()[0]}
    if "baseline" in runs:
        base = max(run["stop_s"] for run in runs["baseline"])
        result["baseline_stop_s"] = base
        result["stop_ratio"] = round(worst / base, 3) if base > 0 else None
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
