"""Two viewers' cost on ONE fleet, side by side: this checkout's `mrmap view` and a
baseline checkout's (--baseline DIR, imported through PYTHONPATH as bench.checkouts does),
both attached to the same paced distributed fleet (center + N agents with their own
bodies, as bench.viewer), each with a page client (the page's WebSocket, timing asked) and
a Foxglove server with no client and an MCAP recording (as bench.viewer's viewer). The
same tiles, poses and scans reach both at the same instants, so their CPU ratio is the
code's, not the machine's moment (the fleet is loaded by two viewers: its own figures are
not bench.viewer's).

    python3 -m bench.viewer_pair --baseline DIR [--robots 12] [--duration 30]
                                 [--viewer-nice N]

Per viewer: CPU [% of one core] over the fleet's sensing window (/proc/<pid>/stat), the
tile-to-page latency (bench.viewer.tile_to_page_latency against one Zenoh stamper), the
page's tile frames and records, the recording's size per robot-minute and whether it kept
up. `cpu_ratio`: current / baseline (< 1: the current viewer is cheaper). Prints each
viewer on stderr and one JSON line last. Measures only.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

if not __package__:  # run as `python bench/viewer_pair.py`
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.checkouts import code_variants  # noqa: E402 - after the path fix above
from bench.scaling import SCAN_PERIOD_S, lidar_starts, start_at_for  # noqa: E402


def process_cpu_s(pid: int) -> float | None:
    """A process's CPU seconds so far (user + system, its threads included)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2:].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def viewer_argv(port: int, http_port: int, fox_port: int, record: Path,
                nice: int | None) -> list[str]:
    from mrmap.deploy.distributed import cli_argv

    argv = cli_argv("view", "--connect", f"tcp/127.0.0.1:{port}", "--listen",
                    "tcp/127.0.0.1:0", "--http", f"127.0.0.1:{http_port}",
                    "--foxglove", f"127.0.0.1:{fox_port}", "--record", str(record),
                    "--preset", "simulation")
    return argv + (["--nice", str(nice)] if nice is not None else [])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--baseline", type=Path, required=True, metavar="DIR",
                   help="a checkout of the code to compare with (e.g. git archive of main)")
    p.add_argument("--robots", type=int, default=12)
    p.add_argument("--duration", type=float, default=30.0, help="seconds of the fleet's run")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--viewer-nice", type=int, default=None, metavar="N",
                   help="both viewers' --nice (default: their own default)")
    args = p.parse_args(argv)
    if not (args.baseline / "deploy" / "viewer").is_dir():
        print(f"bench.viewer_pair: --baseline {args.baseline} holds no mrmap checkout "
              "(deploy/viewer/ missing); give a git archive of the code to compare with",
              file=sys.stderr)
        return 2

    from bench.scaling import warm_kernel_caches
    from bench.viewer import (
        TileArrivals,
        _page_tiles,
        _recording,
        _zenoh_tiles,
        tile_to_page_latency,
    )
    from mrmap.deploy.demo_options import DemoOptions
    from mrmap.deploy.distributed import (
        ChildProcesses,
        free_port,
        run_distributed_demo,
        wait_for_port,
    )

    warm_kernel_caches()
    work = Path(tempfile.mkdtemp(prefix=f"mrmap_viewer_pair_{args.robots}_"))
    variants = code_variants(work, args.baseline)
    port = free_port()
    viewers = {name: {"http": free_port(), "fox": free_port(), "record": work / f"{name}.mcap",
                      "page": TileArrivals(), "import": import_dir}
               for name, (_root, import_dir) in variants.items()}
    children = ChildProcesses(work / "logs")
    stop = threading.Event()
    center_tiles = TileArrivals()
    threads = [threading.Thread(target=_zenoh_tiles, args=(port, center_tiles, stop))]
    threads += [threading.Thread(target=_page_tiles, args=(v["http"], v["page"], stop))
                for v in viewers.values()]
    starts = lidar_starts(start_at_for(args.robots + 3), args.robots, False)
    window: dict = {}

    def attach() -> None:
        """Both viewers once the center listens; their CPU at the sensing window's ends."""
        wait_for_port(port, 120)
        for name, v in viewers.items():
            env = {"PYTHONPATH": str(v["import"])} if v["import"] is not None else None
            children.start(name, viewer_argv(port, v["http"], v["fox"], v["record"],
                                             args.viewer_nice), env=env)
        for at, edge in ((starts[0], "start"), (starts[0] + args.duration, "end")):
            if stop.wait(max(0.0, at - time.time())):
                return
            window[edge] = (time.monotonic(), {name: process_cpu_s(children.procs[name].pid)
                                               for name in viewers})

    attacher = threading.Thread(target=attach)
    for t in [*threads, attacher]:
        t.start()
    opts = DemoOptions(robots=args.robots, duration=args.duration, seed=args.seed,
                       out=work / "fleet", progress=False)
    load_before = os.getloadavg()[0]
    try:
        report = run_distributed_demo(opts, agent_extra=("--drop-late", str(SCAN_PERIOD_S)),
                                      fleet_bodies=False, start_at=starts, port=port)
    finally:
        attacher.join(args.duration + 180)
        codes = {name: children.stop(name, 60) for name in viewers if name in children.procs}
        stop.set()
        for t in threads:
            t.join(30)
    load_after = os.getloadavg()[0]
    dropped = [r.get("dropped", 0) for r in report["robots"].values()]
    handled = sum(r.get("captured", 0) - r.get("dropped", 0) for r in report["robots"].values())
    (t0, cpu0), (t1, cpu1) = window["start"], window["end"]
    rows = {}
    for name, v in viewers.items():
        frames = sum(len(x) for x in v["page"].by_tile.values())
        row = {"exit_code": codes.get(name),
               "cpu_percent": round(100 * (cpu1[name] - cpu0[name]) / (t1 - t0), 2)
               if cpu0[name] is not None and cpu1[name] is not None else None,
               "page_tile_records": frames,
               "tile_to_page": tile_to_page_latency(center_tiles, v["page"])}
        row.update(_recording(v["record"], args.robots, args.duration, handled))
        row.pop("recording_payload_bytes_by_kind", None)
        rows[name] = row
        print(f"[viewer pair] {name}: {json.dumps(row)}", file=sys.stderr, flush=True)
    current, base = rows["current"]["cpu_percent"], rows["baseline"]["cpu_percent"]
    print(json.dumps({
        "bench": "viewer_pair", "robots": args.robots, "duration_s": args.duration,
        "baseline": str(args.baseline), "viewer_nice": args.viewer_nice,
        "cpu_ratio": round(current / base, 3) if current and base else None,
        "dropped_per_robot": round(sum(dropped) / max(1, len(dropped)), 1),
        "center_tile_versions": sum(len(x) for x in center_tiles.by_tile.values()),
        "load_1min_start_end": [round(load_before, 2), round(load_after, 2)],
        "viewers": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
