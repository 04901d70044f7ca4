"""The sim body's compiled per-scan paths (sim2d.lidar_kernel, sim2d.reaction_kernel) give
bit for bit what the numpy expressions they replaced gave: those are kept here as the
references, and compared on real scans of a driving fleet and on random ones."""

import math

import numpy as np
import pytest

from mrmap.sim2d.config import FollowerConfig, LidarConfig
from mrmap.sim2d.lidar import Lidar
from mrmap.sim2d.raycast import cast_rays
from mrmap.sim2d.reaction_kernel import array_sum, react
from mrmap.sim2d.simulation import Simulation
from mrmap.sim2d.world import load_world


def _reference_scan_ranges(lidar_config, rng, pose, grid, dynamic, owners, owner):
    """Lidar.scan's ranges as numpy computed them (session 8)."""
    c = lidar_config
    angles = c.angle_min + c.angle_increment * np.arange(c.beams)
    d = cast_rays(grid, pose[:2], angles + pose[2], c.range_max, dynamic, owners, owner)
    noisy = d + c.noise_sigma * rng.standard_normal(d.shape[0])
    return np.where(np.isfinite(d) & (noisy < c.range_max), np.maximum(noisy, c.range_min),
                    c.range_max).astype(np.float32)


def _reference_react(c: FollowerConfig, ranges, range_max, cos, sin, hl, hw, v_max, w_max,
                     v, w, err):
    """RouteFollower._react as numpy computed it (session 8)."""
    r = np.asarray(ranges, dtype=np.float64)
    valid = r < range_max
    px = r * cos
    py = r * sin
    margin = 0.08
    front = valid & (px > 0.0) & (np.abs(py) < hw + margin)
    gap = (px[front].min() - hl) if front.any() else math.inf
    if gap < c.slow_clearance:
        scale = (gap - c.stop_clearance) / (c.slow_clearance - c.stop_clearance)
        v = min(v, max(0.0, v_max * scale))
    if gap < c.stop_clearance and abs(err) < math.radians(60.0):
        left = np.where(valid & (py > 0) & (px > -hl), r, range_max)
        right = np.where(valid & (py < 0) & (px > -hl), r, range_max)
        turn = 1.0 if left.mean() > right.mean() + 0.2 else -1.0
        w = turn * 0.8 * w_max
    beside = valid & (np.abs(px) < hl + 0.1)
    side_gap = np.abs(py) - hw
    near = beside & (side_gap < c.side_clearance)
    if near.any():
        push = np.sum(-np.sign(py[near]) * (c.side_clearance - side_gap[near]))
        w += 3.0 * push / max(1, near.sum()) * (1.0 if v >= 0 else -1.0)
    return v, w


@pytest.mark.parametrize("n", [*range(0, 40), 127, 128, 129, 255, 256, 257, 300, 541, 1000])
def test_array_sum_is_numpys_to_the_bit(n):
    rng = np.random.default_rng(n)
    for scale in (1.0, 1e-3, 1e6):
        a = rng.standard_normal(n) * scale + rng.uniform(-30, 30, n)
        assert array_sum(a, n) == a.sum()
        if n:
            assert array_sum(a, n) / n == a.mean()


def _fleet_frames(seconds: float):
    world = load_world("office_maze")
    sim = Simulation(world, world.default_robots(6, seed=3), seed=3)
    return sim, list(sim.run(seconds))


def test_lidar_scan_is_the_numpy_scan_to_the_bit():
    """On poses of a driving fleet, every robot's body in the others' beams."""
    sim, frames = _fleet_frames(4.0)
    config = LidarConfig()
    outlines, owners = sim.robot_outlines()
    checked = 0
    for k, f in enumerate(frames[::7]):
        pose = f.true_pose
        seed = 1000 + k
        lidar = Lidar(config, np.random.default_rng(seed))
        got = lidar.scan(f.stamp, pose, sim.grid, outlines, owners, k % 6).ranges
        want = _reference_scan_ranges(config, np.random.default_rng(seed), pose, sim.grid,
                                      outlines, owners, k % 6)
        assert got.dtype == np.float32
        assert np.array_equal(got.view(np.uint32), want.view(np.uint32))
        checked += 1
    assert checked > 20


def test_reaction_is_the_numpy_reaction_to_the_bit():
    """Real scans, and the same scans shrunk so that every branch (slowing, blocked and
    turning, side pushes) is taken."""
    c = FollowerConfig()
    _, frames = _fleet_frames(3.0)
    angles = frames[0].scan.angles
    cos, sin = np.cos(angles), np.sin(angles)
    rng = np.random.default_rng(5)
    branches = set()
    for f in frames:
        for shrink in (1.0, 0.3, 0.08, 0.03):
            ranges = np.where(f.scan.ranges < f.scan.range_max,
                              f.scan.ranges * np.float32(shrink), f.scan.ranges)
            v, w, err = rng.uniform(-0.2, 0.7), rng.uniform(-2, 2), rng.uniform(-1.2, 1.2)
            args = (ranges, f.scan.range_max, cos, sin, 0.254, 0.2485, 0.7, 2.0)
            want = _reference_react(c, *args, v, w, err)
            got = react(*args, c.slow_clearance, c.stop_clearance, c.side_clearance, v, w, err)
            assert got == want
            branches.add((got[0] != v, got[1] != w))
    assert len(branches) >= 3  # slowed and/or turned, and neither
