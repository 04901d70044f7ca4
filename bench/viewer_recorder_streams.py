"""What a viewer's and a recorder's subscriptions cost an agent's process, apart from the
fleet's noise: one agent-like publisher process (a 40 Hz frame loop putting what an agent
puts for viewers: its pose and truth every frame, a reliable registration every
REGISTER_EVERY frames, and the frame with its pose and truth to the agents' own raw-frame
stream, robot_agent.scan_stream.RawFrameStream, which sends only while a recorder's token
is up)
and, per mode, a stand-in receiver (bench.viewer_stand_ins null-observer at the viewer's
niceness, draining nothing):

- `none`: no receiver (every put finds no remote subscriber);
- `observer`: the viewer's subscriptions without a recording (registrations among them);
- `recorder`: the recorder's as well (the raw-frame keys and its token; the pose and truth
  ride in the raw frames);
- `recorder-pose-truth`: the recorder's and every robot's pose and truth keys (the recorder
  before the raw frames carried them; also what a viewer's `--poses stream` asks for).

Each process measures its own CPU (every thread: Python and Zenoh's) over the same window;
the publisher also its frame thread's CPU (the puts' share of an agent's frame). A mode's
cost is its CPU minus none's in the same pair; modes alternate, `--pairs` times.

    python3 -m bench.viewer_recorder_streams [--pairs 2] [--duration 20]
                                             [--modes observer,recorder]

Target: none here to meet, a figure to read: the recorder's cost per agent times the fleet's
robots against an agent's own CPU. The check that it can show nothing: `--modes
observer,observer` (the two observer runs' costs agree within their spread). Prints each run
on stderr and one JSON line last. Measures only.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

if not __package__:  # run as `python bench/viewer_recorder_streams.py`
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

NONE, OBSERVER, RECORDER = "none", "observer", "recorder"
RECORDER_POSE_TRUTH = "recorder-pose-truth"  # the recorder's and the 40 Hz pose, truth keys
MODES = (OBSERVER, RECORDER, RECORDER_POSE_TRUTH)
FRAME_PERIOD_S = 0.025  # an agent's 40 Hz scans
REGISTER_EVERY = 10  # ~4 registrations a second a robot, as the 12-robot fleet sends
START_MARGIN_S = 4.0  # [s] both processes up and matched before the window opens
ROBOT_ID = "r0"


def _scan(stamp: float, rng) -> object:
    from mrmap.protocol.messages import Scan
    from mrmap.sim2d.config import LidarConfig

    lidar = LidarConfig()
    ranges = rng.uniform(0.5, lidar.range_max, lidar.beams).astype(np.float32)
    return Scan(stamp, lidar.angle_min, lidar.angle_increment, 0.1, lidar.range_max, ranges)


def _publisher(port: int, start_at: float, duration_s: float) -> dict:
    """The agent's side until start_at + duration_s; its CPU over [start_at, end]."""
    import zenoh

    from mrmap.protocol import keys
    from mrmap.protocol.codec import encode
    from mrmap.protocol.endpoints import zenoh_config_json
    from mrmap.protocol.messages import PoseStamped, Registration
    from mrmap.robot_agent.scan_stream import RawFrameStream

    rng = np.random.default_rng(0)
    conf = zenoh_config_json("peer", listen=[f"tcp/127.0.0.1:{port}"])
    with zenoh.open(zenoh.Config.from_json5(conf)) as session:
        pose_pub = session.declare_publisher(keys.pose_key("default", ROBOT_ID))
        truth_pub = session.declare_publisher(keys.truth_key("default", ROBOT_ID))
        register = session.declare_publisher(
            keys.register_key("default", ROBOT_ID), reliability=zenoh.Reliability.RELIABLE,
            congestion_control=zenoh.CongestionControl.BLOCK)
        raw = RawFrameStream(session, "default", ROBOT_ID)
        scans = [_scan(0.0, rng) for _ in range(8)]
        frames = window_frames = raw0 = 0
        c0 = t0 = f0 = None
        next_at = time.monotonic()
        end = start_at + duration_s
        while time.time() < end:
            if c0 is None and time.time() >= start_at:
                c0, f0, t0, window_frames, raw0 = time.process_time(), time.thread_time(), \
                    time.monotonic(), frames, raw.sent
            stamp = time.time()
            pose = (0.01 * frames, 0.0, 0.0)
            scan = scans[frames % len(scans)]
            pose_pub.put(encode(PoseStamped(ROBOT_ID, stamp, pose)))
            truth_pub.put(encode(PoseStamped(ROBOT_ID, stamp, pose)))
            if frames % REGISTER_EVERY == 0:
                register.put(encode(Registration(ROBOT_ID, "b0", frames // REGISTER_EVERY + 1,
                                                 stamp, pose, pose, scan, stamp)))
            raw.offer(scan, stamp, pose, pose, pose)
            frames += 1
            next_at += FRAME_PERIOD_S
            time.sleep(max(0.0, next_at - time.monotonic()))
        wall = time.monotonic() - t0
        row = {"cpu_percent": round(100 * (time.process_time() - c0) / wall, 3),
               "frame_thread_cpu_percent": round(100 * (time.thread_time() - f0) / wall, 3),
               "frames": frames - window_frames, "raw_frames_sent": raw.sent - raw0}
        raw.close()
        return row


