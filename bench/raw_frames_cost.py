"""What a recording's raw frames cost the agents and the recorder, per frame, side by side in
one run: this process sends ROBOTS robots' frames at FRAME_HZ each (a 541-beam scan and
its odometry) to a recorder process (deploy.viewer.raw_record.RawRecorder writing an MCAP
file, as `mrmap record`), one phase per mode, alternating:

- `per-frame`: a scan put and an odometry put per frame, best effort (the agents' way
  before RawFrames, and a driver's today: `raw/scan` + `raw/odom`);
- `batched`: robot_agent.scan_stream.RawFrameStream at its defaults (as many frames a
  RawFrames put on `raw/frames` as fit RAW_FRAMES_PUT_BYTES: 22 of these 541-beam scans);
- `batched-N` (`--frames-per-put N,...`): the same with N frames a put, for a side by
  side of the batch period;
- `none`: the same paced loop (the scans made) and nothing sent: the loop's and the
  processes' own CPU, subtracted from the other two.

Per phase: CPU time per frame [us] of this process (its Python and Zenoh's threads: the
agents' side) and of the recorder process (from /proc; of it its Zenoh runtime threads',
which a viewer keeps at normal priority beside its SCHED_IDLE recorder thread: what a
recording's receiving costs the fleet's cores), and the frames the recorder wrote
against those sent; each mode's cost is its median less the `none` phases' median. CPU
time, not wall time: it is what the fleet's cores lose, and it swings less with the
machine's load than a latency does. `ratios`: batched against per-frame; the target is an
agent-side ratio <= 0.5 (a figure above it falls short), and every frame recorded.

    python3 -m bench.raw_frames_cost [--seconds 8] [--rounds 2] [--robots 12]
                                     [--frames-per-put 16,32]

Prints each phase on stderr and one JSON line last. Measures only.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

if not __package__:  # run as `python bench/raw_frames_cost.py`
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

FLEET = "default"
FRAME_HZ = 40.0
BEAMS = 541
MODES = ("none", "per-frame", "batched")
AGENT_RATIO_TARGET = 0.5


def _recorder_child(port: int, path: str) -> int:
    """The recorder: listen on `port`, record into `path`, print "ready", and on a line
    "count" on stdin print the raw scans it wrote so far; stop on end of input."""
    import foxglove
    import zenoh

    from mrmap.deploy.viewer.raw_record import RawRecorder
    from mrmap.protocol.endpoints import zenoh_config_json

    conf = zenoh_config_json("peer", listen=[f"tcp/127.0.0.1:{port}"])
    with zenoh.open(zenoh.Config.from_json5(conf)) as session:
        context = foxglove.Context()
        writer = foxglove.open_mcap(path, context=context)
        recorder = RawRecorder(session, FLEET, context, "bench")
        print("ready", flush=True)
        for line in sys.stdin:
            if line.strip() == "count":
                time.sleep(3 * 0.1)  # the recorder's drain period, three times
                scans = sum(n for topic, n in recorder.counts.items()
                            if topic.endswith("/raw/scan"))
                print(scans, flush=True)
        recorder.close()
        writer.close()
    return 0


def _cpu_s(pid: int) -> float:
    """A process's user + system CPU [s] so far (/proc/<pid>/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _zenoh_threads_cpu_s(pid: int) -> float:
    """The CPU [s] so far of process pid's Zenoh runtime threads (rx-0, net-1, ...)."""
    from mrmap.deploy.viewer.idle_policy import is_zenoh_runtime_thread, thread_ids

    total = 0.0
    for tid in thread_ids(pid):
        if not is_zenoh_runtime_thread(tid, pid):
            continue
        try:
            stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return total


def frames_per_put_of(mode: str) -> int | None:
    """`batched` -> RAW_FRAMES_PER_PUT (the stream's own byte limit may put fewer),
    `batched-N` -> N, other modes None."""
    from mrmap.robot_agent.scan_stream import RAW_FRAMES_PER_PUT

    if mode == "batched":
        return RAW_FRAMES_PER_PUT
    if mode.startswith("batched-"):
        return int(mode.split("-", 1)[1])
    return None


class _Nothing:
    def offer(self, scan, stamp: float, odom_pose) -> bool:
        return False

    def close(self) -> None:
        pass


class _PerFrame:
    """Two best-effort puts per frame, as a driver (and the agents before RawFrames)."""

    def __init__(self, session, robot_id: str):
        import zenoh

        from mrmap.protocol import keys

        def best_effort(key):
            return session.declare_publisher(key, reliability=zenoh.Reliability.BEST_EFFORT,
                                             congestion_control=zenoh.CongestionControl.DROP)

        self._robot_id = robot_id
        self._scan = best_effort(keys.raw_scan_key(FLEET, robot_id))
        self._odom = best_effort(keys.raw_odom_key(FLEET, robot_id))

    def offer(self, scan, stamp: float, odom_pose) -> bool:
        from mrmap.protocol.codec import encode
        from mrmap.protocol.messages import Odometry

        self._odom.put(encode(Odometry(self._robot_id, stamp, tuple(odom_pose))))
        self._scan.put(encode(scan))
        return True

    def close(self) -> None:
        self._scan.undeclare()
        self._odom.undeclare()


