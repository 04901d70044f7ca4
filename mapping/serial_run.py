"""A run of one robot's consecutive scans through the serial pipeline in one compiled call:
for each scan the fused Hector step (mapping.hector_track: PositionUpdate -> Optimization ->
the gate), then RegisterScan of the scans the gate passes, straight into the shared map.

The same computation as SerialMapper.process scan by scan (tests/test_serial_run.py checks
poses and maps bit for bit); what it saves is the per-scan Python and the two dispatches
(the tracker's step and register_scan, each with dozens of kernel arguments). The loop
hands back to Python, which finishes that scan as register_scan does and goes on, only
when a registration needs what only Python does: tiles allocated (a scan reaching cells
with no tile yet), the raster's scratch grown, or a refusal (a pose beyond the grid's reach,
a prediction that is not finite).
"""

from __future__ import annotations

import math
import operator

import numpy as np

from mrmap.protocol.geometry import TileGeometry
from mrmap.protocol.kernel_cache import njit
from mrmap.protocol.messages import Scan

from .config import MappingConfig
from .gating import RegistrationGate
from .grid import TileStore
from .hector_track import _N_OUT, _OK, _REGISTER, _RESCUED, _SLIDE_REFUSED, _T, _X, _Y, _track_step
from .matching import MatcherKind
from .register import _allocate_missing, _level_arrays, _reach_limit_m, register_scan
from .register.apply import _plan_apply
from .register.masks import _MISSING_TILES
from .register.masks import _OK as _REGISTERED
from .register.raster import _raster_scan
from .register.scratch import scan_raster
from .scan_points import within_usable_range
from .tracking import RobotTracker

# state[] slots: the tracker's pose, its previous pose, the odometry at the last scan, the
# gate's last registered pose (and whether there is one), counters added by the run
_POSE, _PREVIOUS, _ODOM, _LAST = 0, 3, 6, 9
_HAS_LAST, _N_RESCUED, _N_REFUSED = 12, 13, 14
_STATE_SLOTS = 15
# what ended a run (besides its end): the scan at `stop` is handed back to Python
RUN_DONE, RUN_REGISTER, RUN_NOT_FINITE = 0, 1, 2
MIN_RUN = 8  # shorter runs go scan by scan: the call's set-up would cost more than it saves


def runnable(mapper, robot_id: str, scan: Scan) -> bool:
    """Whether `mapper` can take a run of `robot_id`'s scans like `scan` in one call: a plain
    SerialMapper (a subclass may hook process) with register_scan, the robot's tracker
    started on the fused Hector path behind a plain gate."""
    from .pipeline import SerialMapper

    if type(mapper).process is not SerialMapper.process or mapper.register is not register_scan:
        return False
    tracker = mapper.tracker(robot_id)
    return (tracker._started and tracker.fused_hector and type(tracker).step is RobotTracker.step
            and tracker.matcher is MatcherKind.HECTOR
            and type(tracker.gate) is RegistrationGate and scan.ranges.ndim == 1
            and (tracker._odom is not None or not tracker.use_odometry))


def process_run(mapper, robot_id: str, scans: list[Scan], odoms: np.ndarray) -> None:
    """SerialMapper.process for each (scans[k], odoms[k]) in turn (odoms [n, 3]: odometry
    poses x [m], y [m], theta [rad]); scans of one beam layout go through one compiled loop
    when `runnable`, the rest one by one."""
    n = len(scans)
    k = 0
    while k < n:
        e = _layout_run_end(scans, k)
        while k < e:
            if e - k >= MIN_RUN and runnable(mapper, robot_id, scans[k]):
                k = _run_layout(mapper, robot_id, scans, odoms, k, e)
                if k == e:
                    break
            # one by one: a short run, a tracker not started, a prediction not finite (which
            # process raises on)
            mapper.process(robot_id, scans[k], tuple(float(v) for v in odoms[k]))
            k += 1


