"""What TLS and the access control cost in CPU, per registration: the router's, the center's
and the robots' CPU seconds per 1,000 registrations under each router variant
(bench/secure_routers.py: tcp, tcp_acl, tls, secure), side by side in one run.

    python3 -m bench.secure_cpu [--blocks 3] [--robots 3] [--rate 30] [--seconds 12]
                                [--modes tcp,tcp_acl,tls,secure] [--lock FILE] [--threads]

Per run: `mrmap router` (the variant's config), `mrmap center` (its client; loop closure
off, so its CPU is RegisterScan and its links) and one robot process holding one client
session per robot (robot k's certificate under TLS), each publishing recorded registrations
(bench/record.py, 541 beams) at --rate, subscribed to its acks and to every tile (an agent's
every-tile subscription: the whole fan-out crosses the router). The robots' process stands
for the agents' transport side: it does no matching, so its CPU is the codec and the links.
CPU is user + system of every thread (/proc), taken over the traffic window only (the
sessions are open and routed before it starts, the acks are in when it ends), so the TLS
handshakes are outside; thread names say where it went (Zenoh's `rx-*`, `tx-*`, `net-*`,
`acc-*`, `app-*` runtimes, Python's own threads). A block runs every variant once, the order
rotating from block to block; every ratio is against tcp of its own block, and with 5 or
more blocks it has the sign-test bound of bench/secure_pairs.py.

CPU time per message depends far less on the machine's load than latency does (a process
descheduled costs no CPU), which is why this decides where the cost is. Prints one JSON line
last. Measures only; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

if not __package__:  # run as `python bench/NAME.py`: `bench` lives in the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.secure_pairs import PLAIN, measurement_lock, ratio_summary, round_order
from bench.secure_routers import VARIANTS, clients_secure, router_argv

PROCESSES = ("router", "center", "robots")
POLL_S = 0.05
READY_TIMEOUT_S = 120.0  # [s] the robots' sessions and routes up
ACK_WAIT_S = 30.0  # [s] after the last put, the robots wait this long at most for acks
SETTLE_S = 1.0  # [s] after the sessions open: the publishers' routes to the center
VIEW_MARGIN_M = 10.0  # [m] an agent subscribes to the tiles this far around its scans
TILES = ("wildcard", "per-key")


def thread_cpu(pid: int | str = "self") -> dict[str, float]:
    """CPU seconds of each live thread of `pid`, keyed by `name/tid` (the scheduler's
    nanosecond run time, /proc/<pid>/task/<tid>/schedstat: the tick counts of /proc stat
    are 10 ms apart, too coarse for a few ms per run)."""
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            name = (task / "comm").read_text().strip()
            run_ns = int((task / "schedstat").read_text().split()[0])
        except (OSError, ValueError, IndexError):  # the thread ended while being read
            continue
        out[f"{name}/{task.name}"] = run_ns * 1e-9
    return out


def timeslices(pid: int | str = "self") -> int:
    """How many times the threads of `pid` now alive have been put on a CPU (schedstat's
    third field, summed): each wake-up of a thread is one, so more of them for the same
    messages means smaller batches, more syscalls and more context switches."""
    total = 0
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            total += int((task / "schedstat").read_text().split()[2])
        except (OSError, ValueError, IndexError):
            continue
    return total


def thread_groups(before: dict[str, float], after: dict[str, float]) -> dict[str, float]:
    """CPU seconds between two thread_cpu snapshots, summed per thread kind (the name without
    its number: `rx-0`, `rx-1` -> `rx`); a thread that started in between counts from 0."""
    groups: dict[str, float] = {}
    for key, cpu in after.items():
        kind = re.sub(r"[-_]?\d+$", "", key.rsplit("/", 1)[0]) or "?"
        groups[kind] = groups.get(kind, 0.0) + cpu - before.get(key, 0.0)
    return groups


def view_tiles(rec: dict, margin_m: float = VIEW_MARGIN_M) -> list[tuple[int, int, int]]:
    """(level, tx, ty) of every tile within margin_m of the recorded robots' path's bounding
    box, at every level: what the agents' per-tile subscriptions add up to over a run."""
    from mrmap.protocol.geometry import TileGeometry

    geometry = TileGeometry()
    xy = [rec[f"{r}/truth"][:, :2] for r in rec["robot_ids"]]
    lo = min(float(a.min()) for a in xy) - margin_m
    hi = max(float(a.max()) for a in xy) + margin_m
    tiles = []
    for level in range(geometry.levels):
        (tx0, tx1), (ty0, ty1) = (geometry.world_to_tile(level, [lo, hi], [lo, hi]))
        tiles += [(level, int(tx), int(ty)) for tx in range(int(tx0), int(tx1) + 1)
                  for ty in range(int(ty0), int(ty1) + 1)]
    return tiles


