"""The log reader drops corrupt scans (protocol/log_glitches.py): a stamp going back, an
odometry excursion that leaves the path and comes back faster than a robot moves; it keeps
real motion, and the real logs lose few scans or none."""

import json
import math

import numpy as np
from conftest import dataset_file
from hypothesis import given, settings
from hypothesis import strategies as st
from synthetic_world import raycast

from mrmap.deploy.replay import ReplayOptions, run_replay
from mrmap.protocol.log_files import read_log
from mrmap.protocol.log_glitches import (
    ODOMETRY_EXCURSION,
    STAMP_BACK,
    GlitchRule,
    glitched_scans,
)
from mrmap.protocol.tum import read_tum

SCANS = 60
PERIOD_S = 0.1  # [s] between scans
SPEED_M_S = 0.4
GLITCH = 30  # scans GLITCH and GLITCH + 1: odometry 0.7 m back (intel's record 12710-12711)
STAMP_BACK_AT = 45  # stamped before its predecessor


def _truth(k: int) -> tuple[float, float, float]:
    """The robot drives along y = 0.2 in ROOM_SEGMENTS at SPEED_M_S, heading +x."""
    return (-3.0 + SPEED_M_S * PERIOD_S * k, 0.2, 0.0)


def _flaser(ranges, odom, stamp) -> str:
    x, y, th = odom
    r = " ".join(f"{v:.3f}" for v in ranges)
    return (f"FLASER {len(ranges)} {r} {x:.6f} {y:.6f} {th:.6f} {x:.6f} {y:.6f} {th:.6f} "
            f"{stamp:.6f} synth {stamp:.6f}\n")


def _glitched_log(path):
    """A FLASER log of the drive above with intel's 714.9 s glitch copied in: scan GLITCH
    has ranges of a pose elsewhere and odometry 0.7 m back; GLITCH + 1 has the ranges of
    GLITCH - 1 and the same wrong odometry; STAMP_BACK_AT is stamped 0.25 s early."""
    lines = []
    for k in range(SCANS):
        pose, stamp = _truth(k), 100.0 + PERIOD_S * k
        seen = pose
        if k == GLITCH:
            seen = (1.0, 3.0, 1.5)
        elif k == GLITCH + 1:
            seen = _truth(GLITCH - 1)
        odom = pose
        if k in (GLITCH, GLITCH + 1):
            odom = (pose[0] - 0.7, pose[1], pose[2])
        if k == STAMP_BACK_AT:
            stamp -= 0.25
        scan = raycast(seen, n_beams=181, fov=math.pi, range_max=30.0)
        lines.append(_flaser(scan.ranges, odom, stamp))
    path.write_text("".join(lines))
    return path


def test_reader_drops_the_glitched_scans_and_counts_them(tmp_path, caplog):
    path = _glitched_log(tmp_path / "glitch.clf")
    raw = read_log(path, raw=True)
    with caplog.at_level("WARNING", logger="mrmap.log_files"):
        clean = read_log(path)
    assert len(raw.scans) == SCANS
    assert clean.skipped == {STAMP_BACK: [STAMP_BACK_AT],
                             ODOMETRY_EXCURSION: [GLITCH, GLITCH + 1]}
    assert len(clean.scans) == len(clean.scan_odom) == len(clean.scan_pose) == SCANS - 3
    assert np.all(np.diff(clean.scan_stamps) > 0)
    assert np.abs(np.diff(clean.scan_odom[:, 0])).max() < 3.5 * SPEED_M_S * PERIOD_S  # no jump
    warnings = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    assert len(warnings) == 1 and "1 stamp back, 2 odometry excursion" in warnings[0]


def test_replay_reports_the_skipped_scans_and_tracks_past_them(tmp_path):
    path = _glitched_log(tmp_path / "glitch.clf")
    out = tmp_path / "run"
    report = run_replay(ReplayOptions(log=path, serial=True, out=out, progress=False,
                                      loop_closure=False))
    assert report["log_skipped"]["counts"] == {STAMP_BACK: 1, ODOMETRY_EXCURSION: 2}
    assert report["scans_replayed"] == SCANS - 3
    assert json.loads((out / "report.json").read_text())["log_skipped"] == \
        report["log_skipped"]
    stamps, poses = read_tum(out / "robot_r0.tum")
    truth = np.array([_truth(round((s - 100.0) / PERIOD_S)) for s in stamps])
    assert np.hypot(*(poses[:, :2] - truth[:, :2]).T).max() < 0.1


def test_a_log_without_a_clock_keeps_its_excursions():
    """Subsampled logs stamp every scan alike (radish); a metre between scans can be real."""
    odom = np.array([(0, 0, 0), (1.0, 0, 0), (0.1, 0, 0), (0.2, 0, 0)], dtype=float)
    assert glitched_scans(np.zeros(4), odom) == {STAMP_BACK: [], ODOMETRY_EXCURSION: []}
    timed = glitched_scans(np.arange(4) * 0.1, odom)
    assert timed[ODOMETRY_EXCURSION] == [1]


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), speed=st.floats(0.0, 1.5),
       turn=st.floats(-1.5, 1.5), period=st.floats(0.02, 0.5))
def test_real_motion_is_never_dropped(seed, speed, turn, period):
    """A robot driving forward at up to 1.5 m/s and turning at up to 1.5 rad/s, stamps at
    random intervals, keeps every scan."""
    rng = np.random.default_rng(seed)
    dt = rng.uniform(0.2, 1.8, 200) * period
    stamps = 50.0 + np.cumsum(dt)
    v = np.clip(speed + rng.normal(0, 0.1, 200), 0.0, 1.5)
    w = np.clip(turn + rng.normal(0, 0.3, 200), -1.5, 1.5)
    theta = np.cumsum(w * dt)
    x, y = np.cumsum(v * dt * np.cos(theta)), np.cumsum(v * dt * np.sin(theta))
    odom = np.stack([x, y, theta], axis=1)
    assert glitched_scans(stamps, odom, GlitchRule()) == {STAMP_BACK: [],
                                                          ODOMETRY_EXCURSION: []}


def test_real_logs_lose_few_scans_and_intel_its_714_s_glitch():
    intel = read_log(dataset_file("intel", "intel.recon.clf.gz"))
    excursion = intel.skipped[ODOMETRY_EXCURSION]
    assert {12710, 12711} <= set(excursion) and len(excursion) <= 5
    assert intel.skipped[STAMP_BACK] == []
    aces = read_log(dataset_file("aces", "aces.recon.clf.gz"))
    assert aces.skipped == {STAMP_BACK: [], ODOMETRY_EXCURSION: []}



def test_an_agents_log_source_skips_them_too(tmp_path):
    """`mrmap agent --source log` reads through the same reader: its frames are the kept
    scans, so the replay's segment indices mean the same scans in every agent."""
    from mrmap.robot_agent.log_source import LogSource

    path = _glitched_log(tmp_path / "glitch.clf")
    kept = read_log(path)
    for no_return in (None, 40.0):
        src = LogSource(path, 0, None, usable_range=25.0, no_return=no_return)
        frames = []
        while (f := src.next_frame()) is not None:
            frames.append(f)
        assert [f.stamp for f in frames] == [s.stamp for s in kept.scans]
        assert max(abs(f.odom_pose[0] - _truth(round((f.stamp - 100.0) / PERIOD_S))[0])
                   for f in frames) < 1e-5
