"""`mrmap agent` with the matching thread's CPU split by stage: run as the agent's command
(`python -m bench.agent_stages <mrmap agent arguments>`, which bench.fleet_cpu --stages
does for every agent). Each stage's function is wrapped to add the thread's CPU time
(time.thread_time, ~5 us a call here) it took; at exit `stages_<robot>.json` goes into the
folder named by the environment variable MRMAP_STAGES_OUT: {stage: [calls, cpu_s]}.

Stages (nested ones are inside their parents): next_frame (the in-process sim body:
physics, driver, lidar cast, pacing), of which sim.step, sim.scan (lidar and noise),
sim.cast (the caster with the noise and clipping, one compiled call), sim.command (the
driver's reaction); replica.apply_pending (tile installs), of which replica.drain (taking
the tile channels), replica.decode, replica.install, replica.write_back; tracker.step
(PositionUpdate + Optimization + gate); replica.look_at (the view), of which tiles.follow
(subscriptions); publish (pose and truth puts, TUM lines); sender.service /
sender.handle_acks / sender.send; replica.register (own registrations); corrections;
outbox.append (writing a registration into the durable outbox file) and tum.flush (the
trajectory files); the whole loop as loop. Beside the CPU, each stage's wall time, longest
call and calls over SLOW_CALL_S: a stage whose wall time far exceeds its CPU
waited (for a core, the GIL or the disk).
"""

from __future__ import annotations

import atexit
import json
import os
import runpy
import sys
import time
from pathlib import Path

OUT_ENV = "MRMAP_STAGES_OUT"
SLOW_CALL_S = 0.010  # a call taking longer than this [wall s] is counted as slow


def _wrap(owner, name: str, label: str, totals: dict) -> None:
    inner = getattr(owner, name)

    def timed(*args, **kwargs):
        t0, w0 = time.thread_time(), time.perf_counter()
        try:
            return inner(*args, **kwargs)
        finally:
            wall = time.perf_counter() - w0
            row = totals.setdefault(label, [0, 0.0, 0.0, 0.0, 0])
            row[0] += 1
            row[1] += time.thread_time() - t0
            row[2] += wall
            row[3] = max(row[3], wall)
            row[4] += wall > SLOW_CALL_S

    setattr(owner, name, timed)


def instrument(totals: dict) -> None:
    """Wrap every stage's function (see the module docstring) to add into totals."""
    from mrmap.mapping import tracking
    from mrmap.protocol import tum
    from mrmap.robot_agent import (
        agent,
        corrections,
        outbox_store,
        registration_sender,
        replica,
        sources,
        tile_subscriptions,
    )
    from mrmap.sim2d import lidar, simulation

    sender = registration_sender.RegistrationSender
    stages = [
        (sources.SimSource, "next_frame", "next_frame"),
        (simulation.Simulation, "step", "sim.step"),
        (simulation.Simulation, "_scan_all", "sim.scan"),
        (lidar, "noisy_ranges", "sim.cast"),  # the cast, noise and clipping: one call
        (simulation.Simulation, "_command_all", "sim.command"),
        (replica.MapReplica, "apply_pending", "replica.apply_pending"),
        (replica.MapReplica, "drain_channel", "replica.drain"),
        (replica.MapReplica, "on_tile_sample", "replica.decode"),
        (replica.MapReplica, "_install", "replica.install"),
        (replica.MapReplica, "_write_back", "replica.write_back"),
        (replica.MapReplica, "look_at", "replica.look_at"),
        (replica.MapReplica, "register", "replica.register"),
        (tile_subscriptions.TileSubscriptions, "follow", "tiles.follow"),
        (tracking.RobotTracker, "step", "tracker.step"),
        (agent._Publish, "__call__", "publish"),
        (sender, "service", "sender.service"),
        (sender, "handle_acks", "sender.handle_acks"),
        (sender, "send", "sender.send"),
        (corrections.CorrectionInbox, "apply_due", "corrections"),
        (outbox_store.DurableOutbox, "_append", "outbox.append"),
        (tum.TumAppender, "flush", "tum.flush"),
        (agent, "_track_loop", "loop"),
    ]
    for owner, name, label in stages:
        _wrap(owner, name, label, totals)


def per_frame(paths: list[Path]) -> dict:
    """The stage files of a run summed: per stage, calls and CPU [us] per frame handed to
    the agent (next_frame's calls), over every agent; its wall time per frame (the CPU plus
    waiting: for a core, for the GIL, for I/O; next_frame's includes its pacing sleep), its
    longest call [ms] and the calls slower than SLOW_CALL_S."""
    totals: dict[str, list] = {}
    for path in paths:
        for label, (calls, cpu_s, wall_s, max_s, slow) in json.loads(path.read_text()).items():
            row = totals.setdefault(label, [0, 0.0, 0.0, 0.0, 0])
            row[0] += calls
            row[1] += cpu_s
            row[2] += wall_s
            row[3] = max(row[3], max_s)
            row[4] += slow
    frames = max(1, totals.get("next_frame", [1])[0])
    return {label: {"calls_per_frame": round(calls / frames, 3),
                    "cpu_us_per_frame": round(1e6 * cpu_s / frames, 1),
                    "wall_us_per_frame": round(1e6 * wall_s / frames, 1),
                    "max_ms": round(1e3 * max_s, 2), "slow_calls": slow}
            for label, (calls, cpu_s, wall_s, max_s, slow)
            in sorted(totals.items(), key=lambda kv: -kv[1][1])}


def main() -> int:
    if OUT_ENV not in os.environ or sys.argv[1:2] in (["-h"], ["--help"]):
        print(__doc__.strip())
        print(f"\n(needs {OUT_ENV}: the folder for the stage files)")
        return 0 if sys.argv[1:2] in (["-h"], ["--help"]) else 2
    out = Path(os.environ[OUT_ENV])
    totals: dict = {}
    instrument(totals)
    robot = sys.argv[sys.argv.index("--robot") + 1] if "--robot" in sys.argv else "agent"

    def dump() -> None:
        (out / f"stages_{robot}.json").write_text(json.dumps(totals))

    atexit.register(dump)
    sys.argv = ["mrmap", *sys.argv[1:]]
    runpy.run_module("mrmap.deploy.cli", run_name="__main__")
    return 0


if __name__ == "__main__":
    sys.exit(main())