def run_once(mode: str, duration_s: float) -> dict:
    from bench.viewer_pair import process_cpu_s
    from mrmap.deploy.distributed import free_port

    port = free_port()
    start_at = time.time() + START_MARGIN_S
    root = str(Path(__file__).resolve().parents[1])
    receiver = None
    if mode != NONE:
        argv = [sys.executable, "-m", "bench.viewer_stand_ins", "null-observer", "--port",
                str(port), *{RECORDER: ("--recorder",),
                             RECORDER_POSE_TRUTH: ("--recorder", "--pose-truth")}.get(mode, ())]
        receiver = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                    cwd=root)
    receiver_cpu = []
    try:
        publisher = subprocess.Popen(
            [sys.executable, "-m", "bench.viewer_recorder_streams", "--publisher",
             "--port", str(port), "--start-at", str(start_at), "--duration", str(duration_s)],
            stdout=subprocess.PIPE, text=True, cwd=root)
        if receiver is not None:  # its CPU over the publisher's window, from /proc
            for at in (start_at, start_at + duration_s):
                time.sleep(max(0.0, at - time.time()))
                receiver_cpu.append((time.monotonic(), process_cpu_s(receiver.pid)))
        out, _ = publisher.communicate(timeout=duration_s + 120)
        row = json.loads(out.strip().splitlines()[-1])
    finally:
        if receiver is not None:
            receiver.communicate(timeout=30)
    row["mode"] = mode
    if len(receiver_cpu) == 2 and None not in (receiver_cpu[0][1], receiver_cpu[1][1]):
        (t0, c0), (t1, c1) = receiver_cpu
        row["receiver_cpu_percent"] = round(100 * (c1 - c0) / (t1 - t0), 3)
    return row


def summary(rows: list[dict], modes: list[str]) -> dict:
    """Per mode: its costs over none's, pair by pair (publisher, frame thread), and the
    receiver's CPU."""
    out: dict = {}
    pairs = [rows[k:k + 1 + len(modes)] for k in range(0, len(rows), 1 + len(modes))]
    for k, mode in enumerate(modes):
        cost = [p[1 + k]["cpu_percent"] - p[0]["cpu_percent"] for p in pairs]
        frame = [p[1 + k]["frame_thread_cpu_percent"] - p[0]["frame_thread_cpu_percent"]
                 for p in pairs]
        out[f"{mode}#{k}" if modes.count(mode) > 1 else mode] = {
            "publisher_cost_percent": [round(c, 3) for c in cost],
            "frame_thread_cost_percent": [round(c, 3) for c in frame],
            "receiver_cpu_percent": [p[1 + k].get("receiver_cpu_percent") for p in pairs]}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--pairs", type=int, default=2)
    p.add_argument("--duration", type=float, default=20.0, help="seconds per run")
    p.add_argument("--modes", default=f"{OBSERVER},{RECORDER}",
                   help=f"comma list of {', '.join(MODES)} (each pair runs none first)")
    p.add_argument("--publisher", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--port", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--start-at", type=float, default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.publisher:
        print(json.dumps(_publisher(args.port, args.start_at, args.duration)))
        return 0
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    if not modes or any(m not in MODES for m in modes):
        print(f"bench.viewer_recorder_streams: --modes {args.modes!r}: use "
              f"{', '.join(MODES)}", file=sys.stderr)
        return 2
    rows = []
    for _ in range(args.pairs):
        for mode in (NONE, *modes):
            row = run_once(mode, args.duration)
            rows.append(row)
            print(f"[recorder streams] {json.dumps(row)}", file=sys.stderr, flush=True)
    print(json.dumps({"bench": "viewer_recorder_streams", "duration_s": args.duration,
                      "pairs": args.pairs, "modes": modes, "by_mode": summary(rows, modes),
                      "runs": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
