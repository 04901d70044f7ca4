"""The simulation loop: determinism, physics against walls, noise streams, drivers, clock."""

import dataclasses
import math

import numpy as np
import pytest

from mrmap.sim2d.clock import Pacing, SimClock
from mrmap.sim2d.config import OdometryNoiseConfig, SimConfig
from mrmap.sim2d.errors import SimError
from mrmap.sim2d.simulation import Simulation
from mrmap.sim2d.world import RobotSpec, load_world

NO_ROUTE = np.zeros((0, 2))


def _record(sim, seconds):
    out = {}
    for f in sim.run(seconds):
        out.setdefault(f.robot_id, []).append(f)
    return out


def test_same_seed_gives_identical_scans_and_odometry():
    world = load_world("box")
    specs = world.default_robots(2, seed=0)
    a = _record(Simulation(world, specs, seed=7), 3.0)
    b = _record(Simulation(world, specs, seed=7), 3.0)
    c = _record(Simulation(world, specs, seed=8), 3.0)
    for rid in a:
        assert len(a[rid]) == len(b[rid]) == 120  # 40 Hz
        for fa, fb in zip(a[rid], b[rid], strict=True):
            assert fa.stamp == fb.stamp
            assert np.array_equal(fa.scan.ranges, fb.scan.ranges)
            assert fa.odom_pose == fb.odom_pose and fa.true_pose == fb.true_pose
    assert not np.array_equal(a["r0"][-1].scan.ranges, c["r0"][-1].scan.ranges)


def test_noise_of_robot_k_does_not_depend_on_the_other_robots():
    world = load_world("office_maze")
    specs = world.default_robots(3, seed=0)
    alone = _record(Simulation(world, [specs[0]], seed=3), 2.0)["r0"]
    # r2 is far away behind walls: r0's physics is the same, so its noise must be too
    fleet = _record(Simulation(world, [specs[0], specs[2]], seed=3), 2.0)["r0"]
    for fa, fb in zip(alone, fleet, strict=True):
        assert np.array_equal(fa.scan.ranges, fb.scan.ranges)
        assert fa.odom_pose == fb.odom_pose


def test_zero_noise_odometry_in_the_simulation_equals_truth():
    world = load_world("box")
    zero = OdometryNoiseConfig(alpha1=0.0, alpha2=0.0, alpha3=0.0, alpha4=0.0)
    sim = Simulation(world, world.default_robots(1, 0), seed=1,
                     config=SimConfig(odometry=zero))
    frames = _record(sim, 8.0)["r0"]
    moved = math.hypot(frames[-1].true_pose[0] - frames[0].true_pose[0],
                       frames[-1].true_pose[1] - frames[0].true_pose[1])
    assert moved > 1.0
    for f in frames:
        assert f.odom_pose == pytest.approx(f.true_pose, abs=1e-9)


def test_odometry_drifts_with_the_default_noise():
    world = load_world("box")
    sim = Simulation(world, world.default_robots(1, 0), seed=1)
    f = _record(sim, 8.0)["r0"][-1]
    err = math.hypot(f.odom_pose[0] - f.true_pose[0], f.odom_pose[1] - f.true_pose[1])
    assert 1e-3 < err < 1.0  # variance reading: ~1-3 m per minute in office_maze


def test_a_robot_driven_into_a_wall_stops_at_it():
    world = load_world("box")  # inner face of the east wall at x = 5.9
    sim = Simulation(world, [RobotSpec("r0", (3.0, 2.0, 0.0), NO_ROUTE)], seed=0)
    sim.set_velocity("r0", 0.7, 0.0)
    xs = []
    for _ in range(int(8.0 / sim.dt)):
        sim.step()
        xs.append(sim.true_pose("r0")[0])
    half = 0.254  # half of the 0.508 m body length
    assert max(xs) < 5.9 - half + 0.01  # never through the wall (pymunk allows mm overlap)
    assert xs[-1] > 5.9 - half - 0.01  # pressed against it
    assert abs(xs[-1] - xs[-240]) < 1e-3  # and not moving any more (2 s)
    assert abs(sim.true_pose("r0")[1] - 2.0) < 0.05


