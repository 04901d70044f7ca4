"""Latency of a robot driver's stream through the distributed system, a ROS 2 robot on
rmw_zenoh against mrmap's own msgpack driver, side by side in one run (one fleet after the
other), or one fleet alone:

    python3 -m bench.latency --source ros2 [--duration 30] [--robots 3] [--fleets ros2,zenoh]

Per fleet, runs `mrmap center` (with --ros2 for the ROS 2 fleet: the bridge publishes /map,
poses and TF while it is measured), N `mrmap sim-robot` drivers (own body, 40 Hz, paced;
--ros2: LaserScan + Odometry CDR on rmw_zenoh keys with attachments) and N `mrmap agent`
(--source ros2 / zenoh). Latency per registered scan, both fleets from the same start: the
driver's put (the rmw_zenoh attachment's source timestamp; the msgpack driver's Zenoh
timestamp of the put) -> registered -> its ack and tiles back at the agent. Per stage (each
robot's p50 / p99, the worst robot shown): link (put -> the agent's callback), decode,
to_agent (put -> the agent loop has the frame), capture_to_put (put -> the registration
sent: includes matching), ack_rtt (registration sent -> its ack). Reports p50 / p99 per
fleet, their ratio, the target (p99 <= 25 ms), scans dropped for a newer one (--drop-late,
default one scan period: an agent behind real time skips to the newest) and the load
average; one JSON line last. The drivers stop together (bench/fleet_stop.py): each publishes
nothing from one instant on (DRIVER_START_ALLOWANCE_S + --duration after their launch) and
stays up a second after it, and only registrations captured before it count (`p99_all_ms`:
every sample, as before the rule).
Measures only.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

SOURCES = ("ros2", "zenoh")
STAGES = ("link", "decode", "to_agent")  # the source's stages_ms (robot_agent.stage_times)
TARGET_P99_MS = 25.0
DRIVER_START_ALLOWANCE_S = 6.0  # [s] a driver process's start-up (imports, body, session: 2-7 s)


def run_source(source: str, robots: int, duration: float, seed: int, out: Path,
               bridge: bool | None = None, drop_late_s: float = 0.0) -> dict:
    """One fleet's run; bridge: the center runs --ros2 (None: for the ROS 2 fleet only)."""
    import zenoh

    from bench.fleet_stop import latencies_before, plan_stop, sensing_windows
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
    bridge = ros2 if bridge is None else bridge
    with supervised(children):
        with zenoh.open(zenoh.Config.from_json5(member_conf(port))) as session:
            watch = FleetWatch(session)
            children.start("center", center_argv(center_toml, port) + (["--ros2"] if bridge
                                                                       else []))
            wait_for(lambda: watch.center_alive, CENTER_START_TIMEOUT_S, "the center",
                     children)
            for spec in specs:
                x, y, th = spec.start_pose
                argv = cli_argv("agent", "--robot", spec.robot_id, "--source", source,
                                f"--initial-pose={x!r},{y!r},{th!r}", "--idle-exit", "3",
                                "--out", str(out / "agents"), "--drop-late",
                                str(drop_late_s), *endpoint)
                if ros2:
                    argv += ["--ros-namespace", f"/{spec.robot_id}"]
                children.start(f"agent_{spec.robot_id}", argv)
            wait_for(lambda: len(watch.alive) >= robots, 120, "the agents", children)
            time.sleep(2.0)  # their subscribers' routes
            stop_at = plan_stop(out, DRIVER_START_ALLOWANCE_S, duration)
            for spec in specs:
                children.start(f"driver_{spec.robot_id}", cli_argv(
                    "sim-robot", "--robot", spec.robot_id, "--world", opts.world,
                    "--fleet-size", str(robots), "--seed", str(seed), "--duration",
                    str(2.0 * (duration + DRIVER_START_ALLOWANCE_S)), "--stop-at",
                    f"{stop_at:.4f}", *endpoint, *(["--ros2"] if ros2 else [])))
            names = set(children.procs) - {"center"}
            deadline = time.monotonic() + duration + 300.0
            while any(children.procs[n].poll() is None for n in names):
                check_children(children, allow_exit=names)
                if time.monotonic() > deadline:
                    break
                time.sleep(0.2)
            stop_center(children)
    summaries = load_agent_summaries(out / "agents", [s.robot_id for s in specs])
    samples = np.asarray(latencies_before(summaries.values(), stop_at), dtype=np.float64)
    whole = np.concatenate([np.asarray(s["latency_samples_ms"], dtype=np.float64)
                            for s in summaries.values()])  # every sample, as before the stop
    return {"source": source, "center_ros2_bridge": bridge, "samples": int(samples.size),
            "sensed_s": sensing_windows(summaries.values(), stop_at),
            "p50_ms": float(np.percentile(samples, 50)) if samples.size else None,
            "p99_ms": float(np.percentile(samples, 99)) if samples.size else None,
            "p99_all_ms": float(np.percentile(whole, 99)) if whole.size else None,
            "samples_all": int(whole.size),
            "scans": {rid: s["scans"] for rid, s in summaries.items()},
            "registered": {rid: s["acked"] for rid, s in summaries.items()},
            "stages_ms": stage_table(summaries),
            "extrapolated": sum(s["source"].get("extrapolated", 0)
                                for s in summaries.values()),
            "unpaired": sum(s["source"].get("unpaired", 0) for s in summaries.values()),
            "dropped": {rid: s["source"].get("dropped", 0) for rid, s in summaries.items()}}


