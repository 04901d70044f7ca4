"""Where a viewer's CPU goes: a paced distributed fleet (center + N agents with their own
bodies, as bench.viewer) and a viewer run in this process (`run_viewer`: page server with
one page client, optional Foxglove client-less server and MCAP recording), its threads'
CPU from /proc/self/task over the fleet's run and its Python threads' stacks sampled every
--interval seconds (a sample whose innermost frame waits, e.g. Event.wait or select, is
idle and not counted).

    python3 -m bench.viewer_profile [--robots 12] [--duration 30] [--no-record]
                                    [--interval 0.005] [--top 25]

Prints the threads' CPU [% of one core] and, per Python thread, the functions (innermost
frame in mrmap, or the innermost frame) with the most busy samples on stderr; one JSON line
last. Exploration, not a figure to compare: the viewer shares this process with the fleet
runner (its Zenoh threads are counted together).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

if not __package__:  # run as `python bench/viewer_profile.py`
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.scaling import SCAN_PERIOD_S, lidar_starts, start_at_for  # noqa: E402

# a sampled thread whose innermost frame is one of these (file name ends, function) waits
IDLE_FRAMES = {("threading.py", "wait"), ("selectors.py", "select"),
               ("threading.py", "_wait_for_tstate_lock"), ("queue.py", "get")}


def thread_cpu() -> dict[int, float]:
    """Native thread id -> CPU seconds so far, for every thread of this process."""
    hz = os.sysconf("SC_CLK_TCK")
    out = {}
    for name in os.listdir("/proc/self/task"):
        try:
            stat = Path(f"/proc/self/task/{name}/stat").read_text()
            fields = stat[stat.rindex(")") + 2:].split()
            out[int(name)] = (int(fields[11]) + int(fields[12])) / hz
        except (OSError, ValueError, IndexError):
            continue
    return out


def thread_names() -> dict[int, str]:
    """Native thread id -> name: Python's names, else the OS's (Zenoh's rx-0, ...)."""
    names = {}
    for name in os.listdir("/proc/self/task"):
        try:
            names[int(name)] = Path(f"/proc/self/task/{name}/comm").read_text().strip()
        except OSError:
            continue
    for t in threading.enumerate():
        if t.native_id is not None:
            names[t.native_id] = t.name
    return names


def frame_label(frame) -> str | None:
    """The innermost mrmap frame's `file:function` (else the innermost frame's); None when
    the innermost frame waits (IDLE_FRAMES)."""
    code = frame.f_code
    if (Path(code.co_filename).name, code.co_name) in IDLE_FRAMES:
        return None
    leaf = f"{Path(code.co_filename).name}:{code.co_name}"
    f = frame
    while f is not None:
        if "/mrmap/" in f.f_code.co_filename or "/wt/" in f.f_code.co_filename:
            label = f"{Path(f.f_code.co_filename).name}:{f.f_code.co_name}"
            return label if f is frame else f"{label} > {leaf}"
        f = f.f_back
    return leaf


class StackSampler:
    """Samples the stacks of the threads named in `watch` (a callable: thread idents to
    sample) every period_s until stop()."""

    def __init__(self, period_s: float):
        self.period_s = period_s
        self.counts: dict[str, Counter] = {}
        self.samples = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="profile-sampler", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _run(self) -> None:
        me = threading.get_ident()
        names = {}
        while not self._stop.wait(self.period_s):
            names.update({t.ident: t.name for t in threading.enumerate()})
            self.samples += 1
            for ident, frame in sys._current_frames().items():
                name = names.get(ident, "?")
                if ident == me or name in ("MainThread", "page-client"):
                    continue
                label = frame_label(frame)
                if label is not None:
                    self.counts.setdefault(name, Counter())[label] += 1

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)


