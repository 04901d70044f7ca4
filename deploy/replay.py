"""`mrmap replay LOG`: a real CARMEN laser log through the same pipeline as the simulation.

Two ways to run it, both as fast as they can:

* ``serial``: one process; every scan through SerialMapper (PositionUpdate -> Optimization ->
  gated RegisterScan) on one TileStore;
* distributed (default): `mrmap center` and one `mrmap agent --source log` per robot as
  separate OS processes over Zenoh on loopback (the fleet runner, deploy.fleet, as the
  demo); each agent stays within a few unacknowledged registrations of
  the center, so it never runs ahead of the shared map.

The scans keep the sensor's real geometry (beam count and angles from the log, range_max =
min(no-return value, usable range)); the odometry of a scan is the pose the log stores with
it. The map frame is the log's odometry frame: robot r0 starts at the odometry pose of the
first replayed scan.

``split K``: the replayed scans are cut into K contiguous, time-disjoint segments of equal
length, replayed at the same time as robots r0..r(K-1) on one shared map. Robot k starts
at the pose at which its segment begins in the single-robot run (known initial poses, as in
the paper): that run is the serial single-robot replay of the same scans with the same
options, run first (its outputs go to ``<out>/single``), or read from a TUM file given
as ``initial_poses_from`` (e.g. the robot_r0.tum of an earlier single-robot replay). In
the serial mode the K streams are interleaved by time since their segment's start.

What the real logs need: a usable-range cutoff of 30 m, a registration gate of 0.1 m /
0.05 rad, the tracker's rescue of poor matches and hector's odometry prior
(LOG_ODOMETRY_PRIOR); why, with the measurements: docs/decisions/0005-real-log-profile.md.

Timing: the serial replay first loads the numba kernels on the first scan (mapping.warm_up:
1-15 s on a shared machine, more after a kernel's source changed), then times the pipeline
alone: ``scans_per_s`` (wall) and ``scans_per_cpu_s`` (CPU, the steadier
figure when other jobs share the cores).

Outputs in ``out``: map.pgm + map.yaml + map.png (with the trajectories), robot_<id>.tum
per robot and trajectory.tum (all robots, one pose per replayed scan, in stamp order), and
report.json: ``scans_per_s`` and, with a relations file, the Kümmerle et al. 2009 metric of
the relations whose two stamps lie in the replayed span under ``kummerle``; the log's
odometry alone on the same relations under ``kummerle_odometry``; with --split also
``kummerle_intra`` (both stamps in one segment) and ``kummerle_inter`` (in two segments:
the consistency of the shared map across robots).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from mrmap.mapping.config import GridConfig, HectorConfig, MappingConfig
from mrmap.mapping.config_check import check_config
from mrmap.mapping.grid import TileStore
from mrmap.mapping.kernel_load_collector import collector_paused_for_kernel_loads
from mrmap.mapping.kummerle import kummerle_metric
from mrmap.mapping.matching import MatcherKind
from mrmap.mapping.pipeline import SerialMapper
from mrmap.mapping.presets import (  # noqa: F401 - LOG_GATE, LOG_ODOMETRY_PRIOR kept for callers
    LOG_GATE,
    LOG_ODOMETRY_PRIOR,
    LOG_USABLE_RANGE,
    real_logs,
    with_odometry_prior,
)
from mrmap.mapping.serial_run import process_in_order, warm_run
from mrmap.mapping.warm_up import warm_kernels
from mrmap.protocol.carmen import CarmenLog, read_relations
from mrmap.protocol.errors import MrmapError
from mrmap.protocol.geometry import TileGeometry
from mrmap.protocol.log_files import read_log
from mrmap.protocol.log_glitches import merge_skipped, skipped_report
from mrmap.protocol.rosbag import RobotTopics

from . import outputs

# the real-log profile lives in mapping.presets (these names kept for callers)
DEFAULT_USABLE_RANGE = LOG_USABLE_RANGE
PROGRESS_PERIOD_S = 0.25  # wall seconds between progress bar refreshes


class ReplayError(MrmapError):
    """Bad replay options (empty span, split larger than the span, bad initial poses file)."""


@dataclass
class ReplayOptions:
    log: Path
    relations: Path | None = None
    matcher: MatcherKind = MatcherKind.HECTOR
    use_odometry: bool = True
    split: int = 1  # robots the log is cut into
    serial: bool = False
    first_scan: int = 0  # replay scans first_scan .. first_scan + max_scans - 1
    max_scans: int | None = None
    out: Path = Path("out/replay")
    usable_range: float = DEFAULT_USABLE_RANGE  # [m] readings beyond it are no-hit beams
    resolution: float = 0.05  # [m] finest map cell
    levels: int = 3
    # registration gate [m, rad], both matchers: on the real logs 0.1 m / 0.05 rad is
    # measured better than the simulation-tuned hector default (intel 0.035 vs 0.35 m)
    gate_distance: float = LOG_GATE[0]
    gate_angle: float = LOG_GATE[1]
    initial_poses_from: Path | None = None  # TUM of a single-robot run (--split)
    progress: bool = True
    odometry_prior: bool = True  # hector: LOG_ODOMETRY_PRIOR (with odometry only)
    # a ROS bag: its topics (None: found from the bag's types) and the laser mount
    # (x [m], y [m], yaw [rad]; None: from /tf_static)
    scan_topic: str | None = None
    odom_topic: str | None = None
    laser_offset: tuple[float, float, float] | None = None
    # a bag of several robots recorded together: each one's topics (robot id, scan, odom);
    # they replay at once on one map, each starting at its odometry pose of its first scan
    robots: tuple[RobotTopics, ...] = ()
    viewer: object = None  # deploy.viewer.child.ViewRequest: --view / --record
    # serial: mapping.loop_pipeline; distributed: the center's pose graph
    # (center/loop_closure_thread.py)
    loop_closure: bool = True
    unknown_start: bool = False  # several robots: all but r0 start unknown (joining)
    loop_config: object = None  # mapping.loop_closure.LoopClosureConfig (None: its defaults)

    def __post_init__(self):
        try:
            self.matcher = MatcherKind(self.matcher)  # a caller's string too
        except ValueError:
            raise ReplayError(f"matcher must be hector or gmapping, got {self.matcher!r}") \
                from None

    def as_dict(self) -> dict:
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, Path):
                d[k] = str(v)
            elif isinstance(v, MatcherKind):
                d[k] = v.value
        return d


@dataclass(frozen=True)
class ReplaySpan:
    """The replayed scans of a log, with their odometry and the robots' segments."""

    log: CarmenLog
    first: int  # index in the log of the first replayed scan
    stop: int  # one past the last
    segments: tuple[tuple[int, int], ...]  # per robot: [a, b) in log scan indices
    # robots recorded together (a multi-robot bag: one segment each, on one clock) and their
    # topics; empty: one robot's log, cut into time-disjoint segments r0, r1, ...
    robots: tuple[RobotTopics, ...] = ()

    @property
    def stamps(self) -> np.ndarray:
        return self.log.scan_stamps[self.first:self.stop]

    @property
    def robot_ids(self) -> list[str]:
        if self.robots:
            return [r.robot_id for r in self.robots]
        return [f"r{k}" for k in range(len(self.segments))]