def stage_table(summaries: dict) -> dict:
    """{stage: {"p50": median of the robots' p50, "p99": the worst robot's p99}} [ms]."""
    per_stage: dict[str, list[dict]] = {}
    for s in summaries.values():
        for stage in STAGES:
            got = s["source"].get("stages_ms", {}).get(stage)
            if got:
                per_stage.setdefault(stage, []).append(got)
        for stage in ("capture_to_put_ms", "ack_rtt_ms"):
            if s.get(stage, {}).get("n"):
                per_stage.setdefault(stage.removesuffix("_ms"), []).append(s[stage])
    return {stage: {"p50": round(float(np.median([r["p50"] for r in rows])), 3),
                    "p99": round(max(r["p99"] for r in rows), 3)}
            for stage, rows in per_stage.items()}


def main(args) -> int:
    import tempfile

    out = args.out or Path(tempfile.mkdtemp(prefix="mrmap_driver_latency_"))
    fleets = [f.strip() for f in str(getattr(args, "fleets", ",".join(SOURCES))).split(",")
              if f.strip()]
    unknown = sorted(set(fleets) - set(SOURCES))
    if unknown or not fleets:
        print(f"bench.latency: --fleets {args.fleets!r}: give ros2, zenoh or ros2,zenoh")
        return 2
    rows, loads = {}, {}
    for source in fleets:
        bridge = {"fleet": None, "both": True, "none": False}[getattr(args, "ros2_bridge",
                                                                      "fleet")]
        rows[source] = run_source(source, args.robots, args.duration, args.seed, out / source,
                                  bridge, getattr(args, "drop_late", 0.0))
        loads[source] = round(os.getloadavg()[0], 2)
        r = rows[source]
        print(f"{source:6s} p50 {r['p50_ms']:.2f} ms  p99 {r['p99_ms']:.2f} ms  "
              f"({r['samples']} scans, load {loads[source]})")
        for stage, v in r["stages_ms"].items():
            print(f"    {stage:15s} p50 {v['p50']:8.3f} ms  p99 {v['p99']:8.3f} ms")
    ros2, own = rows.get("ros2"), rows.get("zenoh")
    ratio = ros2["p99_ms"] / own["p99_ms"] if ros2 and own and own["p99_ms"] else None
    print(json.dumps({"bench": "latency", "source": "ros2", "fleets": fleets,
                      "robots": args.robots, "rate_hz": 40, "rows": rows,
                      "p99_ratio_ros2_to_msgpack": ratio, "target_p99_ms": TARGET_P99_MS,
                      "meets_target": {f: r["p99_ms"] is not None
                                       and r["p99_ms"] <= TARGET_P99_MS
                                       for f, r in rows.items()},
                      "load_avg_1min_after": loads, "out": str(out)}))
    return 0