def robots_process(port: int, robots: int, seconds: float, rate_hz: float,
                   certs: Path | None, sync: Path, per_key_tiles: bool = False) -> dict:
    """The robots' side of one run: open the sessions, write `sync/ready`, wait for
    `sync/go`, publish for `seconds`, wait for the acks; its own CPU over that window."""
    import threading
    import uuid
    from contextlib import ExitStack

    import zenoh

    from bench.capacity import _registrations, publish_paced
    from bench.record import load_or_record
    from mrmap.protocol import keys
    from mrmap.protocol.codec import decode
    from mrmap.protocol.endpoints import zenoh_config_json
    from mrmap.protocol.messages import Ack
    from mrmap.protocol.tls import secure_config_json

    rec = load_or_record("office_maze", 3, 120.0, 0)
    boot = uuid.uuid4().hex[:16]
    gens = [_registrations(rec, k, boot) for k in range(robots)]
    conf = zenoh_config_json("client", [f"tcp/127.0.0.1:{port}"])
    confs = [conf if certs is None else secure_config_json(conf, certs, f"r{k}")
             for k in range(robots)]
    lock = threading.Lock()
    acked = [-1] * robots
    tiles, acks = [0], [0]

    def on_ack(k):
        def handle(sample):
            ack = decode(sample.payload.to_bytes(), expected_type=Ack)
            with lock:
                acks[0] += 1
            if ack.durable and ack.boot_id == boot:
                with lock:
                    acked[k] = max(acked[k], ack.seq)
        return handle

    def on_tile(_sample):
        with lock:
            tiles[0] += 1

    published = 0
    with ExitStack() as stack:
        sessions = [stack.enter_context(zenoh.open(zenoh.Config.from_json5(c))) for c in confs]
        pubs = []
        for k, session in enumerate(sessions):
            robot = f"r{k}"
            session.declare_subscriber(keys.ack_key("default", robot), on_ack(k))
            if per_key_tiles:
                for level, tx, ty in view_tiles(rec):
                    session.declare_subscriber(keys.tile_key("default", level, tx, ty),
                                               on_tile)
            else:
                session.declare_subscriber(f"{keys.fleet_prefix('default')}/map/tile/**",
                                           on_tile)
            pubs.append(session.declare_publisher(
                keys.register_key("default", robot), reliability=zenoh.Reliability.RELIABLE,
                congestion_control=zenoh.CongestionControl.BLOCK))
        # the center's token: it is declared once the center subscribes to registrations
        deadline = time.monotonic() + READY_TIMEOUT_S
        while time.monotonic() < deadline and not any(
                r.ok is not None for r in sessions[0].liveliness().get(
                    keys.alive_center_key("default"), timeout=1.0)):
            time.sleep(POLL_S)
        time.sleep(SETTLE_S)
        (sync / "ready").write_text("")
        deadline = time.monotonic() + READY_TIMEOUT_S
        while not (sync / "go").exists() and time.monotonic() < deadline:
            time.sleep(POLL_S)
        threads0, slices0 = thread_cpu(), timeslices()
        published += publish_paced(pubs, gens, seconds, rate_hz, time.monotonic())
        per_robot = published // robots
        deadline = time.monotonic() + ACK_WAIT_S
        while time.monotonic() < deadline:
            with lock:
                if min(acked) >= per_robot - 1:
                    break
            time.sleep(POLL_S)
        threads1, slices1 = thread_cpu(), timeslices()
        with lock:
            result = {"published": published, "acked": sum(a + 1 for a in acked),
                      "acks_received": acks[0], "tiles_received": tiles[0],
                      "threads_s": thread_groups(threads0, threads1),
                      "timeslices": slices1 - slices0}
        (sync / "done").write_text(json.dumps(result))
        deadline = time.monotonic() + READY_TIMEOUT_S
        while not (sync / "stop").exists() and time.monotonic() < deadline:
            time.sleep(POLL_S)
    return result


