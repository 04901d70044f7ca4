"""A fresh center writer's first batches on an empty map, their writer-thread CPU [ms]: in a
fresh process (round 0) against the same batches on a second fresh writer in that process
(round 1: new map, WAL, publishers), so round 0's excess is what a process pays once; and,
alternating process by process, with the writer path first run on scratch state
(bench/writer_scratch.py, variant `scratch`) against without (`none`): whether such a
warm-up would remove that excess.

    python3 -m bench.writer_first_batches [--pairs 3] [--batches 9] [--subscribers 3]

Each child process: the center's kernels loaded (center.server.warm_up), 75 registrations
of three simulated office_maze robots (true poses, one per robot every 8 scans), fed to a
MapWriter thread on a real Zenoh session (a declared publisher per tile, as the center's
link) one every 40 ms, with --subscribers processes subscribed to every key; per batch the
writer's on-CPU time (center/stage_clock.py's schedstat account) and the tiles it published.
Reported per variant: the sum over the first --batches batches of round 0 and of round 1
(medians over the pairs), round 0's excess, and scratch / none. One JSON line last.
Measures only.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

if not __package__:  # run as a file: `bench` lives in the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.stdin_children import close_and_wait  # noqa: E402

VARIANTS = ("none", "scratch")
_SUBSCRIBER = """
import sys, zenoh
from mrmap.protocol.endpoints import zenoh_config_json
s = zenoh.open(zenoh.Config.from_json5(zenoh_config_json("peer", connect=[sys.argv[1]])))
sub = s.declare_subscriber("**", lambda _sample: None)
print("ready", flush=True)
sys.stdin.read()
"""


def _registrations():
    from mrmap.protocol.messages import Registration
    from mrmap.robot_agent.sources import SimSource

    sources = {r: SimSource("office_maze", r, 3, 0, 6.0, True) for r in ("r0", "r1", "r2")}
    frames = {}
    for rid, source in sources.items():
        frames[rid] = []
        while (f := source.next_frame()) is not None:
            frames[rid].append(f)
    regs = [Registration(rid, "b" * 32, k // 8, f.stamp, f.true_pose, f.odom_pose, f.scan)
            for k in range(0, 200, 8) for rid in sources for f in (frames[rid][k],)]
    return regs, {rid: s.start_pose for rid, s in sources.items()}


def _one_writer(session, fleet: str, cfg, regs, starts, gap_s: float) -> dict:
    """A fresh writer fed `regs` one every gap_s; per batch: writer CPU [ms], tiles put."""
    from mrmap.center.config import RobotEntry
    from mrmap.center.first_tiles import first_tiles
    from mrmap.center.intake import QueuedRegistration
    from mrmap.center.ledger import RegistrationLedger
    from mrmap.center.server import _ZenohLink
    from mrmap.center.stage_clock import StageClock
    from mrmap.center.stats import CenterCounters
    from mrmap.center.wal import CenterWal, LastRegistrations
    from mrmap.center.writer import MapWriter, TileCache
    from mrmap.mapping.grid import TileStore
    from mrmap.protocol.geometry import TileGeometry

    g = cfg.grid
    with tempfile.TemporaryDirectory(prefix="mrmap_first_batches_") as d:
        geometry = TileGeometry(g.resolution, g.levels, g.tile_size)
        inbox: queue.Queue = queue.Queue()
        ledger = RegistrationLedger()
        wal = CenterWal(Path(d))
        wal.recover()
        link = _ZenohLink(session, fleet)
        link.declare_tiles(first_tiles(geometry, [RobotEntry(r, p) for r, p in starts.items()]))
        puts: list[float] = []
        put_tile = link.publish_tile

        def counted(tile, payload):
            puts.append(time.time())
            put_tile(tile, payload)

        link.publish_tile = counted
        writer = MapWriter(TileStore(geometry), cfg.register, inbox, ledger, CenterCounters(),
                           link, TileCache(), cfg.tile_max_rate_hz, 1.0, None, 0.0, wal=wal,
                           last=LastRegistrations(),
                           coarse_tile_max_rate_hz=cfg.coarse_tile_max_rate_hz)
        writer.stage_clock = StageClock()
        stop = threading.Event()
        thread = threading.Thread(target=writer.run, args=(stop,), daemon=True)
        thread.start()
        time.sleep(0.3)
        for reg in regs:
            ledger.admit(reg.robot_id, reg.boot_id, reg.seq)
            inbox.put(QueuedRegistration(reg, time.time()))
            time.sleep(gap_s)
        time.sleep(0.3)
        stop.set()
        thread.join(30)
        wal.close()
    summary = writer.stage_clock.summary()
    batches, seen = [], set()
    for rec, sched in zip(summary["records"], summary["writer_sched"], strict=True):
        if rec[4] in seen or not sched:
            continue
        seen.add(rec[4])
        batches.append({"cpu_ms": sched[0],
                        "tiles": sum(1 for t in puts if rec[5] <= t <= rec[6])})
    return {"batches": batches}


def child(variant: str, subscribers: int) -> dict:
    import zenoh

    from mrmap.center.config import CenterConfig
    from mrmap.center.server import warm_up
    from mrmap.deploy.distributed import free_port
    from mrmap.protocol.endpoints import zenoh_config_json

    cfg = CenterConfig()
    warm_up(cfg, loop_closure=False)
    regs, starts = _registrations()
    warm_cpu_ms = None
    if variant == "scratch":
        from bench.writer_scratch import warm_writer_path

        c0 = time.thread_time()
        warm_writer_path(cfg)
        warm_cpu_ms = round(1e3 * (time.thread_time() - c0), 2)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    procs = []
    with zenoh.open(zenoh.Config.from_json5(zenoh_config_json("peer", listen=[endpoint]))) \
            as session:
        try:
            for _ in range(subscribers):
                procs.append(subprocess.Popen([sys.executable, "-c", _SUBSCRIBER, endpoint],
                                              stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                              text=True))
            for proc in procs:
                proc.stdout.readline()
            time.sleep(2.0)  # their subscriptions reach this session
            rounds = [_one_writer(session, f"first{k}", cfg, regs, starts, 0.04)
                      for k in range(2)]
        finally:
            close_and_wait(procs, 20)
    return {"variant": variant, "warm_up_cpu_ms": warm_cpu_ms, "rounds": rounds}


def _median(values):
    v = sorted(values)
    return v[len(v) // 2] if v else None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--pairs", type=int, default=3, help="child processes per variant")
    p.add_argument("--batches", type=int, default=9, help="first batches summed")
    p.add_argument("--subscribers", type=int, default=3)
    p.add_argument("--child", choices=VARIANTS, default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child is not None:
        print(json.dumps(child(args.child, args.subscribers)))
        return 0
    root = Path(__file__).resolve().parents[1]
    runs: dict[str, list[dict]] = {v: [] for v in VARIANTS}
    for _ in range(args.pairs):
        for variant in VARIANTS:  # alternating, process by process
            out = subprocess.run([sys.executable, "-m", "bench.writer_first_batches",
                                  "--child", variant, "--subscribers", str(args.subscribers)],
                                 cwd=root, capture_output=True, text=True, timeout=600)
            if out.returncode != 0:
                print(f"bench.writer_first_batches: a {variant} child failed:\n{out.stderr}",
                      file=sys.stderr)
                return 1
            runs[variant].append(json.loads(out.stdout.strip().splitlines()[-1]))
    n = args.batches
    figures = {}
    for variant, children in runs.items():
        sums = [[round(sum(b["cpu_ms"] for b in c["rounds"][k]["batches"][:n]), 2)
                 for c in children] for k in range(2)]
        figures[variant] = {
            "round0_first_ms": sums[0], "round1_first_ms": sums[1],
            "round0_median_ms": _median(sums[0]), "round1_median_ms": _median(sums[1]),
            "round0_excess_ms": round(_median(sums[0]) - _median(sums[1]), 2),
            "first_tiles": [c["rounds"][0]["batches"][:n] and
                            [b["tiles"] for b in c["rounds"][0]["batches"][:n]]
                            for c in children],
            "steady_batch_cpu_ms": _median([b["cpu_ms"] for c in children
                                            for b in c["rounds"][0]["batches"][n:]]),
            "warm_up_cpu_ms": [c["warm_up_cpu_ms"] for c in children]}
    none, scratch = figures["none"], figures["scratch"]
    print(json.dumps({"bench": "writer_first_batches", "batches": n, "pairs": args.pairs,
                      "variants": figures,
                      "ratio_round0_scratch_to_none": round(scratch["round0_median_ms"]
                                                            / none["round0_median_ms"], 3),
                      "scratch_removes_excess": scratch["round0_excess_ms"]
                      < 0.5 * none["round0_excess_ms"],
                      "load_avg_1min": os.getloadavg()[0]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