def log_hector(hector: HectorConfig) -> HectorConfig:
    """Hector's config for a real log (mapping.presets.with_odometry_prior; why the
    simulation keeps it off: docs/decisions/0005-real-log-profile.md)."""
    return with_odometry_prior(hector)


def replay_config(opts: ReplayOptions) -> MappingConfig:
    """The resolved mapping config of a replay: the real_logs preset (mapping.presets) with
    the options' grid, usable-range cutoff, odometry prior on or off and registration gate."""
    base = MappingConfig()
    return check_config(real_logs(odometry_prior=opts.odometry_prior,
                                  gate=(opts.gate_distance, opts.gate_angle),
                                  usable_range=opts.usable_range,
                                  grid=GridConfig(resolution=opts.resolution, levels=opts.levels,
                                                  tile_size=base.grid.tile_size)),
                        "replay mapping config")


def split_segments(first: int, stop: int, k: int) -> tuple[tuple[int, int], ...]:
    """[first, stop) cut into k contiguous [a, b) segments whose lengths differ by <= 1."""
    n = stop - first
    if k < 1 or n < 2 * k:
        raise ReplayError(f"cannot split {n} scans into {k} robots (need >= 2 scans each)")
    edges = [first + (n * i) // k for i in range(k + 1)]
    return tuple((edges[i], edges[i + 1]) for i in range(k))


def load_robots_span(opts: ReplayOptions) -> ReplaySpan:
    """Several robots of one bag: their scans one after the other in one CarmenLog, one
    segment each."""
    if opts.split > 1 or opts.first_scan or opts.max_scans is not None:
        raise ReplayError("several --robot: --split, --first-scan and --max-scans do not apply")
    ids = [r.robot_id for r in opts.robots]
    if len(set(ids)) != len(ids):
        raise ReplayError(f"--robot: robot ids repeat ({', '.join(ids)})")
    logs = [read_log(opts.log, max_range=opts.usable_range, topics=r,
                     laser_offset=opts.laser_offset) for r in opts.robots]
    edges = np.cumsum([0] + [len(g.scans) for g in logs])
    merged = replace(logs[0], scans=[s for g in logs for s in g.scans],
                     scan_odom=np.vstack([g.scan_odom for g in logs]),
                     scan_pose=np.vstack([g.scan_pose for g in logs]),
                     odom=np.vstack([g.odom for g in logs]),
                     skipped=merge_skipped([g.skipped for g in logs]),
                     topics={r.robot_id: g.topics for r, g in zip(opts.robots, logs,
                                                                  strict=True)})
    segments = tuple((int(edges[k]), int(edges[k + 1])) for k in range(len(logs)))
    return ReplaySpan(merged, 0, int(edges[-1]), segments, tuple(opts.robots))


def load_span(opts: ReplayOptions) -> ReplaySpan:
    if len(opts.robots) > 1:
        return load_robots_span(opts)
    log = read_log(opts.log, max_range=opts.usable_range,
                   topics=RobotTopics("r0", opts.scan_topic, opts.odom_topic),
                   laser_offset=opts.laser_offset)
    n = len(log.scans)
    if n == 0:
        raise ReplayError(f"{opts.log}: no laser scans (FLASER / ROBOTLASER1 lines)")
    first = int(opts.first_scan)
    if not 0 <= first < n:
        raise ReplayError(f"--first-scan {first} outside the log's {n} scans")
    stop = n if opts.max_scans is None else min(n, first + int(opts.max_scans))
    if stop - first < 1:
        raise ReplayError(f"--max-scans {opts.max_scans}: nothing to replay")
    return ReplaySpan(log, first, stop, split_segments(first, stop, opts.split)
                      if opts.split > 1 else ((first, stop),))


def store_for(grid: GridConfig) -> TileStore:
    return TileStore(TileGeometry(resolution=grid.resolution, levels=grid.levels,
                                  tile_size=grid.tile_size))


class ProgressBar:
    """A one-line progress bar on stderr (redrawn in place on a terminal, one line per
    refresh otherwise)."""

    def __init__(self, total: int, label: str, enabled: bool = True, width: int = 30):
        self.total = max(1, int(total))
        self.label = label
        self.enabled = enabled
        self.width = width
        self._tty = sys.stderr.isatty()
        self._t0 = time.monotonic()
        self._next = 0.0
        self._last_line = ""

    def update(self, done: int, extra: str = "", force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if not force and now < self._next:
            return
        self._next = now + (PROGRESS_PERIOD_S if self._tty else 2.0)
        frac = min(1.0, done / self.total)
        filled = int(round(frac * self.width))
        rate = done / max(now - self._t0, 1e-9)
        line = (f"[{self.label}] |{'#' * filled}{'.' * (self.width - filled)}| "
                f"{done}/{self.total} scans {100 * frac:5.1f}%  {rate:7.0f} scans/s {extra}")
        self._last_line = line
        if self._tty:
            print("\r" + line, end="", file=sys.stderr, flush=True)
        else:
            print(line, file=sys.stderr, flush=True)

    def close(self, done: int, extra: str = "") -> None:
        if not self.enabled:
            return
        self.update(done, extra, force=True)
        if self._tty:
            print(file=sys.stderr, flush=True)


# ---------------------------------------------------------------- serial


def interleaved_order(span: ReplaySpan) -> list[tuple[str, int]]:
    """(robot id, log scan index) in the order the serial replay hands them in: the robots'
    streams merged by time since their own segment's first scan (they start together)."""
    stamps = span.log.scan_stamps
    keys, items = [], []
    for rid, (a, b) in zip(span.robot_ids, span.segments, strict=True):
        rel = stamps[a:b] - (0.0 if span.robots else stamps[a])  # together: one clock
        keys.append(rel)
        items.extend((rid, k) for k in range(a, b))
    order = np.argsort(np.concatenate(keys), kind="stable")
    return [items[i] for i in order]


@dataclass(frozen=True)
class MappingTimes:
    """Where a serial replay's time went [s]: warm_up (loading / compiling the numba kernels
    on a throwaway map, before the clock starts: the C++ library is compiled ahead of time
    too), mapping (wall time in the pipeline), mapping_cpu (CPU time of it: on a shared
    machine the steadier figure)."""

    warm_up: float
    mapping: float
    mapping_cpu: float


def warm_up(span: ReplaySpan, config: MappingConfig, matcher: MatcherKind | str,
            use_odometry: bool, batch: bool = True) -> float:
    """Load (or compile) the pipeline's kernels on the first replayed scan
    (mapping.warm_up), so the timed run does not pay for it; returns the seconds it took.
    batch: also RegisterScan's batch form (only re-renders and joins call it)."""
    t0 = time.perf_counter()
    with collector_paused_for_kernel_loads():  # numba's start-up: no garbage to trace
        warm_kernels(config, span.log.scans[span.first], MatcherKind(matcher), use_odometry,
                     batch=batch)
        if MatcherKind(matcher) is MatcherKind.HECTOR:  # the compiled runs
            warm_run(config, span.log.scans[span.first], use_odometry)
    return time.perf_counter() - t0


def run_serial_mapping(span: ReplaySpan, initial_poses: dict, config: MappingConfig,
                       matcher: MatcherKind | str, use_odometry: bool,
                       progress: bool = True, label: str = "replay",
                       loops=None, unknown=()) -> tuple[SerialMapper, MappingTimes]:
    """Every replayed scan through one SerialMapper (a LoopClosingMapper with loops, a
    LoopClosureConfig; a JoiningMapper with unknown-start robots); returns it and the times
    (pipeline time only: reading the log and the warm-up are excluded)."""
    warm_up_s = warm_up(span, config, matcher, use_odometry,
                        batch=loops is not None or bool(unknown))
    store = store_for(config.grid)
    if unknown:
        from .unknown_start import joining_mapper

        mapper = joining_mapper(store, initial_poses, unknown, matcher, use_odometry, config,
                                loops)
    elif loops is None:
        mapper = SerialMapper(store, initial_poses, MatcherKind(matcher), use_odometry, config)
    else:
        from mrmap.mapping.loop_pipeline import LoopClosingMapper

        mapper = LoopClosingMapper(store, initial_poses, MatcherKind(matcher), use_odometry,
                                   config, loops)
    scans = span.log.scans
    odom = [tuple(row) for row in span.log.scan_odom.tolist()]  # plain floats, once
    order = interleaved_order(span)
    bar = ProgressBar(len(order), label, progress)
    mapping_s = 0.0
    cpu0 = time.process_time()
    process = mapper.process
    # a plain SerialMapper takes each robot's consecutive scans as one compiled run
    in_runs = loops is None and not unknown
    chunk = 256  # timed in chunks: perf_counter per scan would be a visible share
    for c0 in range(0, len(order), chunk):
        t0 = time.perf_counter()
        if in_runs:
            process_in_order(mapper, scans, span.log.scan_odom, order[c0:c0 + chunk])
        else:
            for rid, k in order[c0:c0 + chunk]:
                process(rid, scans[k], odom[k])
        mapping_s += time.perf_counter() - t0
        bar.update(min(c0 + chunk, len(order)))
    if loops is not None or unknown:
        mapper.finish()  # last closures, whole-graph optimization, re-render at the final poses
    cpu_s = time.process_time() - cpu0  # includes the progress bar's few redraws
    bar.close(len(order))
    return mapper, MappingTimes(warm_up_s, mapping_s, cpu_s)


def initial_poses_for(span: ReplaySpan, opts: ReplayOptions, config: MappingConfig
                      ) -> tuple[dict, dict]:
    """Known initial poses of the robots and where they came from (for the report)."""
    start = tuple(float(v) for v in span.log.scan_odom[span.first])
    if len(span.segments) == 1:
        return {"r0": start}, {"source": "odometry pose of the first replayed scan"}
    if span.robots:
        return ({rid: tuple(float(v) for v in span.log.scan_odom[a])
                 for rid, (a, _b) in zip(span.robot_ids, span.segments, strict=True)},
                {"source": "each robot's odometry pose at its first scan (one shared frame)"})
    if opts.initial_poses_from is not None:
        from mrmap.protocol.tum import read_tum

        ref_stamps, ref_poses = read_tum(opts.initial_poses_from)
        source = {"source": "single-robot trajectory", "file": str(opts.initial_poses_from)}
    else:
        single = replace(opts, split=1, out=Path(opts.out) / "single",
                         initial_poses_from=None)
        single_span = replace(span, segments=((span.first, span.stop),))
        report = _serial_replay(single, single_span, config)
        ref_stamps, ref_poses = _read_back(Path(single.out) / "robot_r0.tum")
        source = {"source": "single-robot serial replay run first", "dir": str(single.out),
                  "single_robot_kummerle": report.get("kummerle")}
    stamps = span.log.scan_stamps
    poses = {}
    for rid, (a, _b) in zip(span.robot_ids, span.segments, strict=True):
        i = int(np.argmin(np.abs(ref_stamps - stamps[a])))
        if abs(ref_stamps[i] - stamps[a]) > 1e-6:
            raise ReplayError(f"initial poses: the single-robot trajectory has no pose at "
                              f"stamp {stamps[a]!r} (segment {rid} starts there; nearest "
                              f"{ref_stamps[i]!r})")
        poses[rid] = tuple(float(v) for v in ref_poses[i])
    return poses, source


def _loop_closure_report(opts: ReplayOptions, span: ReplaySpan, mapper) -> dict:
    """The loop closer's counters; robot_<id>.online.tum (the live poses) beside the
    optimized robot_<id>.tum, and with relations the live trajectory's metric."""
    from mrmap.protocol.tum import write_tum

    online = mapper.online_trajectories()
    for rid, (stamps, poses) in online.items():
        write_tum(Path(opts.out) / f"robot_{rid}.online.tum", stamps, poses,
                  header=f"mrmap replay: robot {rid} as estimated live (before loop closure)")
    out = {"loop_closure": mapper.summary()}
    if opts.relations is not None:
        rel = span_relations(read_relations(opts.relations), span.stamps)
        stamps = np.concatenate([t[0] for t in online.values()])
        poses = np.concatenate([t[1] for t in online.values()])
        out["kummerle_online"] = kummerle_metric(stamps, poses, rel)
    return out


def _read_back(path: Path):
    from mrmap.protocol.tum import read_tum

    return read_tum(path)


def _serial_replay(opts: ReplayOptions, span: ReplaySpan, config: MappingConfig,
                   initial: dict | None = None, initial_source: dict | None = None) -> dict:
    unknown = tuple(span.robot_ids[1:]) if opts.unknown_start else ()
    if initial is None and unknown:  # only r0's start is known: the log's odometry there
        a0 = span.segments[0][0] if span.robots else span.first
        initial = {"r0": tuple(float(v) for v in span.log.scan_odom[a0])}
        initial_source = {"source": "r0: odometry pose of its first scan; the others unknown"}
    if initial is None:
        initial, initial_source = initial_poses_for(span, opts, config)
    label = "replay serial" if len(span.segments) == 1 else f"replay serial x{len(span.segments)}"
    loops = None
    if opts.loop_closure:
        from mrmap.mapping.loop_closure import LoopClosureConfig

        loops = opts.loop_config or LoopClosureConfig()
    mapper, times = run_serial_mapping(span, initial, config, opts.matcher,
                                       opts.use_odometry, opts.progress, label, loops, unknown)
    trajectories = mapper.trajectories()
    report = finish(opts, span, mapper.store, trajectories, mapper.counters, config)
    if loops is not None or unknown:
        report.update(_loop_closure_report(opts, span, mapper))
    if unknown:
        report["joining"] = mapper.joining()
    n = span.stop - span.first
    report.update({
        "mode": "serial",
        "mapping_time_s": times.mapping,
        "mapping_cpu_s": times.mapping_cpu,
        "warm_up_s": times.warm_up,
        "scans_per_s": n / times.mapping if times.mapping > 0 else float("nan"),
        "scans_per_cpu_s": n / times.mapping_cpu if times.mapping_cpu > 0 else float("nan"),
        "initial_poses": {rid: list(p) for rid, p in initial.items()},
        "initial_poses_source": initial_source,
    })
    outputs.write_report(opts.out, report)
    return report


# ---------------------------------------------------------------- evaluation + files


def span_relations(relations: np.ndarray, stamps: np.ndarray) -> np.ndarray:
    """The relations whose two stamps lie within the replayed stamps' range."""
    lo, hi = float(stamps.min()), float(stamps.max())
    inside = ((relations[:, 0] >= lo) & (relations[:, 0] <= hi)
              & (relations[:, 1] >= lo) & (relations[:, 1] <= hi))
    return relations[inside]


def segment_of(stamps, segment_starts: np.ndarray) -> np.ndarray:
    """Index of the segment each stamp falls in, given the segments' first stamps."""
    return np.searchsorted(segment_starts, np.asarray(stamps), side="right") - 1


def evaluate_relations(span: ReplaySpan, trajectories: dict, relations: np.ndarray) -> dict:
    """kummerle (all relations in the span), kummerle_odometry (the log's odometry on the
    same ones) and, for a split log, kummerle_intra / kummerle_inter."""
    stamps = np.concatenate([t[0] for t in trajectories.values()])
    poses = np.concatenate([t[1] for t in trajectories.values()])
    rel = span_relations(relations, span.stamps)
    out = {"relations_in_span": int(len(rel)), "relations_total": int(len(relations))}
    out["kummerle"] = kummerle_metric(stamps, poses, rel)
    out["kummerle_odometry"] = kummerle_metric(
        span.stamps, span.log.scan_odom[span.first:span.stop], rel)
    if len(span.segments) > 1 and not span.robots:
        starts = span.log.scan_stamps[[a for a, _ in span.segments]]
        same = segment_of(rel[:, 0], starts) == segment_of(rel[:, 1], starts)
        out["kummerle_intra"] = kummerle_metric(stamps, poses, rel[same])
        out["kummerle_inter"] = kummerle_metric(stamps, poses, rel[~same])
    return out


def finish(opts: ReplayOptions, span: ReplaySpan, store: TileStore, trajectories: dict,
           counters: dict, config: MappingConfig) -> dict:
    """Map, TUM files and the report of a finished replay (the report is not yet written)."""
    out = Path(opts.out)
    outputs.write_map(out, store, trajectories)
    for rid, (stamps, poses) in trajectories.items():
        outputs.write_trajectories(out, rid, stamps, poses)
    all_stamps = np.concatenate([t[0] for t in trajectories.values()])
    all_poses = np.concatenate([t[1] for t in trajectories.values()])
    order = np.argsort(all_stamps, kind="stable")
    from mrmap.protocol.tum import write_tum

    write_tum(out / "trajectory.tum", all_stamps[order], all_poses[order],
              header=f"mrmap replay of {opts.log}: every replayed scan, all robots")
    report = outputs.evaluate_run(store, None, None, trajectories, None, counters, config)
    log = span.log
    report.update({
        "log": str(opts.log), "options": opts.as_dict(),
        "scans_in_log": len(log.scans), "scans_replayed": span.stop - span.first,
        "span": [span.first, span.stop],
        "segments": {rid: list(seg) for rid, seg in zip(span.robot_ids, span.segments,
                                                        strict=True)},
        "sensor": _sensor_summary(log, span),
        "log_seconds": float(span.stamps[-1] - span.stamps[0]),
        "log_skipped": skipped_report(log.skipped),
    })
    if getattr(log, "topics", None):
        report["bag"] = log.topics
    if opts.relations is not None:
        report.update(evaluate_relations(span, trajectories, read_relations(opts.relations)))
    return report


def _sensor_summary(log: CarmenLog, span: ReplaySpan) -> dict:
    s = log.scans[span.first]
    return {"beams": int(len(s.ranges)), "angle_min_rad": float(s.angle_min),
            "angle_increment_rad": float(s.angle_increment), "range_min_m": float(s.range_min),
            "range_max_m": float(s.range_max)}


# ---------------------------------------------------------------- distributed

AGENT_BUDGET_S = 3600.0  # the longest a replay may take before it is called stuck


def _replay_agent_argv(opts: ReplayOptions, rid: str, seg, pose, port: int,
                       agents_dir: Path, topics: RobotTopics | None = None) -> list[str]:
    """A replay agent's command line; topics: a robot of a multi-robot bag (it reads its own
    topics, all of its scans)."""
    from .distributed import center_endpoint, cli_argv

    x, y, th = pose
    if topics is not None:
        seg = (0, "")
        opts = replace(opts, scan_topic=topics.scan_topic,
                       odom_topic=topics.odom_topic or opts.odom_topic)
    argv = cli_argv("agent", "--robot", rid, "--source", "log", "--log", str(opts.log),
                    "--log-scans", f"{seg[0]}:{seg[1]}",
                    f"--initial-pose={x!r},{y!r},{th!r}",  # "=": a pose may start with "-"
                    "--usable-range", repr(float(opts.usable_range)),
                    "--matcher", opts.matcher.value,
                    "--gate", f"{opts.gate_distance!r},{opts.gate_angle!r}",
                    "--fast", "--out", str(agents_dir),
                    "--connect", center_endpoint(port), "--listen", "tcp/127.0.0.1:0")
    if not opts.use_odometry:
        argv.append("--no-odom")
    if not opts.odometry_prior:
        argv.append("--no-odom-prior")
    for flag, value in (("--scan-topic", opts.scan_topic), ("--odom-topic", opts.odom_topic)):
        if value is not None:
            argv += [flag, value]
    if opts.laser_offset is not None:
        argv += ["--laser-offset", ",".join(repr(float(v)) for v in opts.laser_offset)]
    return argv


def _distributed_replay(opts: ReplayOptions, span: ReplaySpan, config: MappingConfig) -> dict:
    from .fleet import counters_of, run_fleet, trajectories_of, write_center_toml
    from .unknown_start import center_roster, unknown_start_argv

    out = Path(opts.out)
    unknown = tuple(span.robot_ids[1:]) if opts.unknown_start else ()
    if unknown:  # only r0's start is known (the log's odometry there); the others: (0, 0, 0)
        a0 = span.segments[0][0] if span.robots else span.first
        initial = {rid: (0.0, 0.0, 0.0) for rid in span.robot_ids}
        initial["r0"] = tuple(float(v) for v in span.log.scan_odom[a0])
        initial_source = {"source": "r0: odometry pose of its first scan; the others unknown"}
    else:
        initial, initial_source = initial_poses_for(span, opts, config)
    center_toml = write_center_toml(out, center_roster(initial, unknown), config, fast=True,
                                    save_period_s=30.0, loop_closure=opts.loop_closure)
    agents_dir = out / "agents"
    bar = ProgressBar(span.stop - span.first, f"replay x{len(initial)}", opts.progress)

    def argv_of(rid: str, seg, topics):
        return lambda port: unknown_start_argv(_replay_agent_argv(
            opts, rid, seg, initial[rid], port, agents_dir, topics), rid, unknown)

    def progress(watch, poses, elapsed) -> None:
        if elapsed is None:
            bar.close(poses.count)
            return
        s = watch.stats
        bar.update(poses.count, "" if s is None else
                   f" registered {sum(s.registered.values())} queue {s.queue_depth}")

    run = run_fleet(out, center_toml,
                    {rid: argv_of(rid, seg, topics)
                     for rid, seg, topics in zip(span.robot_ids, span.segments,
                                                 span.robots or (None,) * len(span.segments),
                                                 strict=True)},
                    AGENT_BUDGET_S, on_poll=progress, count_poses=True, viewer=opts.viewer)
    trajectories, _ = trajectories_of(run.summaries)
    from .loop_outputs import loop_closure_outputs

    live = trajectories
    loops = loop_closure_outputs(out, live, None, run.summaries, f"mrmap replay of {opts.log}")
    if loops is not None:
        trajectories = loops.pop("trajectories")
    joining = None
    if unknown:
        from .unknown_start import distributed_joining, placed_trajectories

        joining = distributed_joining(out / "center", run.summaries)
        live = placed_trajectories(live, run.summaries, joining)  # the live metric too
        if loops is None:
            trajectories = placed_trajectories(trajectories, run.summaries, joining)
    counters = {}
    for rid, s in run.summaries.items():
        counters[rid] = {**counters_of(s), "wall_s": s["wall_s"],
                         "scans_per_s": s["scans"] / s["wall_s"] if s["wall_s"] else None}
    report = finish(opts, span, run.store, trajectories, counters, config)
    scans = sum(c["captured"] for c in counters.values())
    agents_s, final_stats = run.agents_s, run.final_stats
    report.update({
        "mode": "distributed",
        "loop_closure": loops if loops is not None else {"enabled": False},
        "wall_time_s": agents_s,
        "scans_per_s": scans / agents_s if agents_s > 0 else float("nan"),
        "scans_per_s_what": "all robots' scans / wall time from the agents' start to the "
                            "last agent's exit (agent start-up included)",
        "initial_poses": {rid: list(p) for rid, p in initial.items()},
        "initial_poses_source": initial_source,
        "center": {} if final_stats is None else {
            "registered": final_stats.registered, "rejected": final_stats.rejected,
            "latency_p50_ms": final_stats.latency_p50_ms,
            "latency_p99_ms": final_stats.latency_p99_ms},
    })
    if loops is not None and opts.relations is not None:
        report["kummerle_online"] = evaluate_relations(
            span, live, read_relations(opts.relations))["kummerle"]
    if joining is not None:
        report["joining"] = joining
    outputs.write_report(out, report)
    return report


# ---------------------------------------------------------------- entry


def run_replay(opts: ReplayOptions) -> dict:
    """Replay opts.log (serially or as processes); write the files into opts.out; return
    the report as written to report.json."""
    if not (math.isfinite(opts.usable_range) and opts.usable_range > 0):
        raise ReplayError(f"usable range must be a positive number, got {opts.usable_range}")
    if opts.unknown_start and opts.split < 2 and len(opts.robots) < 2:
        raise ReplayError("--unknown-start needs several robots (--split K, K >= 2)")
    config = replay_config(opts)
    span = load_span(opts)
    Path(opts.out).mkdir(parents=True, exist_ok=True)
    if opts.serial:
        return _serial_replay(opts, span, config)
    return _distributed_replay(opts, span, config)