def _phase(session, mode: str, robots: int, seconds: float, first_stamp: float,
           recorder: subprocess.Popen) -> dict:
    """Send every robot's frames for `seconds` at FRAME_HZ; returns the phase's figures."""
    from mrmap.protocol.messages import Scan
    from mrmap.robot_agent.scan_stream import RawFrameStream

    ranges = (2.0 + np.abs(np.sin(np.arange(BEAMS) * 0.05)) * 6.0).astype(np.float32)
    per_put = frames_per_put_of(mode)
    if per_put is not None:
        streams = [RawFrameStream(session, FLEET, f"r{k}", frames_per_put=per_put)
                   for k in range(robots)]
        deadline = time.monotonic() + 10.0  # the recorder's token seen by every stream
        while time.monotonic() < deadline and not all(
                s._recorders.keys for s in streams):
            time.sleep(0.05)
    else:
        make = {"per-frame": lambda rid: _PerFrame(session, rid),
                "none": lambda rid: _Nothing()}
        streams = [make[mode](f"r{k}") for k in range(robots)]
    frames = int(seconds * FRAME_HZ)
    cpu0, rec0, t0 = time.process_time(), _cpu_s(recorder.pid), time.monotonic()
    zenoh0 = _zenoh_threads_cpu_s(recorder.pid)
    for k in range(frames):
        stamp = first_stamp + k / FRAME_HZ
        for j, s in enumerate(streams):
            s.offer(Scan(stamp, -1.57, 0.0058, 0.1, 30.0, ranges), stamp, (k * 0.01, 0.0, 0.0))
            if per_put is not None and k == j % per_put:
                # the robots' batches staggered, as separate agents' are: all of them at
                # one instant would be one burst into this one process's one link
                s.flush()
        delay = t0 + (k + 1) / FRAME_HZ - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    for s in streams:
        s.close()  # a batch still held goes out
    agent_cpu = time.process_time() - cpu0
    recorder.stdin.write("count\n")
    recorder.stdin.flush()
    recorded = int(recorder.stdout.readline())
    recorder_cpu = _cpu_s(recorder.pid) - rec0
    recorder_zenoh_cpu = _zenoh_threads_cpu_s(recorder.pid) - zenoh0
    sent = frames * robots if mode != "none" else 0
    return {"mode": mode, "frames": sent, "loop_frames": frames * robots,
            "agent_us_per_frame": round(agent_cpu / (frames * robots) * 1e6, 2),
            "recorder_us_per_frame": round(recorder_cpu / (frames * robots) * 1e6, 2),
            "recorder_zenoh_us_per_frame": round(recorder_zenoh_cpu / (frames * robots) * 1e6,
                                                 2),
            "recorded_total": recorded}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=8.0, help="per phase")
    p.add_argument("--rounds", type=int, default=2, help="phases of each mode, alternating")
    p.add_argument("--robots", type=int, default=12)
    p.add_argument("--frames-per-put", default="", metavar="N,...",
                   help="also batched-N phases with these batch sizes")
    p.add_argument("--child-recorder", nargs=2, metavar=("PORT", "FILE"),
                   help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child_recorder:
        return _recorder_child(int(args.child_recorder[0]), args.child_recorder[1])
    import zenoh

    from mrmap.deploy.distributed import free_port
    from mrmap.protocol.endpoints import zenoh_config_json

    port = free_port()
    work = Path(tempfile.mkdtemp(prefix="mrmap_raw_frames_"))
    recorder = subprocess.Popen(
        [sys.executable, "-m", "bench.raw_frames_cost", "--child-recorder", str(port),
         str(work / "run.mcap")], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        cwd=str(Path(__file__).resolve().parents[1]))
    rows = []
    try:
        if recorder.stdout.readline().strip() != "ready":
            print("bench.raw_frames_cost: the recorder did not start", file=sys.stderr)
            return 1
        conf = zenoh_config_json("peer", connect=[f"tcp/127.0.0.1:{port}"])
        with zenoh.open(zenoh.Config.from_json5(conf)) as session:
            time.sleep(1.0)  # the recorder's subscriptions and token reach this session
            recorded_before, stamp = 0, 0.0
            modes = MODES + tuple(f"batched-{int(n)}" for n in args.frames_per_put.split(",")
                                  if n.strip())
            for r in range(args.rounds):
                for mode in modes if r % 2 == 0 else modes[::-1]:  # alternating
                    row = _phase(session, mode, args.robots, args.seconds, stamp, recorder)
                    stamp += args.seconds + 1.0
                    row["recorded"] = row.pop("recorded_total") - recorded_before
                    recorded_before += row["recorded"]
                    row["load_1min"] = round(os.getloadavg()[0], 2)
                    rows.append(row)
                    print(f"[raw frames] {json.dumps(row)}", file=sys.stderr, flush=True)
    finally:
        recorder.stdin.close()
        try:
            recorder.wait(30)
        except subprocess.TimeoutExpired:
            recorder.kill()
            recorder.wait(10)

    keys_ = ("agent_us_per_frame", "recorder_us_per_frame", "recorder_zenoh_us_per_frame")

    def median(mode, key):
        return float(np.median([r[key] for r in rows if r["mode"] == mode]))

    # each mode's CPU per frame above the loop's own (the `none` phases)
    cost = {mode: {k: round(median(mode, k) - median("none", k), 2) for k in keys_}
            for mode in modes if mode != "none"}
    ratios = {k: round(cost["batched"][k] / cost["per-frame"][k], 3)
              if cost["per-frame"][k] > 0 else None for k in keys_}
    result = {"bench": "raw_frames_cost", "robots": args.robots, "frame_hz": FRAME_HZ,
              "seconds": args.seconds, "rounds": args.rounds,
              "loop_only": {k: median("none", k) for k in keys_},
              "per_frame": cost["per-frame"], "batched": cost["batched"],
              "batch_sizes": {mode: cost[mode] for mode in modes
                              if mode.startswith("batched-")},
              "ratios": ratios, "agent_ratio_target": AGENT_RATIO_TARGET,
              "every_frame_recorded": all(r["recorded"] == r["frames"] for r in rows),
              "meets": ratios["agent_us_per_frame"] is not None
              and ratios["agent_us_per_frame"] <= AGENT_RATIO_TARGET,
              "phases": rows}
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
