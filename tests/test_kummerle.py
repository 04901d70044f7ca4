"""The Kümmerle et al. 2009 relative-pose metric on hand-computed cases and a real log."""

import math

import numpy as np
import pytest
from conftest import dataset_file

from mrmap.mapping.kummerle import kummerle_metric, poses_at


def _between(a, b):
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    dth = (b[2] - a[2] + math.pi) % (2 * math.pi) - math.pi
    return [c * dx + s * dy, -s * dx + c * dy, dth]


def _trajectory(n=60):
    t = np.arange(n) * 0.5
    poses = np.stack([2 * np.cos(0.1 * t), 3 * np.sin(0.1 * t), 0.1 * t + 1.0], axis=1)
    return t, poses


def _relations(t, poses, pairs):
    return np.array([[t[i], t[j], *_between(poses[i], poses[j])] for i, j in pairs])


def test_perfect_trajectory_gives_zero():
    t, poses = _trajectory()
    rel = _relations(t, poses, [(0, 1), (3, 40), (50, 2), (10, 11)])
    m = kummerle_metric(t, poses, rel)
    assert m["n"] == 4 and m["skipped"] == 0
    for key in ("trans_mean_m", "trans_max_m", "rot_mean_deg", "rot_max_deg",
                "trans_sq_mean_m2", "rot_sq_mean_deg2"):
        assert m[key] == pytest.approx(0.0, abs=1e-9), key


def test_known_rotation_offset_gives_that_rotation():
    t, poses = _trajectory()
    rel = _relations(t, poses, [(0, 1), (5, 9), (20, 30)])
    rel[:, 4] += math.radians(2.0)  # the reference claims 2 deg more turn
    m = kummerle_metric(t, poses, rel)
    assert m["rot_mean_deg"] == pytest.approx(2.0)
    assert m["rot_std_deg"] == pytest.approx(0.0, abs=1e-9)
    assert m["rot_sq_mean_deg2"] == pytest.approx(4.0)
    assert m["trans_mean_m"] == pytest.approx(0.0, abs=1e-9)


def test_translation_error_is_measured_in_frame_i():
    # pose i rotated 90 deg: the estimate moved 1 m along world +y = frame-i +x
    t = np.array([0.0, 1.0])
    poses = np.array([[0.0, 0.0, math.pi / 2], [0.0, 1.0, math.pi / 2]])
    rel = np.array([[0.0, 1.0, 1.0, 0.3, 0.0]])
    m = kummerle_metric(t, poses, rel)
    assert m["trans_mean_m"] == pytest.approx(0.3)
    assert m["trans_sq_mean_m2"] == pytest.approx(0.09)


def test_interpolation_and_skipping():
    t = np.array([0.0, 1.0, 2.0])
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.2], [2.0, 0.0, 0.4]])
    at, ok = poses_at(t, poses, [0.5, 1.0, -1.0, 3.0, 1.5])
    assert ok.tolist() == [True, True, False, False, True]
    assert at[0] == pytest.approx([0.5, 0.0, 0.1])
    assert at[4] == pytest.approx([1.5, 0.0, 0.3])
    rel = np.array([[0.0, 0.5, 0.5, 0.0, 0.1], [0.0, 5.0, 0.0, 0.0, 0.0]])
    m = kummerle_metric(t, poses, rel)
    assert m["n"] == 1 and m["skipped"] == 1


def test_interpolation_takes_the_short_arc():
    t = np.array([0.0, 1.0])
    poses = np.array([[0.0, 0.0, math.pi - 0.1], [0.0, 0.0, -math.pi + 0.1]])
    at, ok = poses_at(t, poses, [0.5])
    assert ok[0] and abs(abs(at[0, 2]) - math.pi) < 1e-9


def test_eight_column_relations_are_accepted():
    t, poses = _trajectory()
    rel5 = _relations(t, poses, [(0, 7), (9, 3)])
    rel5[:, 2] += 0.1
    rel8 = np.column_stack([rel5[:, :4], np.zeros((2, 3)), rel5[:, 4]])
    assert kummerle_metric(t, poses, rel8) == kummerle_metric(t, poses, rel5)
    assert kummerle_metric(t, poses, rel8)["trans_mean_m"] == pytest.approx(0.1)


def test_aces_odometry_alone_matches_the_datasets_readme():
    carmen = pytest.importorskip("mrmap.protocol.carmen")
    log = carmen.read_carmen(dataset_file("aces", "aces.recon.clf.gz"))
    rel = carmen.read_relations(dataset_file("aces", "aces.relations"))
    stamps = np.array([s.stamp for s in log.scans])
    m = kummerle_metric(stamps, np.asarray(log.scan_odom), rel)
    assert m["skipped"] == 0
    assert m["trans_mean_m"] == pytest.approx(0.549, abs=0.001)
    assert m["trans_std_m"] == pytest.approx(2.681, abs=0.002)
    assert m["trans_max_m"] == pytest.approx(18.99, abs=0.01)
    assert m["rot_mean_deg"] == pytest.approx(2.22, abs=0.01)
    assert m["rot_max_deg"] == pytest.approx(46.3, abs=0.1)