def process_in_order(mapper, scans: list[Scan], odoms: np.ndarray, items) -> None:
    """SerialMapper.process(robot_id, scans[k], odoms[k]) for each (robot_id, k) of `items`
    in order; each robot's consecutive items go in as one process_run."""
    i, n = 0, len(items)
    # the per-item work as C-level maps (a Python loop per item is per-scan overhead)
    rids = list(map(_FIRST, items))
    one_robot = n > 0 and rids.count(rids[0]) == n
    while i < n:
        rid = rids[i]
        j = n if one_robot else i + 1
        while j < n and rids[j] == rid:
            j += 1
        if j - i < MIN_RUN:  # interleaved robots: scan by scan, without the run's set-up
            for _rid, k in items[i:j]:
                mapper.process(rid, scans[k], tuple(odoms[k].tolist()))
        else:
            index = list(map(_SECOND, items[i:j]))
            process_run(mapper, rid, list(map(scans.__getitem__, index)), odoms[index])
        i = j


def _run_layout(mapper, robot_id: str, scans: list[Scan], odoms: np.ndarray, k0: int,
                k1: int) -> int:
    """Scans k0..k1-1 (one layout) through the compiled loop; returns the index of the first
    scan not processed (k1, or a scan whose prediction is not finite: process() raises)."""
    config: MappingConfig = mapper.config
    tracker: RobotTracker = mapper.tracker(robot_id)
    store: TileStore = mapper.store
    scan0 = within_usable_range(scans[k0], config.sensor.usable_range)
    # one float32 row per scan (np.array of the rows: the same array as np.stack, ~1/3 of
    # its cost)
    ranges = np.array([s.ranges for s in scans[k0:k1]], dtype=np.float32)
    odom = np.ascontiguousarray(odoms[k0:k1], dtype=np.float64)
    has_odom = tracker.use_odometry and tracker._odom is not None
    state = np.zeros(_STATE_SLOTS)
    state[_POSE:_POSE + 3] = tracker.pose
    state[_PREVIOUS:_PREVIOUS + 3] = tracker._previous
    state[_ODOM:_ODOM + 3] = tracker._odom if has_odom else (0.0, 0.0, 0.0)
    last = tracker.gate.last_registered
    state[_HAS_LAST] = last is not None
    state[_LAST:_LAST + 3] = last if last is not None else (0.0, 0.0, 0.0)
    raster = scan_raster(store)
    raster.beams(scan0)
    raster.use_params(config.register, None)
    limit = _reach_limit_m(store, raster, scan0)
    c0 = store.geometry.resolution
    out = np.zeros(_N_OUT)
    cov = np.empty((3, 3))
    poses = np.empty((k1 - k0, 3))
    registered = np.zeros(k1 - k0, dtype=np.uint8)
    scratch = tracker._fused.scratch_for(ranges.shape[1])
    k = 0  # scans done: tracked, and registered when the gate passed them
    try:
        while k < k1 - k0:
            track = tracker._fused.map_args(store, scan0, tracker.gate)
            stop, status = _track_and_register(
                ranges, odom, k, has_odom, state, out, cov, scratch, *track, limit, c0,
                float(scan0.range_min), float(scan0.range_max), raster.closed, raster.params,
                *raster.scan_args(), *_level_arrays(raster, store.levels), poses, registered)
            if status == RUN_REGISTER:  # scan `stop` is tracked; Python registers it
                _finish_registration(store, raster, config, poses[stop], scans[k0 + stop],
                                     int(out[0]))
                stop += 1
            store.map_version += int(registered[k:stop].sum())
            k = stop
            if status == RUN_NOT_FINITE:
                break
    finally:  # the tracker and the mapper as process() leaves them after each scan
        _settle(mapper, robot_id, scans[k0:k0 + k], odom[:k], poses[:k], registered[:k],
                state)
    return k0 + k


