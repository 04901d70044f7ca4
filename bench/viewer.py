"""What a viewer costs and how fast it shows the map: paced distributed runs (`mrmap center`
+ N agents with their own bodies, late scans dropped, as bench.scaling), side by side in one
invocation, without a viewer and with `mrmap view` (page + Foxglove server + MCAP
recording), alternating which goes first.

Per run: the center's CPU [% of one core over its life], the agents' mean CPU, scans dropped
per robot, the capture -> tiles-and-ack-back latency p99 of the agents, and with the
viewer: the viewer's CPU; the tile-to-page latency: a page client (a WebSocket client of the
viewer's /ws, as the page is) and a Zenoh subscriber of the level-0 tiles in this process
stamp each tile version's arrival (the Zenoh stamper runs in both runs, so the viewer is
the one difference); for every version the subscriber got, the first version
>= it on the page, against the target of 0.5 s; the recording's size per robot-minute and
whether it kept up (raw scans recorded against the frames the agents handled: a scan
dropped late never becomes a frame), and its bytes by topic kind (messages' payloads, before
compression). Each run notes the load average at its start and end.

    python3 -m bench.viewer [--robots 3] [--duration 40] [--pairs 1] [--control]
                            [--runs without,with,without] [--lock FILE]
                            [--viewer-nice N] [--viewer-outputs-nice N]
                            [--viewer-sched idle|normal]

Targets (issue 14): the center's CPU with a viewer <= 1.05 x without; the agents' latency
p99 not above 1.1 x without; tile-to-page p99 <= 0.5 s; the recording keeps up (>= 99 % of
the raw scans). `all_runs_real_time` says whether every run's agents kept real time (<= 1 %
of their scans dropped late): when not, the machine was saturated and the ratios are noise.
`fleet_real_time_without_viewer` false: the fleet drops scans with no viewer at all (the
machine is short, not the viewer): say so beside the figures and measure fewer robots.
`agent_latency_p99_noise_ratios`: each run without a viewer against the previous one (with
`--control` or more pairs): a ratio beyond 1.1 there means one pair cannot decide the
latency target, and `agent_latency_p99_pairs` decides it over pairs (per-pair ratios, their
median and its sign-test bound, bench.secure_pairs: run `--pairs 5` or more). `with-normal`
runs (in `--runs`) put the viewer at `--sched normal`: what SCHED_IDLE changes;
`with-no-record` runs leave the recording out (the agents then publish no raw frames): the
viewer's cost apart from the recording's; `recording_cost`: the `with` runs against the
`with-no-record` ones (agents' p99, their CPU, the center's, the viewer's).
`with-pose-stream`, `with-agent-tiles` and `with-coarse` (no recording either) change one of
the viewer's streams: the robots' poses from their 40 Hz pose streams (`mrmap view --poses
stream`), the finest tiles on the agents' keys at their rate (`--agents-tiles`), the map at
level 1 (`--level 1`; its tile-to-page not measured).
Prints each run on stderr and one JSON line last. Measures only.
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

import numpy as np

if not __package__:  # run as `python bench/viewer.py`: `bench` lives in the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.scaling import (  # noqa: E402 - after the path fix above
    SCAN_PERIOD_S,
    ChildCpu,
    MachineTime,
    lidar_starts,
    start_at_for,
)

TILE_TARGET_S = 0.5
CENTER_CPU_TARGET = 1.05
LATENCY_TARGET = 1.1


class TileArrivals:
    """(tx, ty) -> [(arrival [s, Unix], version)], appended on a receiving thread; for the
    page, also the viewer's stamps of each version sent (tx, ty, version) -> (taken,
    installed, sent) [s, Unix] from its tile_timing."""

    def __init__(self):
        self.lock = threading.Lock()
        self.by_tile: dict[tuple[int, int], list[tuple[float, int]]] = {}
        self.stamps: dict[tuple[int, int, int], tuple[float, float, float]] = {}

    def add_stamps(self, rows) -> None:
        with self.lock:
            for tx, ty, version, taken, installed, sent in rows:
                self.stamps.setdefault((tx, ty, version), (taken, installed, sent))

    def add(self, tile: tuple[int, int], version: int) -> None:
        now = time.time()
        with self.lock:
            self.by_tile.setdefault(tile, []).append((now, version))


def _zenoh_tiles(port: int, arrivals: TileArrivals, stop: threading.Event) -> None:
    import msgpack
    import zenoh

    from mrmap.deploy.distributed import member_conf
    from mrmap.protocol import keys

    def on_tile(sample):
        # the center's own tiles: read tx, ty and version from the msgpack map, without the
        # codec's checks of 4,096 cells (this stamper sees every version, ~900 a second at 12
        # robots, in both runs of a pair)
        body = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
        arrivals.add((body["tx"], body["ty"]), body["version"] % 2**31)

    with zenoh.open(zenoh.Config.from_json5(member_conf(port))) as session:
        sub = session.declare_subscriber(keys.tile_wildcard_key("default", 0), on_tile)
        stop.wait()
        sub.undeclare()


def _page_tiles(http_port: int, arrivals: TileArrivals, stop: threading.Event) -> None:
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    from mrmap.deploy.viewer.web import split_tiles_frame
    deadline = time.monotonic() + 300
    while not stop.is_set() and time.monotonic() < deadline:
        try:
            with connect(f"ws://127.0.0.1:{http_port}/ws?timing=1", max_size=None) as ws:
                while not stop.is_set():
                    try:
                        frame = ws.recv(timeout=0.5)
                    except TimeoutError:
                        continue
                    if isinstance(frame, bytes):  # one tile or several (web.tiles_frame)
                        for tx, ty, _size, version, _occ in split_tiles_frame(frame):
                            arrivals.add((tx, ty), version)
                    else:
                        arrivals.add_stamps(json.loads(frame).get("tile_timing", ()))
                return
        except ConnectionClosed:
            return  # the viewer stopped
        except OSError:
            stop.wait(0.5)  # the viewer is not up yet


# the tile -> page path's stages, each from the previous stamp: the center's publication
# (this process's Zenoh subscriber) -> the viewer takes the sample from its channel (drain
# period, starvation) -> decoded and installed (the per-tile decode interval) -> the page
# push starts -> the page client has the frame
PATH_STAGES = ("to_viewer", "decode_wait", "to_push", "push")


def _stage_split(t0: float, t1: float, stamps) -> list[float] | None:
    if stamps is None:
        return None
    taken, installed, sent = stamps
    points = [t0, max(t0, taken), max(t0, installed), max(t0, sent), t1]
    return [max(0.0, b - a) for a, b in zip(points, points[1:], strict=False)]


def tile_to_page_latency(center: TileArrivals, page: TileArrivals) -> dict:
    """For every tile version that reached the Zenoh subscriber: the delay until the page
    had that version or a newer one of that tile [s]; versions never shown count as
    missing. `stages`: the delay split along the path (PATH_STAGES, from the viewer's
    stamps of the version shown), p50 and p99 of each and their mean over the delays at or
    above the p99 (where the tail's time is)."""
    delays, splits, missing = [], [], 0
    for tile, sent in center.by_tile.items():
        shown = sorted(page.by_tile.get(tile, []))
        for t0, version in sent:
            hit = next(((t, v) for t, v in shown if v >= version and t >= t0 - 0.05), None)
            if hit is None:
                missing += 1
                continue
            t1, v1 = hit
            delays.append(max(0.0, t1 - t0))
            splits.append(_stage_split(t0, t1, page.stamps.get((*tile, v1))))
    a = np.asarray(delays)
    if a.size == 0:
        return {"n": 0, "missing": missing}
    row = {"n": int(a.size), "missing": missing, "p50_s": float(np.percentile(a, 50)),
           "p99_s": float(np.percentile(a, 99)), "max_s": float(a.max()),
           "within_target": float(np.mean(a <= TILE_TARGET_S))}
    known = [(d, s) for d, s in zip(delays, splits, strict=True) if s is not None]
    if known:
        d = np.asarray([k[0] for k in known])
        parts = np.asarray([k[1] for k in known])
        tail = parts[d >= np.percentile(d, 99)]
        row["stages"] = {name: {"p50_s": round(float(np.percentile(parts[:, k], 50)), 4),
                                "p99_s": round(float(np.percentile(parts[:, k], 99)), 4),
                                "mean_in_tail_s": round(float(tail[:, k].mean()), 4)}
                         for k, name in enumerate(PATH_STAGES)}
        row["stamped_share"] = round(len(known) / len(delays), 4)
    return row


def run_once(robots: int, duration_s: float, seed: int, with_viewer: bool,
             viewer_nice: int | None = None, outputs_nice: int | None = None,
             viewer_sched: str | None = None, recording: bool = True,
             viewer_level: int | None = None, viewer_poses: str | None = None,
             viewer_agents_tiles: bool = False,
             stand_in: tuple[str, ...] | None = None,
             start_at: float | None = None) -> dict:
    """One run; stand_in: bench.viewer_stand_ins arguments (a stand-in process beside the
    fleet instead of a viewer, started with the run, stopped at its end); start_at: the
    first robot's first scan [s, Unix time] (None: bench.scaling.start_at_for the fleet)."""
    import resource
    import subprocess

    from mrmap.deploy.demo_options import DemoOptions
    from mrmap.deploy.distributed import free_port, run_distributed_demo
    from mrmap.deploy.viewer.child import ViewRequest

    out = Path(tempfile.mkdtemp(prefix=f"mrmap_viewer_{robots}_{int(with_viewer)}_"))
    port, http_port, fox_port = free_port(), free_port(), free_port()
    record = out / "run.mcap"
    viewer = ViewRequest(("127.0.0.1", http_port), ("127.0.0.1", fox_port),
                         str(record) if recording else None,
                         preset="simulation", nice=viewer_nice,
                         outputs_nice=outputs_nice, sched=viewer_sched,
                         level=viewer_level, poses=viewer_poses,
                         agents_tiles=viewer_agents_tiles) \
        if with_viewer else None
    opts = DemoOptions(robots=robots, duration=duration_s, seed=seed, out=out,
                       progress=False, viewer=viewer)
    center_tiles, page_tiles = TileArrivals(), TileArrivals()
    stop = threading.Event()
    # the tile stamper runs in both runs: the one difference between them is the viewer
    threads = [threading.Thread(target=_zenoh_tiles, args=(port, center_tiles, stop))]
    if with_viewer:
        threads.append(threading.Thread(target=_page_tiles, args=(http_port, page_tiles, stop)))
    for t in threads:
        t.start()
    starts = lidar_starts(start_at or start_at_for(robots + 2), robots, False)
    load_before = os.getloadavg()[0]
    stand_in_proc = None
    if stand_in:
        argv = [sys.executable, "-m", "bench.viewer_stand_ins", *stand_in]
        if stand_in[0] == "null-observer":
            argv += ["--port", str(port)]
        stand_in_proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                         cwd=str(Path(__file__).resolve().parents[1]))
    own0, wall0 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
    try:
        with ChildCpu() as cpu, MachineTime() as machine:
            report = run_distributed_demo(opts, agent_extra=("--drop-late", str(SCAN_PERIOD_S)),
                                          fleet_bodies=False, start_at=starts, port=port)
    finally:
        stop.set()
        for t in threads:
            t.join(30)
        stand_in_row = _stop_stand_in(stand_in_proc)
    own1, wall1 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
    life = cpu.percent()
    dropped = [r.get("dropped", 0) for r in report["robots"].values()]
    captured = sum(r.get("captured", 0) for r in report["robots"].values())
    # the frames the agents handled (a dropped scan never became a frame to record)
    handled = sum(r.get("captured", 0) - r.get("dropped", 0) for r in report["robots"].values())
    row = {"center_cpu_percent": life.get("center"),
           "agent_cpu_percent": round(float(np.mean([v for k, v in life.items()
                                                     if k.startswith("r")] or [0])), 2),
           "dropped_per_robot": float(np.mean(dropped)) if dropped else 0.0,
           "real_time": captured > 0 and sum(dropped) <= REAL_TIME_DROPPED_SHARE * captured,
           "latency_p99_ms": report["latency_ms"]["p99"], **machine.figures(),
           "load_1min_start_end": [round(load_before, 2), round(os.getloadavg()[0], 2)],
           # this process (the tile stamper; with a viewer the page client too) [% of a core]
           "bench_cpu_percent": round(100 * (own1.ru_utime + own1.ru_stime - own0.ru_utime
                                             - own0.ru_stime) / (wall1 - wall0), 2),
           **slow_frame_figures(out / "agents", starts[0]),
           "out": str(out)}  # bench.latency_stages OUT: where the agents' latency went
    if stand_in_row is not None:
        row["stand_in_cpu_percent"] = stand_in_row.get("cpu_percent")
    if with_viewer:
        row["viewer_cpu_percent"] = next((v for k, v in life.items() if " view" in k), None)
        # the stamper sees level 0: a coarser page is not compared with it
        row["tile_to_page"] = tile_to_page_latency(center_tiles, page_tiles) \
            if not viewer_level else {"not_measured": f"level {viewer_level} shown"}
        if recording:
            row.update(_recording(record, robots, duration_s, handled))
    return row


