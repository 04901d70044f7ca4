"""The CPU of an agent-like Zenoh peer per Zenoh runtime setting (ZENOH_RUNTIME, read by
Zenoh when a process starts): the default (7 Zenoh threads), every runtime handed over to
`app` (2), rx on one worker (6). The peer has TILES ring-channel subscribers drained a
quarter per frame at 40 Hz and puts 2 small samples a frame (pose, truth), while another
process publishes RATE_HZ tile-sized samples a second over them; fresh processes, the
variants alternating, --repeats rounds.

    python3 -m bench.zenoh_threads [--repeats 3] [--seconds 10]

Figures: the subscriber's process CPU [% of one core] per run, the median per variant and its
ratio to the default's median. Last line: one JSON object; `meets_target`: the one-thread
setting costs less than the default (median ratio < 1). Measures only.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

TILES = 100
RATE_HZ = 300
PAYLOAD_BYTES = 500  # a compressed tile's size on the wire
VARIANTS = {
    "default": None,
    "one_thread": "(rx: (handover: app), acc: (handover: app), net: (handover: app), "
                  "tx: (handover: app))",
    "rx_one_worker": "(rx: (worker_threads: 1))",
}


def _session(endpoint_kind: str, port: int):
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5(f"{endpoint_kind}/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    return zenoh.open(conf)


def publish(port: int, seconds: float) -> None:
    """The center's side: RATE_HZ samples a second round-robin over the tile keys."""
    session = _session("listen", port)
    pubs = [session.declare_publisher(f"bench/tile/{k}") for k in range(TILES)]
    payload = os.urandom(PAYLOAD_BYTES)
    time.sleep(2.0)  # the subscriber connects and declares
    end, k = time.monotonic() + seconds, 0
    while time.monotonic() < end:
        for _ in range(RATE_HZ // 100):
            pubs[k % TILES].put(payload)
            k += 1
        time.sleep(0.01)
    time.sleep(1.0)
    session.close()


def subscribe(port: int, seconds: float) -> dict:
    """The agent's side; its process CPU over seconds - 1 [s] of the publishing."""
    import zenoh

    session = _session("connect", port)
    subs = [session.declare_subscriber(f"bench/tile/{k}", zenoh.handlers.RingChannel(1))
            for k in range(TILES)]
    pose, truth = session.declare_publisher("bench/pose"), session.declare_publisher("bench/truth")
    time.sleep(2.5)
    cpu0, t0, got, frame = time.process_time(), time.monotonic(), 0, 0
    share = TILES // 4
    while time.monotonic() - t0 < seconds - 1.0:
        for sub in subs[(frame % 4) * share:(frame % 4 + 1) * share]:
            got += sub.try_recv() is not None
        pose.put(b"p" * 60)
        truth.put(b"t" * 60)
        frame += 1
        time.sleep(0.025)
    cpu, wall = time.process_time() - cpu0, time.monotonic() - t0
    threads = len(os.listdir("/proc/self/task"))
    session.close()
    return {"cpu_percent": round(100.0 * cpu / wall, 3), "samples_taken": got,
            "threads": threads}


def one_run(runtime: str | None, seconds: float) -> dict:
    from mrmap.deploy.distributed import free_port

    port = free_port()
    me = [sys.executable, "-m", "bench.zenoh_threads"]
    pub = subprocess.Popen([*me, "--child", "publish", str(port), str(seconds)])
    env = dict(os.environ)
    env.pop("ZENOH_RUNTIME", None)
    if runtime is not None:
        env["ZENOH_RUNTIME"] = runtime
    try:
        out = subprocess.run([*me, "--child", "subscribe", str(port), str(seconds)], env=env,
                             capture_output=True, text=True, timeout=seconds + 60, check=True)
    finally:
        pub.wait(timeout=seconds + 30)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--child", nargs=3, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        role, port, seconds = args.child[0], int(args.child[1]), float(args.child[2])
        if role == "publish":
            publish(port, seconds)
        else:
            print(json.dumps(subscribe(port, seconds)))
        return 0
    if args.repeats < 1 or args.seconds < 3:
        print("bench.zenoh_threads: --repeats must be >= 1 and --seconds >= 3", file=sys.stderr)
        return 2
    runs: dict[str, list[dict]] = {name: [] for name in VARIANTS}
    for _ in range(args.repeats):
        for name, runtime in VARIANTS.items():
            r = one_run(runtime, args.seconds)
            runs[name].append(r)
            print(f"{name:14s} {r['cpu_percent']:6.3f} % of a core, {r['threads']} threads, "
                  f"{r['samples_taken']} samples taken", file=sys.stderr)
    medians = {n: statistics.median(r["cpu_percent"] for r in rs) for n, rs in runs.items()}
    ratios = {n: round(m / medians["default"], 3) if medians["default"] else None
              for n, m in medians.items()}
    for name in VARIANTS:
        print(f"{name:14s} median {medians[name]:6.3f} %  ratio to default {ratios[name]}",
              file=sys.stderr)
    print(json.dumps({"repeats": args.repeats, "seconds": args.seconds, "runs": runs,
                      "median_cpu_percent": medians, "ratio_to_default": ratios,
                      "meets_target": bool(ratios["one_thread"] is not None
                                           and ratios["one_thread"] < 1.0)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