def _settle(mapper, robot_id, scans, odom, poses, registered, state) -> None:
    """The tracker's state and the mapper's counters and trajectory after the run's scans
    that were done, as process() leaves them."""
    tracker = mapper.tracker(robot_id)
    tracker.pose = tuple(state[_POSE:_POSE + 3].tolist())
    tracker._previous = tuple(state[_PREVIOUS:_PREVIOUS + 3].tolist())
    if len(scans):
        tracker._odom = tuple(odom[-1].tolist())
    if state[_HAS_LAST]:
        tracker.gate.last_registered = tuple(state[_LAST:_LAST + 3].tolist())
    tracker.rescued += int(state[_N_RESCUED])
    tracker.slides_refused += int(state[_N_REFUSED])
    counters = mapper.counters[robot_id]
    counters.captured += len(scans)
    counters.optimized += len(scans)
    counters.registered += int(registered.sum())
    mapper._stamps[robot_id].extend([float(s.stamp) for s in scans])
    mapper._poses[robot_id].extend(map(tuple, poses.tolist()))


def _finish_registration(store, raster, config, pose, scan, raster_status) -> None:
    """The registration the loop handed back, as register_scan finishes it: tiles allocated
    and the plan applied again (_MISSING_TILES), else (scratch to grow, a pose beyond reach:
    nothing written yet) register_scan itself, which grows or raises its RegisterError."""
    if raster_status == _MISSING_TILES:
        from .register import _refused

        try:
            status = _MISSING_TILES
            while status == _MISSING_TILES:
                _allocate_missing(store, raster)
                status = _plan_apply(*raster.plan_args(), raster.params,
                                     *_level_arrays(raster, store.levels))
        except Exception as e:
            raise _refused(store, e, 0) from e
        return
    register_scan(store, tuple(pose.tolist()), within_usable_range(
        scan, config.sensor.usable_range), config.register)
    store.map_version -= 1  # counted with the run's registrations


def _layout_run_end(scans: list[Scan], k: int) -> int:
    """The end of the run of scans from k on with scans[k]'s beam layout (shape, angles,
    range limits), compared inline: a helper call per scan is per-scan overhead."""
    first = scans[k]
    shape, angle_min, increment = first.ranges.shape, first.angle_min, first.angle_increment
    range_min, range_max = first.range_min, first.range_max
    n = len(scans)
    if k == 0 and all(map(_is_finite_number, _LAYOUT(first)[:4])):
        layouts = list(map(_LAYOUT, scans))  # the common case, every scan alike: one C pass
        if layouts.count(layouts[0]) == n:
            return n
    e = k + 1
    while e < n:
        s = scans[e]
        if not (s.angle_increment == increment and s.angle_min == angle_min
                and s.range_max == range_max and s.range_min == range_min
                and s.ranges.shape == shape):
            break
        e += 1
    return e


def _is_finite_number(value) -> bool:
    """A layout field that compares equal to itself (tuple equality takes an identical NaN
    for equal; the field by field test above does not)."""
    return isinstance(value, (int, float)) and math.isfinite(value)


_LAYOUT = operator.attrgetter("angle_min", "angle_increment", "range_min", "range_max",
                              "ranges.shape")
_FIRST, _SECOND = operator.itemgetter(0), operator.itemgetter(1)