def _wait_file(path: Path, timeout_s: float, children, what: str) -> None:
    from mrmap.deploy.distributed import wait_for

    wait_for(path.exists, timeout_s, what, children)


def _proc_cpu(pid: int) -> float:
    return sum(thread_cpu(pid).values())


def _start_perf(pids: dict[str, int], work: Path) -> dict:
    """`perf record` (sampling, no call graphs) on each process of `pids` until stopped."""
    import subprocess

    return {name: (subprocess.Popen(["perf", "record", "-q", "-F", "999", "-p", str(pid),
                                     "-o", str(work / f"perf_{name}.data")],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
                   work / f"perf_{name}.data") for name, pid in pids.items()}


# where a sample lands, by its shared object and symbol (first match wins)
PERF_KINDS = (
    ("tls", re.compile(r"rustls|(?<![a-z_])ring::|ring_core|aes_|gcm_|ghash|chacha|poly1305|"
                       r"x25519|sha256|sha512|ecdsa|p256|webpki")),
    ("other_interceptors", re.compile(r"low_pass|downsampling|qos_overwrite")),
    ("access_control", re.compile(r"access_control|authorization|AclEnforcer|"
                                  r"PolicyEnforcer|keyexpr_tree|interceptor")),
    ("routing", re.compile(r"zenoh::net::routing|zenoh::net::primitives")),
    ("transport", re.compile(r"zenoh_transport|zenoh_codec|zenoh_buffers|zenoh_protocol|"
                             r"zenoh_link")),
    ("kernel", re.compile(r"\[kernel")),
    ("python", re.compile(r"python|\.cpython|numba|numpy|msgpack")),
)
PERF_LINE = re.compile(r"^\s*([\d.]+)%\s+(\S+)\s+\[[.k]\]\s+(.*?)\s*(-\s+-\s*)?$")


def perf_kinds(report: str) -> dict[str, float]:
    """A flat `perf report --sort dso,symbol` text summed per PERF_KINDS kind [% of
    samples]; the rest is `other` (libc, tokio, std)."""
    kinds: dict[str, float] = {}
    for line in report.splitlines():
        m = PERF_LINE.match(line)
        if not m:
            continue
        text = f"{m.group(2)} {m.group(3)}"
        kind = next((k for k, pattern in PERF_KINDS if pattern.search(text)), "other")
        kinds[kind] = kinds.get(kind, 0.0) + float(m.group(1))
    return {k: round(v, 1) for k, v in sorted(kinds.items())}


def _stop_perf(profilers: dict, out_dir: Path | None, tag: str) -> dict:
    """Stop each `perf record` (SIGINT, by pid), write its flat profile by shared object
    and symbol into out_dir/<tag>_<process>.txt; returns each process's perf_kinds."""
    import signal
    import subprocess

    kinds = {}
    for name, (proc, data) in profilers.items():
        proc.send_signal(signal.SIGINT)
        proc.wait(60)
        report = subprocess.run(["perf", "report", "--stdio", "-i", str(data), "--sort",
                                 "dso,symbol"], capture_output=True, text=True, timeout=300)
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / f"{tag}_{name}.txt").write_text(report.stdout)
        kinds[name] = perf_kinds(report.stdout)
    return kinds


