"""The serial pipeline on a synthetic room: robots' scans in turn, one shared map."""

import math

import numpy as np
import pytest

from mrmap.mapping.config import MappingConfig
from mrmap.mapping.grid import TileStore
from mrmap.mapping.matching import MatcherKind
from mrmap.mapping.metrics import absolute_trajectory_error, map_accuracy, trinary_from_logodds
from mrmap.mapping.pipeline import DeadReckoningMapper, PipelineError, SerialMapper
from mrmap.protocol.messages import Scan

RES = 0.05
# a 6 x 4 m room with a pillar and an L-shaped wall piece: (x0, y0, x1, y1) segments
SEGMENTS = np.array([
    [0, 0, 6, 0], [6, 0, 6, 4], [6, 4, 0, 4], [0, 4, 0, 0],
    [2.0, 1.5, 2.5, 1.5], [2.5, 1.5, 2.5, 2.0], [2.5, 2.0, 2.0, 2.0], [2.0, 2.0, 2.0, 1.5],
    [4.0, 4.0, 4.0, 3.0], [4.0, 3.0, 4.6, 3.0],
], dtype=np.float64)
BEAMS, FOV, RANGE_MAX = 541, math.radians(270), 30.0
N_SCANS = 80  # per robot


def _scan(pose, stamp, rng):
    x, y, th = pose
    ang = -FOV / 2 + np.arange(BEAMS) * (FOV / (BEAMS - 1))
    dx, dy = np.cos(ang + th), np.sin(ang + th)
    x0, y0, x1, y1 = (SEGMENTS[:, k][None, :] for k in range(4))
    ex, ey = x1 - x0, y1 - y0
    den = dx[:, None] * ey - dy[:, None] * ex
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((x0 - x) * ey - (y0 - y) * ex) / den
        u = ((x0 - x) * dy[:, None] - (y0 - y) * dx[:, None]) / den
    t = np.where((np.abs(den) > 1e-12) & (t > 0) & (u >= 0) & (u <= 1), t, np.inf)
    r = t.min(axis=1) + rng.normal(0.0, 0.005, BEAMS)
    r = np.where(np.isfinite(r), r, RANGE_MAX).astype(np.float32)
    return Scan(stamp=stamp, angle_min=-FOV / 2, angle_increment=FOV / (BEAMS - 1),
                range_min=0.1, range_max=RANGE_MAX, ranges=r)


def _path(start, end, n, th):
    s = np.linspace(0, 1, n)[:, None]
    xy = (1 - s) * np.asarray(start) + s * np.asarray(end)
    return np.column_stack([xy, np.full(n, th) + 0.3 * np.sin(np.linspace(0, 3, n))])


def _truth(shape_cells=(80, 120)):
    """Ground truth raster of the segments at RES (occupied where a segment passes)."""
    occ = np.zeros(shape_cells, dtype=bool)
    for x0, y0, x1, y1 in SEGMENTS:
        n = int(max(abs(x1 - x0), abs(y1 - y0)) / (RES / 4)) + 1
        xs, ys = np.linspace(x0, x1, n), np.linspace(y0, y1, n)
        i = np.clip(np.floor(xs / RES - 1e-9).astype(int), 0, shape_cells[1] - 1)
        j = np.clip(np.floor(ys / RES - 1e-9).astype(int), 0, shape_cells[0] - 1)
        occ[j, i] = True
    return occ


@pytest.mark.parametrize("matcher", [MatcherKind.HECTOR, MatcherKind.GMAPPING])
def test_two_robots_share_one_map(matcher):
    rng = np.random.default_rng(0)
    paths = {"r0": _path((1.0, 1.0), (5.0, 1.2), N_SCANS, 0.0),
             "r1": _path((5.0, 2.8), (1.0, 3.0), N_SCANS, math.pi)}
    store = TileStore()
    cfg = MappingConfig()
    initial = {rid: tuple(p[0]) for rid, p in paths.items()}
    mapper = SerialMapper(store, initial, matcher, True, cfg)
    dead = DeadReckoningMapper(TileStore(), initial, cfg)
    drift = {rid: np.zeros(3) for rid in paths}
    for k in range(N_SCANS):
        for rid, p in paths.items():
            # odometry: the true pose plus a slowly growing bias (a frame that drifts)
            drift[rid] += [0.003, -0.002, 0.0012]
            odom = tuple(p[k] + drift[rid])
            scan = _scan(p[k], 0.025 * k, rng)
            mapper.process(rid, scan, odom)
            dead.process(rid, scan, odom)
    for rid, c in mapper.counters.items():
        assert c.captured == N_SCANS and c.optimized == N_SCANS - 1
        assert 10 <= c.registered < N_SCANS, (rid, c)
    truth = _truth()
    ate, ate_dead = [], []
    for rid, p in paths.items():
        stamps, poses = mapper.trajectory(rid)
        assert poses.shape == (N_SCANS, 3)
        ate.append(absolute_trajectory_error(stamps, poses, stamps, p).rmse)
        ate_dead.append(absolute_trajectory_error(*dead.trajectories()[rid], stamps, p).rmse)
    assert max(ate) < 0.05 and max(ate) < 0.5 * min(ate_dead), (ate, ate_dead)
    lo, origin = store.dense(0)
    acc = map_accuracy(truth, (0.0, 0.0), trinary_from_logodds(lo), origin, RES)
    lo_d, origin_d = dead.store.dense(0)
    acc_d = map_accuracy(truth, (0.0, 0.0), trinary_from_logodds(lo_d), origin_d, RES)
    assert acc.truth_to_map_cells < 1.0
    assert acc.truth_to_map_cells < acc_d.truth_to_map_cells


def test_unknown_robot_is_refused():
    mapper = SerialMapper(TileStore(), {"r0": (0.0, 0.0, 0.0)}, MatcherKind.HECTOR)
    scan = _scan((1.0, 1.0, 0.0), 0.0, np.random.default_rng(0))
    with pytest.raises(PipelineError, match="unknown robot 'r9'"):
        mapper.process("r9", scan, (0.0, 0.0, 0.0))


def test_bad_initial_pose_is_refused():
    with pytest.raises(PipelineError, match="r0"):
        SerialMapper(TileStore(), {"r0": (0.0, float("nan"), 0.0)}, MatcherKind.HECTOR)
