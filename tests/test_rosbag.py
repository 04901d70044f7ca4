"""ROS bags in: bags written with rosbags' writers from CARMEN logs read back into the same
records, and a bag's replay gives the same trajectory as the CARMEN log's."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mrmap.deploy.replay import ReplayOptions, run_replay
from mrmap.protocol.carmen import read_carmen
from mrmap.protocol.errors import FormatError
from mrmap.protocol.rosbag import RobotTopics, parse_robot_topics, read_bag
from mrmap.protocol.rosbag_write import write_bag
from mrmap.protocol.tum import read_tum

EXCERPT = Path(__file__).parent / "data" / "intel_excerpt.clf.gz"  # intel's first 400 scans
INTEL = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "intel" / \
    "intel.recon.clf.gz"
if not INTEL.exists():
    INTEL = Path("/work/shared/datasets/intel/intel.recon.clf.gz")
MOUNT = (0.12, -0.03, 0.04)


def _bag_path(tmp_path: Path, kind: str) -> Path:
    return tmp_path / ("log.bag" if kind == "ros1" else f"log_{kind}")


@pytest.mark.parametrize("kind", ["ros1", "sqlite3", "mcap"])
def test_bag_reads_back_the_carmen_records(tmp_path, kind):
    log = read_carmen(EXCERPT)
    path = write_bag(_bag_path(tmp_path, kind), log, kind, mount=MOUNT)
    bag = read_bag(path)
    assert len(bag.scans) == len(log.scans)
    # the laser's odometry pose: base odometry (+) the /tf_static mount
    np.testing.assert_allclose(bag.scan_odom, log.scan_odom, atol=1e-9)
    assert bag.topics["mount_from"] == "/tf_static"
    np.testing.assert_allclose(bag.mount, MOUNT, atol=1e-12)
    for a, b in zip(bag.scans, log.scans, strict=True):
        assert abs(a.stamp - b.stamp) < 1e-6
        assert (a.angle_min, a.angle_increment) == pytest.approx((b.angle_min,
                                                                  b.angle_increment))
        # ROS readings beyond range_max are no-hit beams in mrmap: range_max itself
        np.testing.assert_array_equal(a.ranges, np.minimum(b.ranges, b.range_max))


def test_odometry_from_tf_and_an_explicit_laser_offset(tmp_path):
    log = read_carmen(EXCERPT)
    path = write_bag(tmp_path / "tf_bag", log, "mcap", stop=50, mount=MOUNT,
                     odometry_on_tf=True)
    bag = read_bag(path)
    assert bag.topics["odometry"] == "/tf odom->base_link"
    np.testing.assert_allclose(bag.scan_odom, log.scan_odom[:50], atol=1e-9)
    zero = read_bag(path, laser_offset=(0.0, 0.0, 0.0))  # the base's own odometry
    assert np.abs(zero.scan_odom - log.scan_odom[:50]).max() > 0.05


def test_topics_are_named_or_refused_in_one_line(tmp_path):
    log = read_carmen(EXCERPT)
    path = write_bag(tmp_path / "two", log, "sqlite3", stop=20, scan_topic="/r0/scan",
                     odom_topic="/r0/odom")
    assert read_bag(path, RobotTopics("r0", "/r0/scan", "/r0/odom")).topics["scan"] == \
        "/r0/scan"
    with pytest.raises(FormatError, match="no topic '/r1/scan'"):
        read_bag(path, RobotTopics("r0", "/r1/scan"))
    assert parse_robot_topics("r1=/r1/scan,/r1/odom") == RobotTopics("r1", "/r1/scan",
                                                                     "/r1/odom")
    with pytest.raises(FormatError, match="ROBOT=SCAN_TOPIC"):
        parse_robot_topics("r1")


def test_cli_refuses_a_bag_without_scans_in_one_line(tmp_path):
    log = read_carmen(EXCERPT)
    path = write_bag(tmp_path / "b.bag", log, "ros1", stop=5, scan_topic="/front")
    proc = subprocess.run([sys.executable, "-m", "mrmap.deploy.cli", "replay", str(path),
                           "--scan-topic", "/nope", "--serial", "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"mrmap replay: {path}: no topic '/nope' (its scan topics: /front)"]


def _replay(log: Path, out: Path, max_scans: int) -> tuple[dict, np.ndarray]:
    report = run_replay(ReplayOptions(log=log, serial=True, max_scans=max_scans, out=out,
                                      progress=False))
    return report, read_tum(out / "robot_r0.tum")[1]


def _same_trajectory_as_carmen(tmp_path, carmen: Path, kind: str, scans: int):
    log = read_carmen(carmen)
    bag = write_bag(_bag_path(tmp_path, kind), log, kind, stop=scans, mount=MOUNT)
    carmen_report, carmen_poses = _replay(carmen, tmp_path / "carmen", scans)
    bag_report, bag_poses = _replay(bag, tmp_path / "bag", scans)
    assert bag_report["scans_replayed"] == carmen_report["scans_replayed"] == scans
    assert bag_report["bag"]["mount_from"] == "/tf_static"
    assert np.abs(bag_poses - carmen_poses).max() < 1e-6
    return carmen_report, bag_report


@pytest.mark.parametrize("kind", ["ros1", "mcap"])
def test_bag_replay_gives_the_carmen_trajectory(tmp_path, kind):
    _same_trajectory_as_carmen(tmp_path, EXCERPT, kind, 400)


@pytest.mark.slow
def test_intel_bag_replay_gives_the_carmen_trajectory(tmp_path):
    """3,000 intel scans as a bag and as CARMEN (the excerpt's tests above run by default)."""
    if not INTEL.exists():
        pytest.skip(f"needs the shared datasets ({INTEL} is not there)")
    _same_trajectory_as_carmen(tmp_path, INTEL, "sqlite3", 3000)


def _two_robot_bag(tmp_path: Path, kind: str = "mcap") -> Path:
    """intel's excerpt cut in two halves replayed as robots r0 and r1 driving at the same
    time (r1's stamps moved back onto r0's clock)."""
    from dataclasses import replace

    from mrmap.protocol.rosbag_write import BagRobot, write_robots_bag

    log = read_carmen(EXCERPT)
    shift = log.scans[200].stamp - log.scans[0].stamp
    later = replace(log, scans=[replace(s, stamp=s.stamp - shift) for s in log.scans])
    return write_robots_bag(tmp_path / "two_robots", [
        BagRobot(log, 0, 200, MOUNT, "/r0/scan", "/r0/odom", "r0/"),
        BagRobot(later, 200, 400, MOUNT, "/r1/scan", "/r1/odom", "r1/")], kind)


def test_two_robots_of_one_bag_replay_together(tmp_path):
    bag = _two_robot_bag(tmp_path)
    log = read_carmen(EXCERPT)
    proc = subprocess.run([sys.executable, "-m", "mrmap.deploy.cli", "replay", str(bag), "--serial",
                           "--quiet", "--robot", "r0=/r0/scan,/r0/odom",
                           "--robot", "r1=/r1/scan,/r1/odom", "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    import json

    report = json.loads((tmp_path / "o" / "report.json").read_text())
    assert report["segments"] == {"r0": [0, 200], "r1": [200, 400]}
    assert report["bag"]["r1"]["base_frame"] == "r1/base_link"
    for rid, k in (("r0", 0), ("r1", 200)):  # each starts at its own odometry pose
        stamps, poses = read_tum(tmp_path / "o" / f"robot_{rid}.tum")
        assert len(poses) == 200
        np.testing.assert_allclose(poses[0], log.scan_odom[k], atol=1e-6)
    # r1 drives on r0's clock: its stamps are r0's
    assert abs(read_tum(tmp_path / "o" / "robot_r1.tum")[0][0] - log.scans[0].stamp) < 1e-6


def test_two_robots_of_one_bag_as_agent_processes(tmp_path):
    bag = _two_robot_bag(tmp_path, "sqlite3")
    report = run_replay(ReplayOptions(log=bag, out=tmp_path / "d", progress=False, robots=(
        RobotTopics("r0", "/r0/scan", "/r0/odom"), RobotTopics("r1", "/r1/scan", "/r1/odom"))))
    assert report["mode"] == "distributed"
    assert {rid: r["captured"] for rid, r in report["robots"].items()} == \
        {"r0": 200, "r1": 200}