def run_one(mode: str, certs: Path, args, work: Path) -> dict:
    """One run of `mode`: every process's CPU over the traffic window, per 1,000 acked
    registrations [s], and per thread kind."""
    from mrmap.center.config import CenterConfig, RobotEntry
    from mrmap.deploy.distributed import ChildProcesses, cli_argv, free_port
    from mrmap.deploy.secure_demo import start_fleet_router

    work.mkdir(parents=True, exist_ok=True)
    port = free_port()
    cfg = CenterConfig(robots=tuple(RobotEntry(f"r{k}", (0.0, 0.0, 0.0))
                                    for k in range(args.robots)),
                       out_dir=None, save_period_s=0.0, loop_closure=False)
    (work / "center.toml").write_text(cfg.to_toml())
    children = ChildProcesses(work / "logs")
    sync = work / "sync"
    sync.mkdir()
    client_certs = certs if clients_secure(mode) else None
    try:
        _, center_extra, _ = start_fleet_router(children, client_certs, port,
                                                router_argv(mode, certs, port, work / "router"))
        center = children.start("center", cli_argv(
            "center", "--config", str(work / "center.toml"), "--listen", "tcp/127.0.0.1:0",
            *center_extra))
        robots_argv = [sys.executable, "-m", "bench.secure_cpu", "--robots-process",
                       "--port", str(port), "--robots", str(args.robots), "--rate",
                       str(args.rate), "--seconds", str(args.seconds), "--sync", str(sync)]
        if client_certs is not None:
            robots_argv += ["--certs", str(client_certs)]
        if args.tiles == "per-key":
            robots_argv.append("--per-key-tiles")
        robots = children.start("robots", robots_argv)
        _wait_file(sync / "ready", READY_TIMEOUT_S, children, "the robots' sessions")
        pids = {"router": children.procs["router"].pid, "center": center.pid}
        before = {name: thread_cpu(pid) for name, pid in pids.items()}
        slices = {name: timeslices(pid) for name, pid in pids.items()}
        profilers = _start_perf(pids, work) if args.perf else {}
        (sync / "go").write_text("")
        _wait_file(sync / "done", args.seconds + ACK_WAIT_S + 30, children, "the robots' run")
        after = {name: thread_cpu(pid) for name, pid in pids.items()}
        slices = {name: timeslices(pid) - slices[name] for name, pid in pids.items()}
        perf = _stop_perf(profilers, args.perf, f"{work.name}")
        robots_result = json.loads((sync / "done").read_text())
        (sync / "stop").write_text("")
        robots.wait(30)
    finally:
        children.stop_all()
    acked = robots_result["acked"]
    scale = 1000.0 / acked if acked else float("nan")
    threads = {name: thread_groups(before[name], after[name]) for name in pids}
    threads["robots"] = robots_result["threads_s"]
    cpu = {name: sum(threads[name].values()) for name in pids}
    cpu["robots"] = sum(threads["robots"].values())
    slices["robots"] = robots_result["timeslices"]
    # what crosses the router: registrations in and out, acks in and out, each tile in from
    # the center once and out to every robot subscribed
    messages = 2 * robots_result["published"] + 2 * robots_result["acks_received"] + \
        robots_result["tiles_received"] * (1 + 1 / args.robots)
    shutil.rmtree(work, ignore_errors=True)
    extra = {"perf_percent": perf} if perf else {}
    return {"mode": mode, "published": robots_result["published"], "acked": acked, **extra,
            "tiles_received": robots_result["tiles_received"],
            **{f"{name}_cpu_s_per_1000": round(cpu[name] * scale, 4) for name in PROCESSES},
            "total_cpu_s_per_1000": round(sum(cpu.values()) * scale, 4),
            **{f"{name}_wakeups_per_registration": round(slices[name] / acked, 2) if acked
               else None for name in PROCESSES},
            "router_messages": round(messages),
            "router_cpu_us_per_message": round(cpu["router"] / messages * 1e6, 2),
            "threads_cpu_s_per_1000": {
                name: {kind: round(s * scale, 4) for kind, s in sorted(groups.items())
                       if abs(s) * scale >= 0.0005}
                for name, groups in threads.items()}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--blocks", type=int, default=3, help="blocks of one run per variant")
    p.add_argument("--modes", default=",".join(VARIANTS),
                   help="router variants, tcp among them (bench/secure_routers.py)")
    p.add_argument("--robots", type=int, default=3)
    p.add_argument("--rate", type=float, default=30.0, help="registrations per s per robot")
    p.add_argument("--seconds", type=float, default=12.0, help="traffic window per run [s]")
    p.add_argument("--lock", default=None, metavar="FILE",
                   help="hold an flock on FILE during each block's runs")
    p.add_argument("--threads", action="store_true",
                   help="print each run's CPU per thread kind too (stderr lines have it)")
    p.add_argument("--perf", type=Path, default=None, metavar="DIR",
                   help="profile the router and the center with `perf record` during each "
                        "traffic window; flat profiles into DIR (exploration: perf's own "
                        "cost is in the CPU figures then)")
    p.add_argument("--tiles", choices=TILES, default="wildcard",
                   help="each robot subscribes to every tile on one wildcard (an agent "
                        "before its first look) or to each tile's own key around the "
                        "recorded path (an agent's view, held for the whole run)")
    p.add_argument("--robots-process", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--per-key-tiles", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--certs", type=Path, default=None, help=argparse.SUPPRESS)
    p.add_argument("--sync", type=Path, default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.robots_process:
        robots_process(args.port, args.robots, args.seconds, args.rate, args.certs, args.sync,
                       args.per_key_tiles)
        return 0
    from bench.latency_secure import parse_modes
    from mrmap.deploy.certs import create_fleet

    if args.blocks < 1 or args.rate <= 0 or args.seconds <= 0 or args.robots < 1:
        raise SystemExit("bench.secure_cpu: --blocks, --robots, --rate and --seconds must "
                         "be positive")
    modes = parse_modes(args.modes, "bench.secure_cpu")
    root = Path(tempfile.mkdtemp(prefix="mrmap_secure_cpu_"))
    certs = root / "certs"
    create_fleet(certs, [f"r{k}" for k in range(args.robots)])
    runs: list[dict] = []
    for block in range(args.blocks):
        with measurement_lock(args.lock) as load_before:
            results = [run_one(mode, certs, args, root / f"b{block}_{mode}")
                       for mode in round_order(block, modes)]
            load_after = round(os.getloadavg()[0], 2)
        for place, r in enumerate(results):
            run = {"block": block, "place": place, **r, "load_avg_1min": [load_before,
                                                                           load_after]}
            if not args.threads:
                run.pop("threads_cpu_s_per_1000")
            print(json.dumps(run), file=sys.stderr, flush=True)
            runs.append({"block": block, **r})

    def per_block(mode: str, key: str) -> list[float]:
        return [next(r[key] for r in runs if r["block"] == b and r["mode"] == mode)
                for b in range(args.blocks)]

    result: dict = {"bench": "secure_cpu", "modes": list(modes), "blocks": args.blocks,
                    "tiles": args.tiles,
                    "robots": args.robots, "rate_hz": args.rate, "seconds": args.seconds}
    for mode in modes:
        figures = {}
        for name in (*PROCESSES, "total"):
            key = f"{name}_cpu_s_per_1000"
            values = per_block(mode, key)
            figures[key] = round(statistics.median(values), 4)
            if mode != PLAIN:
                plain = per_block(PLAIN, key)
                figures[f"{name}_extra_cpu_s_per_1000"] = round(statistics.median(
                    [v - b for v, b in zip(values, plain, strict=True)]), 4)
                summary = ratio_summary(plain, values, True)
                figures[f"{name}_ratio"] = {k: summary.get(k) for k in
                                            ("ratios", "ratio_median", "median_bound",
                                             "verdict")}
        for name in PROCESSES:
            figures[f"{name}_wakeups_per_registration"] = round(statistics.median(
                per_block(mode, f"{name}_wakeups_per_registration")), 2)
        figures["router_cpu_us_per_message"] = round(statistics.median(
            per_block(mode, "router_cpu_us_per_message")), 2)
        figures["tiles_per_registration"] = round(statistics.median(
            [t / a for t, a in zip(per_block(mode, "tiles_received"),
                                   per_block(mode, "acked"), strict=True) if a]), 2)
        result[mode] = figures
    result["load_avg_1min"] = round(os.getloadavg()[0], 2)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