SLOW_FRAME_BIN_S = 10.0  # the kept slow frames counted per this much of the run


def slow_frame_figures(agents_dir: Path, start_s: float) -> dict:
    """The agents' slow frames (robot_agent.slow_frames, each agent's summary in
    agents_dir): how many of how many frames, and the kept ones (each agent's first
    MAX_KEPT) per SLOW_FRAME_BIN_S from the first robot's sensor start (start_s, Unix)
    with their median wait runnable for a core [ms]: when in the run they fall and why."""
    slow = frames = 0
    bins: dict[int, int] = {}
    runq: list[float] = []
    for path in sorted(agents_dir.glob("agent_*.json")):
        try:
            summary = json.loads(path.read_text()).get("slow_frames") or {}
        except (OSError, ValueError):
            continue
        slow += summary.get("slow", 0)
        frames += summary.get("frames", 0)
        for frame in summary.get("kept", ()):
            k = int((frame["at_epoch_s"] - start_s) // SLOW_FRAME_BIN_S)
            bins[k] = bins.get(k, 0) + 1
            if frame.get("runq_ms") is not None:
                runq.append(frame["runq_ms"])
    return {"slow_frames": slow, "frames": frames,
            "slow_frames_kept_by_10s": [bins.get(k, 0) for k in range(max(bins, default=-1) + 1)],
            "slow_frames_runq_median_ms": round(float(np.median(runq)), 2) if runq else None}


def _stop_stand_in(proc) -> dict | None:
    """Close a stand-in's stdin (it stops), wait for it; its JSON line (None: no stand-in)."""
    if proc is None:
        return None
    try:
        out, _ = proc.communicate(timeout=30)
    except Exception:  # noqa: BLE001 - a stuck stand-in is killed, its figure lost
        proc.kill()
        proc.wait(10)
        return {}
    lines = [ln for ln in out.decode().splitlines() if ln.startswith("{")]
    return json.loads(lines[-1]) if lines else {}


def topic_kind(topic: str) -> str:
    """`/robots/r3/scan` -> `robots/scan`, `/mrmap/robot/r0/raw/odom` -> `mrmap/raw/odom`,
    `/map` -> `map`: a topic without its robot id."""
    parts = topic.strip("/").split("/")
    if parts[0] == "robots" and len(parts) > 2:
        return "/".join(["robots", *parts[2:]])
    if parts[:2] == ["mrmap", "robot"] and len(parts) > 3:
        return "/".join(["mrmap", *parts[3:]])
    return "/".join(parts)


# a run kept real time when its agents dropped at most this share of their scans late; the
# with/without ratios mean something only when both runs did (a saturated machine: neither)
REAL_TIME_DROPPED_SHARE = 0.01
KEPT_UP_SHARE = 0.99  # the recording keeps up when it holds this share of the handled scans


def _recording(path: Path, robots: int, duration_s: float, handled: int) -> dict:
    """The recording's size per robot-minute, its raw scans against the frames the agents
    handled (kept up: >= KEPT_UP_SHARE of them) and its payload bytes by topic kind."""
    from mcap.reader import make_reader

    raw = 0
    by_kind: dict[str, int] = {}
    with open(path, "rb") as f:
        for _s, channel, message in make_reader(f).iter_messages():
            raw += channel.topic.endswith("/raw/scan")
            kind = topic_kind(channel.topic)
            by_kind[kind] = by_kind.get(kind, 0) + len(message.data)
    size = path.stat().st_size
    return {"recording_bytes": size,
            "recording_mb_per_robot_minute": round(size / 1e6 / (robots * duration_s / 60), 3),
            "recorded_raw_scans": raw, "handled_scans": handled,
            "recording_kept_up": raw >= KEPT_UP_SHARE * handled,
            "recording_payload_bytes_by_kind": dict(sorted(by_kind.items()))}


WITHOUT = "without"
WITH = "with"  # the viewer at its defaults (or --viewer-sched / --viewer-nice)
WITH_NORMAL = "with-normal"  # the viewer at --sched normal: what SCHED_IDLE changes
# the page and Foxglove only: no recording, so the agents publish no raw frames (a recorder's
# token asks for them): the viewer's cost apart from the recording's
WITH_NO_RECORD = "with-no-record"
# no recording and one of the viewer's streams changed (what each costs the agents): its
# poses from the agents' 40 Hz pose streams (`--poses stream`); the finest tiles on the
# agents' keys, every version (`--agents-tiles`, as before the center's observer tiles);
# the map at level 1 (a quarter of the tiles, each at the center's coarse rate; its
# tile -> page not measured). In commit 9c37699 `with-no-poses` was the viewer with
# `--poses registrations` (now the default) and every other stream as before.
WITH_POSE_STREAM = "with-pose-stream"
WITH_AGENT_TILES = "with-agent-tiles"
WITH_COARSE = "with-coarse"
VARIANTS = {WITH_POSE_STREAM: {"viewer_poses": "stream"},
            WITH_AGENT_TILES: {"viewer_agents_tiles": True},
            WITH_COARSE: {"viewer_level": 1}}
# no viewer, a stand-in beside the fleet instead (bench.viewer_stand_ins): what the fleet
# does for a viewer with none of the viewer's CPU (a peer declaring the viewer's
# subscriptions, with-null-recorder also the recorder's and its token, draining nothing), and
# the viewer's CPU with nothing done for it (a SCHED_IDLE burner of --burner-share of a core)
WITH_NULL_OBSERVER = "with-null-observer"
WITH_NULL_RECORDER = "with-null-recorder"
WITH_NULL_RECORDER_IDLE = "with-null-recorder-idle"  # its Zenoh threads under SCHED_IDLE
WITH_BURNER = "with-burner"
STAND_INS = {WITH_NULL_OBSERVER: ("null-observer",),
             WITH_NULL_RECORDER: ("null-observer", "--recorder"),
             WITH_NULL_RECORDER_IDLE: ("null-observer", "--recorder", "--zenoh-idle"),
             WITH_BURNER: ("burner",)}
RUN_KINDS = (WITHOUT, WITH, WITH_NORMAL, WITH_NO_RECORD, WITH_POSE_STREAM, WITH_AGENT_TILES,
             WITH_COARSE, *STAND_INS)


def run_plan(pairs: int, control: bool, runs: str | None = None) -> list[str]:
    """The runs in order: `runs` as given (comma separated RUN_KINDS), else `pairs` pairs
    without / with, alternating which goes first, and with `control` one more run without
    at the end (two runs without a viewer against each other: the noise of the ratios)."""
    if runs:
        plan = [r.strip() for r in runs.split(",") if r.strip()]
        bad = [r for r in plan if r not in RUN_KINDS]
        if bad or not plan:
            raise ValueError(f"--runs {runs!r}: use a comma list of {', '.join(RUN_KINDS)}")
        return plan
    plan = []
    for k in range(pairs):
        plan += [WITHOUT, WITH] if k % 2 == 0 else [WITH, WITHOUT]
    return plan + ([WITHOUT] if control else [])


def pairs_of(plan: list[str], rows: list[dict], kind: str = WITH) -> list[tuple[dict, dict]]:
    """(without, with) rows of back-to-back pairs in plan order: each `kind` run with the
    run without a viewer next to it (taken once)."""
    out, used = [], set()
    for k, run in enumerate(plan):
        if run != kind:
            continue
        for j in (k - 1, k + 1) if k % 2 else (k + 1, k - 1):
            if 0 <= j < len(plan) and plan[j] == WITHOUT and j not in used:
                used.add(j)
                out.append((rows[j], rows[k]))
                break
    return out


def noise_ratios(rows: list[dict], key: str) -> list[float]:
    """Each run without a viewer against the one before it (key's figure): what the ratio
    is with no difference between the runs at all."""
    values = [r.get(key) for r in rows]
    return [round(b / a, 3) for a, b in zip(values, values[1:], strict=False)
            if a and b is not None]


def kinds_ratio(runs: dict[str, list[dict]], kind: str, base: str, key: str) -> float | None:
    """The mean of key over the `kind` runs against its mean over the `base` runs (None
    when either has no figure): e.g. with against with-no-record, the recording's cost."""
    def mean(rows):
        values = [r[key] for r in rows if r.get(key) is not None]
        return float(np.mean(values)) if values else None

    a, b = mean(runs.get(base, [])), mean(runs.get(kind, []))
    return round(b / a, 3) if a and b is not None else None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--robots", type=int, default=3)
    p.add_argument("--duration", type=float, default=40.0, help="seconds per run")
    p.add_argument("--pairs", type=int, default=1, help="runs with and without, alternated")
    p.add_argument("--control", action="store_true",
                   help="one more run without a viewer at the end: the no-viewer runs' "
                        "ratio to each other is the figures' noise")
    p.add_argument("--runs", default=None, metavar="KINDS",
                   help=f"the runs in this order instead of --pairs ({', '.join(RUN_KINDS)}; "
                        "e.g. without,with,without)")
    p.add_argument("--lock", default=None, metavar="FILE",
                   help="hold an exclusive flock on FILE for each run (not between runs)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--viewer-nice", type=int, default=None, metavar="N",
                   help="the viewer's --nice (default: its own default)")
    p.add_argument("--viewer-outputs-nice", type=int, default=None, metavar="N",
                   help="the viewer's --outputs-nice: Foxglove and the recording N nicer "
                        "than its page path (default: its own default)")
    p.add_argument("--viewer-sched", choices=("idle", "normal"), default=None,
                   help="the viewer's --sched in the `with` runs (default: its own, idle)")
    p.add_argument("--burner-share", type=float, default=0.07, metavar="SHARE",
                   help="with-burner runs: the burner's share of one core (the viewer's "
                        "CPU without the recording: ~0.065)")
    args = p.parse_args(argv)
    try:
        plan = run_plan(args.pairs, args.control, args.runs)
    except ValueError as e:
        print(f"bench.viewer: {e}", file=sys.stderr)
        return 2
    from bench.scaling import warm_kernel_caches
    from bench.secure_pairs import measurement_lock, ratio_summary

    warm_kernel_caches()
    rows: list[dict] = []
    for kind in plan:
        sched = "normal" if kind == WITH_NORMAL else args.viewer_sched
        stand_in = STAND_INS.get(kind)
        if kind == WITH_BURNER:
            stand_in = (*stand_in, "--share", str(args.burner_share))
        with measurement_lock(args.lock):
            row = run_once(args.robots, args.duration, args.seed,
                           kind != WITHOUT and kind not in STAND_INS,
                           args.viewer_nice, args.viewer_outputs_nice, sched,
                           recording=kind in (WITH, WITH_NORMAL), stand_in=stand_in,
                           **VARIANTS.get(kind, {}))
        row["kind"] = kind
        rows.append(row)
        print(f"[viewer bench] {kind}: {json.dumps(row)}", file=sys.stderr, flush=True)
    runs = {kind: [r for r in rows if r["kind"] == kind] for kind in RUN_KINDS}

    def mean(rows, key):
        values = [r[key] for r in rows if r.get(key) is not None]
        return float(np.mean(values)) if values else None

    def ratio(kind, key):
        a, b = mean(runs[WITHOUT], key), mean(runs[kind], key)
        return round(b / a, 3) if a and b else None

    viewed = runs[WITH] + runs[WITH_NORMAL]  # the runs that record
    page_p99 = max((r["tile_to_page"].get("p99_s", float("inf")) for r in runs[WITH]),
                   default=None)
    pairs = pairs_of(plan, rows)
    latency_noise = noise_ratios(runs[WITHOUT], "latency_p99_ms")
    result = {
        "bench": "viewer", "robots": args.robots, "duration_s": args.duration,
        "plan": plan, "viewer_nice": args.viewer_nice,
        "viewer_outputs_nice": args.viewer_outputs_nice, "viewer_sched": args.viewer_sched,
        "center_cpu_ratio": ratio(WITH, "center_cpu_percent"),
        "center_cpu_target": CENTER_CPU_TARGET,
        "agent_latency_p99_ratio": ratio(WITH, "latency_p99_ms"),
        "agent_latency_target": LATENCY_TARGET,
        "agent_cpu_ratio": ratio(WITH, "agent_cpu_percent"),
        "slow_frames_ratio": ratio(WITH, "slow_frames"),
        # two runs without a viewer against each other: a ratio beyond the target here
        # means one pair cannot decide it (the paired verdict below, over --pairs)
        "agent_latency_p99_noise_ratios": latency_noise,
        "center_cpu_noise_ratios": noise_ratios(runs[WITHOUT], "center_cpu_percent"),
        "dropped_per_robot_noise_ratios": noise_ratios(runs[WITHOUT], "dropped_per_robot"),
        "noise_beyond_latency_target": any(max(r, 1 / r) > LATENCY_TARGET
                                           for r in latency_noise if r > 0),
        # per back-to-back pair with / without: median, sign-test bound, verdict
        "agent_latency_p99_pairs": ratio_summary(
            [a["latency_p99_ms"] for a, _ in pairs], [b["latency_p99_ms"] for _, b in pairs],
            higher_is_worse=True, target=LATENCY_TARGET - 1),
        "center_cpu_pairs": ratio_summary(
            [a["center_cpu_percent"] for a, _ in pairs],
            [b["center_cpu_percent"] for _, b in pairs],
            higher_is_worse=True, target=CENTER_CPU_TARGET - 1),
        "tile_to_page_p99_s": page_p99, "tile_to_page_target_s": TILE_TARGET_S,
        # the worst run's median and its share of versions on the page within the target
        "tile_to_page_p50_s": max((r["tile_to_page"].get("p50_s", float("inf"))
                                   for r in runs[WITH]), default=None),
        "tile_to_page_within_target": min((r["tile_to_page"].get("within_target", 0.0)
                                           for r in runs[WITH]), default=None),
        "recording_mb_per_robot_minute": mean(viewed, "recording_mb_per_robot_minute"),
        "recording_kept_up": all(r.get("recording_kept_up") for r in viewed),
        "dropped_per_robot": {kind: mean(runs[kind], "dropped_per_robot")
                              for kind in RUN_KINDS if runs[kind]},
        "all_runs_real_time": all(r["real_time"] for r in rows),
        # False: the fleet drops scans late with no viewer at all (the machine is short,
        # not the viewer's doing): say so beside the figures, and try fewer robots
        "fleet_real_time_without_viewer": all(r["real_time"] for r in runs[WITHOUT]),
        "runs": runs,
    }
    # the recording's own cost: the runs with it against the viewer's runs without it
    result["recording_cost"] = {
        key: kinds_ratio(runs, WITH, WITH_NO_RECORD, key)
        for key in ("latency_p99_ms", "agent_cpu_percent", "center_cpu_percent",
                    "viewer_cpu_percent")}
    for kind in (WITH_NORMAL, WITH_NO_RECORD, *VARIANTS, *STAND_INS):
        if runs[kind]:
            result[kind.replace("-", "_")] = {
                "center_cpu_ratio": ratio(kind, "center_cpu_percent"),
                "agent_latency_p99_ratio": ratio(kind, "latency_p99_ms"),
                "agent_cpu_ratio": ratio(kind, "agent_cpu_percent"),
                "slow_frames_ratio": ratio(kind, "slow_frames"),
                "tile_to_page_p99_s": max((r["tile_to_page"]["p99_s"] for r in runs[kind]
                                           if "p99_s" in r.get("tile_to_page", {})),
                                          default=None)}
    result["meets"] = {
        "center_cpu": result["center_cpu_ratio"] is not None
        and result["center_cpu_ratio"] <= CENTER_CPU_TARGET,
        "agent_latency": result["agent_latency_p99_ratio"] is not None
        and result["agent_latency_p99_ratio"] <= LATENCY_TARGET,
        "tile_to_page": page_p99 is not None and page_p99 <= TILE_TARGET_S,
        "recording": result["recording_kept_up"]}
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