def _samples_taken(state_box: dict) -> tuple[int, int]:
    """(tile samples taken from Zenoh, tile versions installed) so far by the viewer."""
    state = state_box.get("state_live")
    return (0, 0) if state is None else (state.tile_samples_taken, state.tiles_received)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--robots", type=int, default=12)
    p.add_argument("--duration", type=float, default=30.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-record", action="store_true")
    p.add_argument("--interval", type=float, default=0.005)
    p.add_argument("--top", type=int, default=25)
    args = p.parse_args(argv)

    from bench.scaling import warm_kernel_caches
    from bench.viewer import TileArrivals, _page_tiles, _zenoh_tiles
    from mrmap.deploy.demo_options import DemoOptions
    from mrmap.deploy.distributed import free_port, member_conf, run_distributed_demo
    from mrmap.deploy.viewer.process import ViewerConfig, run_viewer
    from mrmap.deploy.viewer.state import ViewState

    warm_kernel_caches()
    out = Path(tempfile.mkdtemp(prefix="mrmap_viewer_profile_"))
    port, http_port = free_port(), free_port()
    config = ViewerConfig(http=("127.0.0.1", http_port), foxglove=None,
                          record=None if args.no_record else out / "run.mcap")
    stop, page_stop = threading.Event(), threading.Event()
    state_box: dict = {"state_live": ViewState(config.level)}

    def viewer() -> None:
        state_box["state"] = run_viewer(member_conf(port), config, stop,
                                        state=state_box["state_live"])

    page, sent = TileArrivals(), TileArrivals()
    threads = [threading.Thread(target=viewer, name="viewer-main"),
               # every level-0 version the agents' keys carry (what the viewer is spared)
               threading.Thread(target=_zenoh_tiles, args=(port, sent, page_stop),
                                name="level0-counter"),
               threading.Thread(target=_page_tiles, args=(http_port, page, page_stop),
                                name="page-client")]
    for t in threads:
        t.start()
    sampler = StackSampler(args.interval)
    opts = DemoOptions(robots=args.robots, duration=args.duration, seed=args.seed, out=out,
                       progress=False)
    starts = lidar_starts(start_at_for(args.robots + 2), args.robots, False)
    window: dict = {}  # the sensing window's CPU snapshots (first scan -> + duration)

    def snapshots() -> None:
        for at, name in ((starts[0], "start"), (starts[0] + args.duration, "end")):
            if stop.wait(max(0.0, at - time.time())):
                return
            window[name] = (thread_cpu(), time.monotonic(), thread_names(),
                            _samples_taken(state_box))
            if name == "start":
                sampler.start()
            else:
                sampler.stop()

    snapper = threading.Thread(target=snapshots, name="profile-snapshots", daemon=True)
    snapper.start()
    try:
        report = run_distributed_demo(opts, agent_extra=("--drop-late", str(SCAN_PERIOD_S)),
                                      fleet_bodies=False, start_at=starts, port=port)
    finally:
        snapper.join(args.duration + 120)
        sampler.stop()
        stop.set()
        page_stop.set()
        for t in threads:
            t.join(60)
    (cpu0, t0, _, taken0), (cpu1, t1, names, taken1) = window["start"], window["end"]
    wall = t1 - t0
    by_name: Counter = Counter()
    for tid, c in cpu1.items():
        by_name[names.get(tid, str(tid))] += c - cpu0.get(tid, 0.0)
    cpu = {k: round(100 * v / wall, 2) for k, v in by_name.most_common() if v > 0}
    print(f"[viewer profile] threads' CPU, % of one core over {wall:.0f} s: {cpu}",
          file=sys.stderr)
    top = {}
    for name, counts in sorted(sampler.counts.items()):
        total = sum(counts.values())
        top[name] = {"busy_samples": total,
                     "top": [[label, n, round(100 * n / total, 1)]
                             for label, n in counts.most_common(args.top)]}
        print(f"[viewer profile] {name}: {total} busy samples", file=sys.stderr)
        for label, n in counts.most_common(args.top):
            print(f"    {100 * n / total:5.1f} %  {label}", file=sys.stderr)
    state = state_box.get("state")
    dropped = [r.get("dropped", 0) for r in report["robots"].values()]
    print(json.dumps({"bench": "viewer_profile", "robots": args.robots,
                      "duration_s": args.duration, "wall_s": round(wall, 1),
                      "thread_cpu_percent": cpu, "samples": sampler.samples,
                      "tiles_received": None if state is None else state.tiles_received,
                      "tile_samples_in_window": taken1[0] - taken0[0],
                      "tiles_installed_in_window": taken1[1] - taken0[1],
                      "page_tile_frames": sum(len(v) for v in page.by_tile.values()),
                      "level0_versions_sent": sum(len(v) for v in sent.by_tile.values()),
                      "dropped_per_robot": sum(dropped) / max(1, len(dropped)),
                      "stacks": top}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
