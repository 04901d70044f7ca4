"""Latency of a robot driver's stream through the distributed system, a ROS 2 robot on
rmw_zenoh against mrmap's own msgpack driver, side by side in one run:

    python3 -m bench.latency --source ros2 [--duration 30] [--robots 3]

Per source, runs `mrmap center` (with --ros2 for the ROS 2 run: the bridge publishes /map,
poses and TF while it is measured), N `mrmap sim-robot` drivers (own body, 40 Hz, paced;
--ros2: LaserScan + Odometry CDR on rmw_zenoh keys with attachments) and N `mrmap agent`
(--source ros2 / zenoh). Latency per scan: the driver's put (the rmw_zenoh attachment's
source timestamp; the msgpack driver: the scan's arrival, so the ROS 2 figure includes the
link and the CDR decoding, the msgpack one does not) -> registered -> its ack and tiles
back at the agent. Reports p50 / p99 per source, their ratio, the target (p99 <= 25 ms) and
the load average; one JSON line last. Measures only.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

SOURCES = ("ros2", "zenoh")
TARGET_P99_MS = 25.0


def run_source(source: str, robots: int, duration: float, seed: int, out: Path) -> dict:
    import zenoh

    from mrmap.deploy.demo_options import DemoOptions
    from mrmap.deploy.distributed import (
        CENTER_START_TIMEOUT_S,
        ChildProcesses,
        FleetWatch,
        center_argv,
        check_children,
        cli_argv,
        free_port,
        member_conf,
        stop_center,
        supervised,
        wait_for,
    )
    from mrmap.deploy.fleet import load_agent_summaries, write_center_toml
    from mrmap.deploy.serial import mapping_config
    from mrmap.sim2d.world import load_world

    opts = DemoOptions(robots=robots, duration=duration, seed=seed, out=out, progress=False)
    world = load_world(opts.world)
    specs = world.default_robots(robots, seed=seed)
    center_toml = write_center_toml(out, {r.robot_id: r.start_pose for r in specs},
                                    mapping_config(opts), fast=opts.fast, save_period_s=10.0)
    port = free_port()
    endpoint = ["--connect", f"tcp/127.0.0.1:{port}", "--listen", "tcp/127.0.0.1:0"]
    children = ChildProcesses(out / "logs")
    ros2 = source == "ros2"
    with supervised(children):
        with zenoh.open(zenoh.Config.from_json5(member_conf(port))) as session:
            watch = FleetWatch(session)
            children.start("center", center_argv(center_toml, port) + (["--ros2"] if ros2
                                                                       else []))
            wait_for(lambda: watch.center_alive, CENTER_START_TIMEOUT_S, "the center",
                     children)
            for spec in specs:
                x, y, th = spec.start_pose
                argv = cli_argv("agent", "--robot", spec.robot_id, "--source", source,
                                "--initial-pose", f"{x!r},{y!r},{th!r}", "--idle-exit", "3",
                                "--out", str(out / "agents"), *endpoint)
                if ros2:
                    argv += ["--ros-namespace", f"/{spec.robot_id}"]
                children.start(f"agent_{spec.robot_id}", argv)
            wait_for(lambda: len(watch.alive) >= robots, 120, "the agents", children)
            time.sleep(2.0)  # their subscribers' routes
            for spec in specs:
                children.start(f"driver_{spec.robot_id}", cli_argv(
                    "sim-robot", "--robot", spec.robot_id, "--world", opts.world,
                    "--fleet-size", str(robots), "--seed", str(seed), "--duration",
                    str(duration), *endpoint, *(["--ros2"] if ros2 else [])))
            names = set(children.procs) - {"center"}
            deadline = time.monotonic() + duration + 300.0
            while any(children.procs[n].poll() is None for n in names):
                check_children(children, allow_exit=names)
                if time.monotonic() > deadline:
                    break
                time.sleep(0.2)
            stop_center(children)
    summaries = load_agent_summaries(out / "agents", [s.robot_id for s in specs])
    samples = np.concatenate([np.asarray(s["latency_samples_ms"], dtype=np.float64)
                              for s in summaries.values()])
    return {"source": source, "samples": int(samples.size),
            "p50_ms": float(np.percentile(samples, 50)) if samples.size else None,
            "p99_ms": float(np.percentile(samples, 99)) if samples.size else None,
            "scans": {rid: s["scans"] for rid, s in summaries.items()},
            "registered": {rid: s["acked"] for rid, s in summaries.items()}}


def main(args) -> int:
    import tempfile

    out = args.out or Path(tempfile.mkdtemp(prefix="mrmap_driver_latency_"))
    rows = {}
    for source in SOURCES:
        rows[source] = run_source(source, args.robots, args.duration, args.seed, out / source)
        r = rows[source]
        print(f"{source:6s} p50 {r['p50_ms']:.2f} ms  p99 {r['p99_ms']:.2f} ms  "
              f"({r['samples']} scans)")
    ros2, own = rows["ros2"], rows["zenoh"]
    ratio = ros2["p99_ms"] / own["p99_ms"] if own["p99_ms"] else None
    print(json.dumps({"bench": "latency", "source": "ros2", "robots": args.robots,
                      "rate_hz": 40, "rows": rows, "p99_ratio_ros2_to_msgpack": ratio,
                      "target_p99_ms": TARGET_P99_MS,
                      "meets_target": ros2["p99_ms"] is not None
                      and ros2["p99_ms"] <= TARGET_P99_MS,
                      "load_avg_1min": os.getloadavg()[0], "out": str(out)}))
    return 0
