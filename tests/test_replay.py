"""`mrmap replay`: real CARMEN logs through the serial pipeline, the CLI's files and errors,
the split into robots, and the agent's log source."""

import gzip
import json
import math

import numpy as np
import pytest
from conftest import DATASETS

from mrmap.deploy.cli import main as cli_main
from mrmap.deploy.replay import (
    ReplayError,
    ReplayOptions,
    interleaved_order,
    load_span,
    run_replay,
    segment_of,
    split_segments,
)
from mrmap.protocol.tum import read_tum

CSAIL_LOG = DATASETS / "mit-csail" / "mit-csail.clf.gz"
CSAIL_RELATIONS = DATASETS / "mit-csail" / "mit-csail.relations"

needs_csail = pytest.mark.skipif(not (CSAIL_LOG.exists() and CSAIL_RELATIONS.exists()),
                                 reason=f"dataset {CSAIL_LOG} not present")

KUMMERLE_KEYS = ("trans_mean_m", "trans_std_m", "trans_max_m", "rot_mean_deg", "rot_std_deg",
                 "rot_max_deg", "trans_sq_mean_m2", "trans_sq_std_m2", "rot_sq_mean_deg2",
                 "rot_sq_std_deg2", "n")


# Spans of mit-csail chosen where the log's odometry is measurably off on the relations
# inside them (measured: scans 0-299, odometry 0.053 m / 4.30 deg over 154 relations, its
# rotation is stale while the robot turns; scans 600-999, odometry 0.319 m / 2.45 deg, max
# 8.1 m, over 227 relations; the matcher scores ~0.03 m / 0.3-0.5 deg on both).
@needs_csail
@pytest.mark.parametrize("first, count, beat_translation", [(0, 300, False), (600, 400, True)])
def test_serial_replay_beats_odometry_alone(tmp_path, first, count, beat_translation):
    opts = ReplayOptions(log=CSAIL_LOG, relations=CSAIL_RELATIONS, serial=True,
                         first_scan=first, max_scans=count, out=tmp_path, progress=False)
    report = run_replay(opts)
    k, odo = report["kummerle"], report["kummerle_odometry"]
    assert k["n"] == odo["n"] >= 100 and k["skipped"] == 0
    assert k["rot_mean_deg"] < 0.5 * odo["rot_mean_deg"]
    assert k["rot_max_deg"] < odo["rot_max_deg"]
    assert k["trans_mean_m"] < odo["trans_mean_m"]
    if beat_translation:
        assert k["trans_mean_m"] < 0.5 * odo["trans_mean_m"]
        assert k["trans_max_m"] < 0.5 * odo["trans_max_m"]
    assert report["scans_replayed"] == count
    assert report["robots"]["r0"]["captured"] == count


@needs_csail
def test_cli_serial_max_scans_writes_every_file(tmp_path, capsys):
    out = tmp_path / "run"
    code = cli_main(["replay", str(CSAIL_LOG), "--serial", "--max-scans", "200",
                     "--relations", str(CSAIL_RELATIONS), "--out", str(out)])
    assert code == 0
    captured = capsys.readouterr()
    assert "200/200 scans" in captured.err  # the progress bar
    assert "trans" in captured.out
    for name in ("map.pgm", "map.yaml", "map.png", "robot_r0.tum", "trajectory.tum",
                 "report.json"):
        assert (out / name).stat().st_size > 0, name
    stamps, poses = read_tum(out / "trajectory.tum")
    assert len(stamps) == 200 and np.all(np.diff(stamps) > 0)
    report = json.loads((out / "report.json").read_text())
    assert report["scans_per_s"] > 0
    assert set(KUMMERLE_KEYS) <= set(report["kummerle"])
    # the real sensor's geometry, not the simulator's: 361 beams over 180 deg, 30 m cutoff
    sensor = report["sensor"]
    assert sensor["beams"] == 361
    assert sensor["angle_increment_rad"] == pytest.approx(math.pi / 360)
    assert sensor["angle_min_rad"] == pytest.approx(-math.pi / 2)
    assert sensor["range_max_m"] == pytest.approx(30.0)
    assert "P5" in (out / "map.pgm").read_bytes()[:2].decode()
    assert "resolution: 0.05" in (out / "map.yaml").read_text()


def _small_log(tmp_path, lines: int = 40) -> list[str]:
    with gzip.open(CSAIL_LOG, "rt", encoding="latin-1") as f:
        head = []
        for line in f:
            if line.startswith("FLASER"):
                head.append(line)
            if len(head) == lines:
                break
    return head


