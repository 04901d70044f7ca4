"""Center capacity: how many registrations per second ONE center process applies.

    python3 -m bench.capacity [--trial 4] [--max-robots 200]
    python3 -m bench.capacity --secure [--pairs 8] [--max-robots 60|0] [--lock FILE]
                                                          # plain tcp vs --secure
    ... [--no-loop-closure]                               # the center's RegisterScan alone
    ... [--flood-count N]                                 # the flood: exactly N registrations

A load-generator process (this module with --generate) publishes recorded registrations
(bench/record.py: simulated scans of 541 beams at their true poses; robot k replays recorded
robot k mod 3, from its own offset into the 120 s recording: ((k // 3) * 157) mod 4800 scans,
so the fleet is spread over the office; `--same-start`: all from scan 0, i.e. 33 copies of
the same first seconds) over Zenoh on loopback to a real `mrmap center` process:
1. flood: as fast as the generator can (reliable, congestion control BLOCK) for --trial
   seconds, or until it has published `--flood-count` registrations (the same ones in every
   run, so two runs' centers do the same work, loop closure included) ->
   `registrations_per_s`, the center's applied rate in steady state;
2. N robots at 40 Hz each (every scan registered, the worst case), N stepped up until the
   center no longer keeps up (applied < 97 % of offered, or the queue still holds more than a
   quarter second of load at the end) -> `max_robots_40hz`, the largest N sustained.
Also the center's CPU time per registration during the flood (/proc/<pid>/stat: user +
system, all its threads) -> `center_cpu_us_per_registration`, and what one core would apply
at that cost; these hold however busy the (shared) machine is, while the rates above count
only the turns the center got (`load_avg_1min` is printed beside them).
Prints one JSON line last. Measures only; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import shutil
import signal
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

if not __package__:  # run as `python bench/NAME.py`: `bench` lives in the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

RATE_HZ = 40.0
FLOOD_ROBOTS = 10  # the flood publishes as this many robots
LADDER = (5, 10, 15, 20, 30, 40, 60, 80, 100, 125, 150, 200)
OFFSET_STRIDE = 157  # scans between the starts of robots replaying the same recording


def _registrations(rec: dict, k: int, boot: str, spread: bool = True):
    """Endless registrations of robot r<k> replaying recorded robot k mod n (from its own
    offset into the recording when `spread`)."""
    import numpy as np

    from mrmap.protocol.messages import Registration, Scan

    ids = [str(r) for r in rec["robot_ids"]]
    src = ids[k % len(ids)]
    ranges, truth, odom = rec[f"{src}/ranges"], rec[f"{src}/truth"], rec[f"{src}/odom"]
    a0, da = float(rec["angle_min"]), float(rec["angle_increment"])
    r0, r1 = float(rec["range_min"]), float(rec["range_max"])
    offset = (k // len(ids)) * OFFSET_STRIDE if spread else 0
    seq = 0
    while True:
        i = (offset + seq) % len(ranges)
        scan = Scan(float(seq) / RATE_HZ, a0, da, r0, r1, np.ascontiguousarray(ranges[i]))
        yield Registration(f"r{k}", boot, seq, scan.stamp, tuple(truth[i].tolist()),
                           tuple(odom[i].tolist()), scan, sent_at=time.time())
        seq += 1


def publish_paced(pubs, gens, seconds: float, rate_hz: float | None, t0: float,
                  max_count: int | None = None) -> int:
    """Each publisher puts its generator's next registration once per tick, a tick every
    1 / rate_hz s from monotonic time t0 (rate_hz None or 0: flat out), for `seconds` or
    until max_count are put (rounded up to whole ticks); the number put."""
    from mrmap.protocol.codec import encode

    published, tick = 0, 0
    while time.monotonic() - t0 < seconds and (max_count is None or published < max_count):
        for pub, gen in zip(pubs, gens, strict=True):
            pub.put(encode(next(gen)))
            published += 1
        tick += 1
        if rate_hz:
            delay = t0 + tick / rate_hz - time.monotonic()
            if delay > 0:
                time.sleep(delay)
    return published


def _robot_confs(port: int, robots: int, link: str, certs: Path | None) -> list[str]:
    """The generator's Zenoh configs: one peer session for every robot (link "direct": to
    the center itself), or one client session per robot ("router": through a router, with
    robot k's own certificate when certs is given, as its agent would have)."""
    from mrmap.deploy.distributed import member_conf
    from mrmap.protocol.endpoints import zenoh_config_json
    from mrmap.protocol.tls import secure_config_json

    if link == "direct":
        return [member_conf(port)]
    conf = zenoh_config_json("client", [f"tcp/127.0.0.1:{port}"])
    return [conf if certs is None else secure_config_json(conf, certs, f"r{k}")
            for k in range(robots)]


def generate(port: int, robots: int, seconds: float, rate_hz: float | None,
             spread: bool = True, link: str = "direct", certs: Path | None = None,
             count: int | None = None) -> dict:
    """Publish `robots` robots' registrations for `seconds` (each at rate_hz, or flat out),
    or until `count` are published."""
    from contextlib import ExitStack

    import zenoh

    from bench.record import load_or_record
    from mrmap.protocol import keys

    rec = load_or_record("office_maze", 3, 120.0, 0)
    boot = uuid.uuid4().hex[:16]
    gens = [_registrations(rec, k, boot, spread) for k in range(robots)]
    published = 0
    confs = _robot_confs(port, robots, link, certs)
    with ExitStack() as stack:
        sessions = [stack.enter_context(zenoh.open(zenoh.Config.from_json5(c))) for c in confs]
        pubs = [sessions[k % len(sessions)].declare_publisher(
                    keys.register_key("default", f"r{k}"),
                    reliability=zenoh.Reliability.RELIABLE,
                    congestion_control=zenoh.CongestionControl.BLOCK)
                for k in range(robots)]
        time.sleep(1.0)  # let the publishers' routes to the center settle
        cpu0 = _own_cpu_s()
        t0 = time.monotonic()
        t0_wall = time.time()
        published += publish_paced(pubs, gens, seconds, rate_hz, t0, count)
        wall = time.monotonic() - t0
        cpu_s = _own_cpu_s() - cpu0
        t1_wall = time.time()
        time.sleep(3.0)  # closing a session drops what its queues still hold: let them drain
    return {"published": published, "seconds": wall, "offered_per_s": published / wall,
            "start_wall": t0_wall, "end_wall": t1_wall,
            "cpu_us_per_registration": cpu_s / published * 1e6 if published else None}


def _own_cpu_s() -> float:
    """This process's user + system CPU time, all its threads (Zenoh's included) [s]."""
    import resource

    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


class _StatsWatch:
    def __init__(self, session):
        from mrmap.protocol import keys
        from mrmap.protocol.codec import decode
        from mrmap.protocol.errors import DecodeError
        from mrmap.protocol.messages import Stats

        self.lock = threading.Lock()
        self.registered = 0
        self.queue = 0
        self.undecodable = 0  # stats samples that did not decode (counted, not fatal)
        self.samples: list[tuple[float, int, int]] = []

        def on_stats(sample):
            try:
                s = decode(sample.payload.to_bytes(), expected_type=Stats)
            except DecodeError:
                with self.lock:
                    self.undecodable += 1
                return
            with self.lock:
                self.registered = sum(s.registered.values())
                self.queue = s.queue_depth
                self.samples.append((time.time(), self.registered, self.queue))

        self.sub = session.declare_subscriber(keys.center_stats_key("default"), on_stats)

    def now(self) -> tuple[int, int]:
        with self.lock:
            return self.registered, self.queue

    def at(self, wall: float) -> tuple[int, int]:
        """(registered, queue depth) of the last stats sample at or before a wall time."""
        with self.lock:
            before = [(n, q) for t, n, q in self.samples if t <= wall]
        return before[-1] if before else (0, 0)


def _cpu_s(pid: int) -> float:
    """User + system CPU time of a process (all its threads) [s]."""
    import os

    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _run_generator(children, name, port, robots, seconds, rate_hz, spread=True,
                   link: str = "direct", certs: Path | None = None,
                   count: int | None = None) -> dict:
    argv = [sys.executable, "-m", "bench.capacity", "--generate", "--port", str(port),
            "--robots", str(robots), "--seconds", str(seconds), "--link", link]
    if count:
        argv += ["--count", str(count)]
    if certs is not None:
        argv += ["--certs", str(certs)]
    if rate_hz:
        argv += ["--rate", str(rate_hz)]
    if not spread:
        argv.append("--same-start")
    proc = children.start(name, argv)
    proc.wait(seconds + 60)
    lines = children.log_tail(name, 1).strip().splitlines()
    return json.loads(lines[-1]) if lines else {}


def measure(trial_s: float, max_robots: int, spread: bool = True, link: str = "direct",
            certs: Path | None = None, router_variant: str | None = None,
            variant_certs: Path | None = None, loop_closure: bool = True,
            flood_count: int | None = None) -> dict:
    """The flood and the 40 Hz ladder against one center. link "direct": the generator
    and the watch are peers of the center; "router": a router on the port (`--secure certs`
    when given) and every process its client, as bench.capacity --secure compares;
    router_variant "tls" / "tcp_acl": that router instead (bench/secure_routers.py, made from
    the fleet in variant_certs), the clients as `certs` says. loop_closure False: the center
    without it (its search and re-renders run beside the writer at times no two runs share).
    flood_count: the flood publishes that many registrations (at most trial_s * 10 s long),
    not for trial_s."""
    import zenoh

    from mrmap.center.config import CenterConfig, RobotEntry
    from mrmap.deploy.distributed import (
        ChildProcesses,
        center_argv,
        cli_argv,
        free_port,
        member_conf,
        wait_for,
    )
    from mrmap.protocol import keys

    tmp = Path(tempfile.mkdtemp(prefix="mrmap_capacity_"))
    port = free_port()
    cfg = CenterConfig(robots=tuple(RobotEntry(f"r{k}", (0.0, 0.0, 0.0))
                                    for k in range(max(max_robots, FLOOD_ROBOTS))),
                       out_dir=None, save_period_s=0.0, stats_period_s=0.1,
                       loop_closure=loop_closure)
    (tmp / "center.toml").write_text(cfg.to_toml())
    children = ChildProcesses(tmp / "logs")
    result: dict = {"trials": []}
    try:
        watch_conf, router = member_conf(port), None
        if link == "router":
            from mrmap.deploy.secure_demo import start_fleet_router

            argv = None
            if router_variant is not None:  # bench/secure_routers.py: tls, tcp_acl
                from bench.secure_routers import router_argv

                argv = router_argv(router_variant, variant_certs, port, tmp / "router")
            watch_conf, center_extra, _ = start_fleet_router(children, certs, port, argv)
            router = children.procs["router"]
            center = children.start("center", cli_argv(
                "center", "--config", str(tmp / "center.toml"), "--listen",
                "tcp/127.0.0.1:0", *center_extra))
        else:
            center = children.start("center", center_argv(tmp / "center.toml", port))
        with zenoh.open(zenoh.Config.from_json5(watch_conf)) as session:
            watch = _StatsWatch(session)

            def center_up():
                return any(r.ok is not None for r in session.liveliness().get(
                    keys.alive_center_key("default"), timeout=1.0))
            wait_for(center_up, 60, "the center", children)
            # 1. flood
            from bench.secure_cpu import thread_cpu, thread_groups

            cpu0, reg0 = _cpu_s(center.pid), watch.now()[0]
            threads0 = thread_cpu(center.pid)
            router_cpu0 = _cpu_s(router.pid) if router else 0.0
            gen = _run_generator(children, "flood", port, FLOOD_ROBOTS,
                                 trial_s * 10 if flood_count else trial_s, None, spread,
                                 link, certs, flood_count)
            wait_for(lambda: watch.now()[1] == 0 and
                     watch.now()[0] >= watch.at(gen["end_wall"])[0], 300, "the flood drained")
            cpu1, reg1 = _cpu_s(center.pid), watch.now()[0]
            threads1 = thread_cpu(center.pid)
            if reg1 > reg0:
                result["center_cpu_us_per_registration"] = (cpu1 - cpu0) / (reg1 - reg0) * 1e6
                # by thread kind: `python` (the writer's RegisterScan, loop closure's thread,
                # the main one), Zenoh's `rx` (links read, TLS decrypted, the subscriber
                # callback), `tx`, ...
                result["center_threads_us_per_registration"] = {
                    kind: round(s / (reg1 - reg0) * 1e6, 1)
                    for kind, s in thread_groups(threads0, threads1).items() if s > 0}
                if router:
                    result["router_cpu_us_per_registration"] = \
                        (_cpu_s(router.pid) - router_cpu0) / (reg1 - reg0) * 1e6
            with watch.lock:
                busy = [(t, n) for t, n, q in watch.samples
                        if gen["start_wall"] <= t and q > 0]
            # steady state: the applied rate while the queue was non-empty
            rate = (busy[-1][1] - busy[0][1]) / (busy[-1][0] - busy[0][0]) \
                if len(busy) >= 2 and busy[-1][0] > busy[0][0] else 0.0
            result["registrations_per_s"] = rate
            result["flood"] = {k: gen[k] for k in ("published", "seconds", "offered_per_s")}
            # the generator's CPU per published registration (encode, put, its links): on
            # one machine it shares the cores with the router and the center
            result["generator_cpu_us_per_registration"] = gen.get("cpu_us_per_registration")
            # 2. N robots at 40 Hz
            best = 0
            for n in [n for n in LADDER if n <= max_robots]:
                gen = _run_generator(children, f"rate_{n}", port, n, trial_s, RATE_HZ, spread,
                                     link, certs)
                start, _ = watch.at(gen["start_wall"])
                end, end_queue = watch.at(gen["end_wall"] + 0.25)
                offered = gen["published"]
                applied = end - start
                ok = applied >= 0.97 * offered and end_queue <= 0.25 * n * RATE_HZ and \
                    gen["offered_per_s"] >= 0.95 * n * RATE_HZ
                result["trials"].append({"robots": n, "offered": offered,
                                         "offered_per_s": gen["offered_per_s"],
                                         "applied_by_end": applied,
                                         "queue_at_end": end_queue, "sustained": ok})
                wait_for(lambda: watch.now()[1] == 0, 300, "the backlog to drain")
                if not ok:
                    break
                best = n
            result["max_robots_40hz"] = best
            result["stats_undecodable"] = watch.undecodable
        # the center's own shutdown after the load (SIGTERM -> exit; killed after 60 s)
        t_stop = time.monotonic()
        result["center_exit_code"] = children.stop("center", 60.0)
        result["center_stop_s"] = time.monotonic() - t_stop
    finally:
        children.stop_all()
    shutil.rmtree(tmp, ignore_errors=True)  # kept (config + child logs) only after an error
    return result


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--trial", type=float, default=4.0, help="seconds per load trial")
    p.add_argument("--max-robots", type=int, default=200)
    p.add_argument("--generate", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--robots", type=int, default=1, help=argparse.SUPPRESS)
    p.add_argument("--seconds", type=float, default=4.0, help=argparse.SUPPRESS)
    p.add_argument("--rate", type=float, default=None, help=argparse.SUPPRESS)
    p.add_argument("--count", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--flood-count", type=int, default=None, metavar="N",
                   help="the flood publishes exactly N registrations (N / 10 per robot) "
                        "instead of for --trial seconds (with --secure the default is "
                        "FLOOD_COUNT_SECURE, 0: --trial seconds)")
    p.add_argument("--no-loop-closure", dest="loop_closure", action="store_false",
                   help="the center without its pose graph (mrmap center --no-loop-closure)")
    p.add_argument("--same-start", action="store_true",
                   help="every robot replays its recording from scan 0 (the earlier workload)")
    p.add_argument("--link", choices=("direct", "router"), default="direct",
                   help=argparse.SUPPRESS)
    p.add_argument("--certs", type=Path, default=None, help=argparse.SUPPRESS)
    p.add_argument("--secure", action="store_true",
                   help="plain tcp against --secure, same router topology, side by side "
                        "(bench/capacity_secure.py)")
    p.add_argument("--rounds", type=int, default=3, help="with --secure: pairs of runs")
    p.add_argument("--pairs", type=int, default=None,
                   help="with --secure: pairs of runs, alternating (same as --rounds)")
    p.add_argument("--lock", default=None, metavar="FILE",
                   help="with --secure: hold an flock on FILE during each pair's runs")
    p.add_argument("--modes", default="tcp,secure",
                   help="with --secure: the router variants of each block, tcp among them "
                        "(tcp, tcp_acl, tls, secure, tcp_twin; bench/secure_routers.py)")
    args = p.parse_args(argv)
    # `timeout` ends a run with SIGTERM: exit through the finally blocks that stop the children
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(128 + signal.SIGTERM))
    spread = not args.same_start
    if args.generate:
        print(json.dumps(generate(args.port, args.robots, args.seconds, args.rate, spread,
                                  args.link, args.certs, args.count)))
        return 0
    if args.secure:
        from bench.capacity_secure import compare_secure

        return compare_secure(args)
    import os

    r = measure(args.trial, args.max_robots, spread, loop_closure=args.loop_closure,
                flood_count=args.flood_count or None)
    cpu_us = r.get("center_cpu_us_per_registration")
    for t in r["trials"]:
        print(f"{t['robots']:4d} robots @40 Hz: offered {t['offered_per_s']:.0f}/s, "
              f"applied {t['applied_by_end']}/{t['offered']}, queue {t['queue_at_end']}"
              f" -> {'ok' if t['sustained'] else 'BACKLOG'}", file=sys.stderr)
    print(json.dumps({"registrations_per_s": round(r["registrations_per_s"], 1),
                      "max_robots_40hz": r["max_robots_40hz"],
                      "target_registrations_per_s": 4000,
                      "center_cpu_us_per_registration": round(cpu_us, 1) if cpu_us else None,
                      "registrations_per_center_cpu_s": round(1e6 / cpu_us) if cpu_us else None,
                      "workload": "spread" if spread else "same-start",
                      "loop_closure": args.loop_closure,
                      "stats_undecodable": r.get("stats_undecodable"),
                      "center_stop_s": round(r.get("center_stop_s", -1.0), 2),
                      "center_exit_code": r.get("center_exit_code"),
                      "load_avg_1min": os.getloadavg()[0], "trials": r["trials"]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