@njit(cache=True)
def _track_and_register(ranges, odom, k0, has_odom, state, out, cov, scratch, config, indices,
                        pools, origins, cell_size, level_stats, limit, c0, range_min,
                        range_max, closed, params, beam, row_start, cross_x, cross_dir,
                        cross_tmp_x, cross_tmp_row, free_bits, occ_bits, extents, tile_slots,
                        tile_changed, tile_dims, missing, queue, info, pool_tmp, r_indices,
                        r_origins, logodds, probs, versions, dirty, states, state_versions,
                        poses, registered):
    """Scans k0.. of `ranges` [n, beams] (m, float32; odom [n, 3] the odometry poses) through
    _track_step and, when the gate passes, _raster_scan (at `range_max`, the usable range
    applied), state[] (the `state[]` slots) carried from scan to scan. Poses go to poses[k]
    (x [m], y [m], theta [rad]), registered[k] = 1 for each scan written. Returns (k,
    RUN_DONE) at the end; (k, RUN_REGISTER) when scan k is tracked but its registration needs
    Python (out[0] = _raster_scan's status; |x|, |y| >= limit [m]: beyond the grid's reach,
    nothing written); (k, RUN_NOT_FINITE) when scan k's prediction is not finite (not
    tracked)."""
    n = ranges.shape[0]
    for k in range(k0, n):
        pose = (state[_POSE], state[_POSE + 1], state[_POSE + 2])
        previous = (state[_PREVIOUS], state[_PREVIOUS + 1], state[_PREVIOUS + 2])
        odom_prev = (state[_ODOM], state[_ODOM + 1], state[_ODOM + 2])
        odom_now = (odom[k, 0], odom[k, 1], odom[k, 2])
        if not has_odom:
            odom_prev = odom_now = (0.0, 0.0, 0.0)
        last = (state[_LAST], state[_LAST + 1], state[_LAST + 2])
        _track_step(ranges[k], config, indices, pools, origins, cell_size, pose, previous,
                    odom_prev, odom_now, has_odom, state[_HAS_LAST] != 0.0, last, level_stats,
                    out, cov, scratch)
        if out[_OK] == 0.0:
            return k, RUN_NOT_FINITE
        x, y, t = out[_X], out[_Y], out[_T]
        state[_PREVIOUS:_PREVIOUS + 3] = state[_POSE:_POSE + 3]
        state[_POSE] = x
        state[_POSE + 1] = y
        state[_POSE + 2] = t
        state[_ODOM] = odom[k, 0]
        state[_ODOM + 1] = odom[k, 1]
        state[_ODOM + 2] = odom[k, 2]
        state[_N_RESCUED] += out[_RESCUED]
        state[_N_REFUSED] += out[_SLIDE_REFUSED]
        poses[k, 0] = x
        poses[k, 1] = y
        poses[k, 2] = t
        if out[_REGISTER] == 0.0:
            continue
        state[_HAS_LAST] = 1.0
        state[_LAST] = x
        state[_LAST + 1] = y
        state[_LAST + 2] = t
        registered[k] = 1
        if not (abs(x) < limit and abs(y) < limit):  # register_scan's own reach check
            out[0] = -1.0
            return k, RUN_REGISTER
        status = _raster_scan(x, y, t, ranges[k], range_min, range_max, c0, closed, params,
                              beam, row_start, cross_x, cross_dir, cross_tmp_x, cross_tmp_row,
                              free_bits, occ_bits, extents, tile_slots, tile_changed,
                              tile_dims, missing, queue, info, pool_tmp, r_indices, r_origins,
                              logodds, probs, versions, dirty, states, state_versions)
        if status != _REGISTERED:
            out[0] = status
            return k, RUN_REGISTER
    return n, RUN_DONE


def warm_run(config: MappingConfig, scan: Scan, use_odometry: bool = True) -> None:
    """Load (or compile) the compiled loop: a stand-in run of `scan` on a scratch map, so a
    replay's first run does not pay for it (mapping.warm_up warms the scan-by-scan path)."""
    from .pipeline import SerialMapper

    g = config.grid
    store = TileStore(TileGeometry(g.resolution, g.levels, g.tile_size))
    mapper = SerialMapper(store, {"r0": (0.0, 0.0, 0.0)}, MatcherKind.HECTOR, use_odometry,
                          config)
    odoms = np.zeros((MIN_RUN + 1, 3))
    odoms[:, 0] = 0.01 * np.arange(MIN_RUN + 1)
    process_run(mapper, "r0", [scan] * (MIN_RUN + 1), odoms)


__all__ = ["MIN_RUN", "process_in_order", "process_run", "runnable", "warm_run"]