@needs_csail
def test_cli_malformed_line_names_the_line(tmp_path, capsys):
    lines = _small_log(tmp_path)
    fields = lines[24].split()
    fields[7] = "1.2.3"  # a range that is not a number, on line 25
    lines[24] = " ".join(fields) + "\n"
    log = tmp_path / "bad.clf"
    log.write_text("".join(lines))
    code = cli_main(["replay", str(log), "--serial", "--out", str(tmp_path / "out"),
                     "--quiet"])
    err = capsys.readouterr().err
    assert code == 2
    assert f"{log}:25:" in err and "1.2.3" in err


@needs_csail
def test_cli_truncated_line_names_the_line(tmp_path, capsys):
    lines = _small_log(tmp_path)
    lines[9] = " ".join(lines[9].split()[:100]) + "\n"  # cut short: wrong field count
    log = tmp_path / "short.clf"
    log.write_text("".join(lines))
    code = cli_main(["replay", str(log), "--serial", "--out", str(tmp_path / "out"),
                     "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and f"{log}:10:" in err and "fields" in err


def test_cli_missing_log_is_a_clear_error(tmp_path, capsys):
    code = cli_main(["replay", str(tmp_path / "nope.clf"), "--serial", "--quiet",
                     "--out", str(tmp_path / "out")])
    assert code == 2 and "nope.clf" in capsys.readouterr().err


@needs_csail
def test_split_serial_starts_robots_at_single_run_poses(tmp_path):
    out = tmp_path / "split"
    opts = ReplayOptions(log=CSAIL_LOG, relations=CSAIL_RELATIONS, serial=True, split=2,
                         max_scans=240, out=out, progress=False)
    report = run_replay(opts)
    assert report["segments"] == {"r0": [0, 120], "r1": [120, 240]}
    single_stamps, single_poses = read_tum(out / "single" / "robot_r0.tum")
    assert len(single_stamps) == 240
    assert report["initial_poses"]["r1"] == pytest.approx(list(single_poses[120]))
    assert report["initial_poses"]["r0"] == pytest.approx(list(single_poses[0]))
    for rid, (a, b) in report["segments"].items():
        stamps, _ = read_tum(out / f"robot_{rid}.tum")
        assert np.array_equal(stamps, single_stamps[a:b])
    intra, inter = report["kummerle_intra"], report["kummerle_inter"]
    assert intra["n"] + inter["n"] == report["kummerle"]["n"] and inter["n"] > 0
    # the same start poses read back from the TUM file give the same run
    again = run_replay(ReplayOptions(
        log=CSAIL_LOG, relations=CSAIL_RELATIONS, serial=True, split=2, max_scans=240,
        out=tmp_path / "again", initial_poses_from=out / "single" / "robot_r0.tum",
        progress=False))
    assert again["initial_poses"] == report["initial_poses"]
    assert again["kummerle"]["trans_mean_m"] == pytest.approx(report["kummerle"]["trans_mean_m"])


def test_split_segments_are_contiguous_and_disjoint():
    segs = split_segments(10, 110, 3)
    assert segs == ((10, 43), (43, 76), (76, 110))
    with pytest.raises(ReplayError):
        split_segments(0, 5, 3)


def test_segment_of_uses_segment_start_stamps():
    starts = np.array([0.0, 10.0, 20.0])
    assert segment_of([0.0, 9.99, 10.0, 25.0], starts).tolist() == [0, 0, 1, 2]


@needs_csail
def test_interleaved_order_runs_robots_together(tmp_path):
    span = load_span(ReplayOptions(log=CSAIL_LOG, split=2, max_scans=20, out=tmp_path))
    order = interleaved_order(span)
    assert sorted(k for _, k in order) == list(range(20))
    assert order[:2] == [("r0", 0), ("r1", 10)]  # both start at their segment's first scan
    # each robot's own scans stay in log order
    for rid in ("r0", "r1"):
        ks = [k for r, k in order if r == rid]
        assert ks == sorted(ks)


@needs_csail
def test_log_source_keeps_the_sensor_geometry():
    from mrmap.protocol.carmen import read_carmen
    from mrmap.robot_agent.log_source import LogSource

    src = LogSource(CSAIL_LOG, 5, 15, usable_range=25.0)
    log = read_carmen(CSAIL_LOG, max_range=25.0)
    assert len(src) == 10 and src.start_pose == pytest.approx(tuple(log.scan_odom[5]))
    frames = []
    while (f := src.next_frame()) is not None:
        frames.append(f)
    assert src.finished and len(frames) == 10
    for k, f in enumerate(frames, 5):
        assert f.stamp == log.scans[k].stamp
        assert f.odom_pose == pytest.approx(tuple(log.scan_odom[k]))
        assert len(f.scan.ranges) == 361 and f.scan.range_max == pytest.approx(25.0)
        assert f.scan.angle_increment == pytest.approx(math.pi / 360)
        assert f.true_pose is None