def test_velocity_command_is_limited():
    world = load_world("box")
    sim = Simulation(world, [RobotSpec("r0", (1.0, 2.0, 0.0), NO_ROUTE)], seed=0)
    sim.set_velocity("r0", 5.0, 9.0)
    poses = [sim.true_pose("r0")]
    for _ in range(int(2.0 / sim.dt)):
        sim.step()
        poses.append(sim.true_pose("r0"))
    p = np.array(poses)
    speed = np.hypot(*np.diff(p[:, :2], axis=0).T) / sim.dt
    turn = np.abs(np.angle(np.exp(1j * np.diff(p[:, 2])))) / sim.dt
    assert speed.max() < 0.7 * 1.02 and turn.max() < 2.0 * 1.02
    assert speed[:5].max() < 0.1  # acceleration limited: it does not jump to speed


def test_route_follower_makes_progress_without_touching_walls():
    world = load_world("office_maze")
    sim = Simulation(world, world.default_robots(3, 0), seed=0)
    from scipy.ndimage import distance_transform_edt

    occupied, origin = world.truth_raster(0.05)
    clearance = distance_transform_edt(~occupied) * 0.05  # to the nearest wall cell centre
    start = {r: sim.true_pose(r) for r in sim.robot_ids}
    poses = {r: [] for r in sim.robot_ids}
    for f in sim.run(20.0):
        poses[f.robot_id].append(f.true_pose[:2])
    for r in sim.robot_ids:
        p = np.array(poses[r])
        cells = np.floor((p - origin) / 0.05).astype(int)
        # the body (half width 0.25) never reached a wall cell centre
        assert clearance[cells[:, 1], cells[:, 0]].min() > 0.25
        assert sim.driver(r).waypoint_index >= 2
        assert math.dist(start[r][:2], poses[r][-1]) > 4.0


def test_frames_come_at_the_lidar_rate_with_matching_stamps():
    world = load_world("box")
    sim = Simulation(world, world.default_robots(1, 0), seed=0)
    stamps = [f.stamp for f in sim.run(1.0)]
    assert stamps == pytest.approx([k / 40.0 for k in range(1, 41)])
    assert sim.time == pytest.approx(1.0)
    assert sim.robot_ids == ["r0"]


def test_bad_configuration_and_ids_are_refused():
    world = load_world("box")
    spec = world.default_robots(1, 0)[0]
    with pytest.raises(SimError, match="whole multiple"):
        Simulation(world, [spec], 0, dataclasses.replace(SimConfig(), physics_rate_hz=100.0))
    with pytest.raises(SimError, match="unique"):
        Simulation(world, [spec, spec], 0)
    with pytest.raises(SimError, match="no robot"):
        Simulation(world, [spec], 0).set_velocity("r9", 0.1, 0.0)


class FakeTime:
    def __init__(self):
        self.now = 100.0
        self.slept = []

    def wall(self):
        return self.now

    def sleep(self, s):
        self.slept.append(s)
        self.now += s


def test_realtime_clock_paces_and_fast_clock_does_not():
    t = FakeTime()
    clock = SimClock(Pacing.REALTIME, speed=2.0, wall=t.wall, sleep=t.sleep)
    clock.wait(0.0)
    clock.wait(1.0)  # 1 sim second at 2x: 0.5 wall seconds
    assert t.slept == pytest.approx([0.5])
    t.now += 3.0  # fell behind
    clock.wait(2.0)
    assert len(t.slept) == 1 and clock.lag == pytest.approx(5.0)
    fast = FakeTime()
    clock = SimClock(Pacing.FAST, wall=fast.wall, sleep=fast.sleep)
    for s in range(10):
        clock.wait(float(s))
    assert fast.slept == []


def test_fast_turns_slip_sideways_and_slow_ones_barely():
    world = load_world("office_maze")  # open hall around (30, 22)

    def max_sideslip(v, w):
        sim = Simulation(world, [RobotSpec("r0", (30.0, 22.0, 0.0), NO_ROUTE)], seed=0)
        sim.set_velocity("r0", v, w)
        lateral = []
        for _ in range(240):
            sim.step()
            lateral.append(abs(sim.robots[0].velocity()[1]))
        return max(lateral)

    fast, slow = max_sideslip(0.7, 2.0), max_sideslip(0.2, 0.5)
    assert fast > 0.03 and slow < 0.01 and fast > 5 * slow
