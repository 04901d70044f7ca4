"""Stand-ins for a viewer that each keep one of its two costs to the fleet (bench.viewer's
`with-null-observer` and `with-burner` runs), to tell which one the agents' p99 pays:

- `null-observer`: a Zenoh peer of the fleet declaring what `mrmap view` declares
  (deploy.viewer.fleet.FleetSubscriptions: the observer tiles, the registrations, the stats,
  the map meta, the liveliness tokens; with `--recorder` also the recorder's raw-frame
  keys and its token that asks the agents for their raw frames, with `--pose-truth` every
  robot's pose and truth keys, as the recorder took them before the raw frames carried
  them, or a viewer's `--poses stream`) and draining nothing: the
  fleet does all it does for a viewer, the viewer's Python does nothing (its ring channels
  keep their newest samples, as the viewer's do). At the viewer's niceness (`--nice`,
  deploy.viewer.process.DEFAULT_NICE); with `--zenoh-idle` every thread, Zenoh's too, under
  SCHED_IDLE (the viewer keeps Zenoh's at the niceness): what the receiving side's CPU
  costs the agents against what the sending side's does.
- `burner`: no Zenoh at all, one thread under SCHED_IDLE (as the viewer's Python threads,
  deploy.viewer.idle_policy) spinning `--share` of a core in 10 ms periods: the viewer's CPU
  and nothing the fleet does for it.

    python3 -m bench.viewer_stand_ins null-observer --port P [--recorder] [--pose-truth]
                                    [--nice N] [--zenoh-idle]
    python3 -m bench.viewer_stand_ins burner --share 0.07

Each runs until its stdin closes or SIGTERM, then prints one JSON line (its own CPU [% of
one core] over its life). Measures nothing else.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import sys
import threading
import time
from pathlib import Path

if not __package__:  # run as `python bench/viewer_stand_ins.py`
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

NULL_OBSERVER = "null-observer"
BURNER = "burner"
BURN_PERIOD_S = 0.01
PORT_WAIT_S = 120.0


def wait_for_port(port: int, timeout_s: float = PORT_WAIT_S) -> bool:
    """Until 127.0.0.1:port accepts a TCP connection (the center is up), at most timeout_s."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.1)
    return False


def null_observer(port: int, recorder: bool, stop: threading.Event,
                  zenoh_idle: bool = False, pose_truth: bool = False) -> None:
    """Declare the viewer's subscriptions (and with recorder, the recorder's) on a peer
    session of the fleet at `port`; drain nothing until stop. zenoh_idle: every thread
    under SCHED_IDLE once the session is open; pose_truth: also every robot's 40 Hz pose
    and truth keys (the recorder's subscriptions before RawFrames carried them)."""
    import zenoh

    from mrmap.deploy.distributed import member_conf
    from mrmap.deploy.viewer import fleet as vf
    from mrmap.deploy.viewer import raw_record as rr
    from mrmap.deploy.viewer.idle_policy import use_idle_policy
    from mrmap.protocol import keys

    fleet = "default"
    ring = zenoh.handlers.RingChannel
    with zenoh.open(zenoh.Config.from_json5(member_conf(port))) as session:
        declared = [
            session.declare_subscriber(keys.view_tiles_key(fleet, 0),
                                       ring(vf.TILE_BATCH_CHANNEL_SAMPLES)),
            session.declare_subscriber(keys.robots_wildcard_key(fleet, keys.KeyKind.REGISTER),
                                       ring(vf.REGISTRATION_CHANNEL_SAMPLES)),
            session.declare_subscriber(keys.center_stats_key(fleet),
                                       ring(vf.SMALL_CHANNEL_SAMPLES)),
            session.declare_subscriber(keys.map_meta_key(fleet), ring(vf.SMALL_CHANNEL_SAMPLES)),
            session.liveliness().declare_subscriber(keys.alive_wildcard_key(fleet),
                                                    ring(vf.TOKEN_CHANNEL_SAMPLES), history=True)]
        if recorder:
            declared += [session.declare_subscriber(keys.robots_wildcard_key(fleet, kind),
                                                    ring(rr.RAW_FRAMES_CHANNEL_SAMPLES
                                                         if kind is keys.KeyKind.RAW_FRAMES
                                                         else rr.RECORD_CHANNEL_SAMPLES))
                         for kind in (*rr.RECORDED_KINDS,
                                      *(rr.POSE_KINDS if pose_truth else ()))]
            declared.append(session.liveliness().declare_token(
                keys.alive_recorder_key(fleet, "vnull")))
        if zenoh_idle:
            use_idle_policy()  # every thread of the process, Zenoh's included
        stop.wait()
        for d in declared:
            d.undeclare()


def burner(share: float, stop: threading.Event) -> None:
    """Spin `share` of a core (its thread's CPU time) in BURN_PERIOD_S periods under
    SCHED_IDLE, until stop."""
    if hasattr(os, "SCHED_IDLE"):
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    budget = share * BURN_PERIOD_S
    x = 0
    while not stop.is_set():
        due = time.monotonic() + BURN_PERIOD_S
        c0 = time.thread_time()
        while time.thread_time() - c0 < budget:
            x = (x * 31 + 7) % 1_000_003
        stop.wait(max(0.0, due - time.monotonic()))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("kind", choices=(NULL_OBSERVER, BURNER))
    p.add_argument("--port", type=int, default=None, help="null-observer: the center's port")
    p.add_argument("--recorder", action="store_true",
                   help="null-observer: also the recorder's subscriptions and token")
    p.add_argument("--nice", type=int, default=None,
                   help="null-observer: this much niceness (default: the viewer's)")
    p.add_argument("--pose-truth", action="store_true",
                   help="null-observer --recorder: also every robot's pose and truth keys")
    p.add_argument("--zenoh-idle", action="store_true",
                   help="null-observer: Zenoh's threads under SCHED_IDLE too")
    p.add_argument("--share", type=float, default=0.07, help="burner: share of one core")
    args = p.parse_args(argv)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
    t0, c0 = time.monotonic(), time.process_time()
    if args.kind == NULL_OBSERVER:
        if args.port is None or not wait_for_port(args.port):
            print(json.dumps({"stand_in": args.kind, "error": "no center"}))
            return 1
        from mrmap.deploy.viewer.process import DEFAULT_NICE

        os.nice(DEFAULT_NICE if args.nice is None else args.nice)
        null_observer(args.port, args.recorder, stop, args.zenoh_idle,
                      args.pose_truth)
    else:
        burner(args.share, stop)
    wall = time.monotonic() - t0
    print(json.dumps({"stand_in": args.kind,
                      "cpu_percent": round(100 * (time.process_time() - c0) / wall, 2)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
