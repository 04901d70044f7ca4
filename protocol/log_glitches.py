"""Corrupt records a log reader skips: scans whose stamp goes back, and scans whose odometry
makes an excursion its neighbours do not share.

A recorded log can hold records no robot produced: a scan stamped before the one before it
(clocks or buffers gone wrong), or a short run of scans whose odometry jumps away and the
next scan's odometry comes back to where the scan before the run was (intel at 714.9 s of
its third part: two scans whose odometry, like the ODOM lines around them, jumps 0.7 m back
to where the robot was half a second earlier, one of them with ranges that fit neither
neighbour). A tracker fed such a scan predicts from the wrong pose; other readers drop the
same kind of record on their time checks (ROS's "time went backwards"). So the reader drops:

* ``stamp_back``: a scan stamped earlier than the last kept scan (equal stamps are kept:
  several logs here have a clock of low precision, or none, and stamp every scan alike);
* ``odometry_excursion``: a run of at most ``max_run`` scans each more than ``jump_m`` (or
  ``jump_rad``) away from the odometry of both the last kept scan before it and the first
  scan after it, while those two are closer to each other than ``return_share`` of that
  excursion, and going out and back in the time between those two scans takes more than
  ``max_speed_m_s`` (``max_turn_rad_s``): the run left the path and the path came back
  faster than the robot moves. Without a clock (the two stamps equal, as in subsampled logs
  whose scans are a metre apart) a run is kept: an excursion there can be real motion.

The rule and its counts on every log in ../shared/datasets/: docs/results.md (session 10).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

STAMP_BACK = "stamp_back"
ODOMETRY_EXCURSION = "odometry_excursion"
REASONS = (STAMP_BACK, ODOMETRY_EXCURSION)


@dataclass(frozen=True)
class GlitchRule:
    """What counts as a corrupt scan (see the module docstring)."""

    # [m] an excursion leaves both neighbours by more than this (0.25 m dropped 5 scans
    # more in intel and moved its figure; docs/results.md)
    jump_m: float = 0.5
    jump_rad: float = 0.5  # [rad] ... or turns away from both by more than this
    max_run: int = 3  # scans in one excursion at most
    return_share: float = 0.5  # the neighbours are closer than this share of the excursion
    max_speed_m_s: float = 2.0  # [m/s] out and back faster than this is no real motion
    max_turn_rad_s: float = 2.0  # [rad/s] the same for a turn


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _apart(a, b) -> tuple[float, float]:
    """(translation [m], |rotation| [rad]) between two odometry poses (x, y, theta)."""
    return math.hypot(a[0] - b[0], a[1] - b[1]), abs(_wrap(a[2] - b[2]))


def _excursion_run(stamps: list, odom: list, before: int, k: int, rule: GlitchRule) -> int:
    """Length of the excursion starting at scan k after the kept scan `before` (0: none)."""
    n = len(odom)
    m_first, r_first = _apart(odom[k], odom[before])
    if m_first <= rule.jump_m and r_first <= rule.jump_rad:
        return 0  # scan k did not leave: no run starting at k can be an excursion
    for run in range(1, rule.max_run + 1):
        after = k + run
        if after >= n:
            return 0
        dt = stamps[after] - stamps[before]
        if not dt > 0.0:
            return 0  # no clock: an excursion may be real motion
        m_back, r_back = _apart(odom[before], odom[after])
        m_out = r_out = math.inf
        for i in range(k, after):
            m1, r1 = _apart(odom[i], odom[before])
            m2, r2 = _apart(odom[i], odom[after])
            m_out, r_out = min(m_out, m1, m2), min(r_out, r1, r2)
        # out and back: at least twice the excursion travelled in dt
        if (m_out > rule.jump_m and m_back < rule.return_share * m_out
                and 2.0 * m_out > rule.max_speed_m_s * dt):
            return run
        if (r_out > rule.jump_rad and r_back < rule.return_share * r_out
                and 2.0 * r_out > rule.max_turn_rad_s * dt):
            return run
    return 0


def glitched_scans(stamps, odom, rule: GlitchRule = GlitchRule()) -> dict[str, list[int]]:
    """Indices of the scans to drop, per reason. stamps [n] [s]; odom [n, 3] (x [m], y [m],
    theta [rad]), the odometry pose of each scan. The first scan is always kept."""
    stamps = [float(s) for s in np.asarray(stamps, dtype=np.float64)]
    odom = [tuple(row) for row in np.asarray(odom, dtype=np.float64).reshape(-1, 3).tolist()]
    dropped: dict[str, list[int]] = {reason: [] for reason in REASONS}
    if not stamps:
        return dropped
    kept = 0
    k = 1
    while k < len(stamps):
        if stamps[k] < stamps[kept]:
            dropped[STAMP_BACK].append(k)
            k += 1
            continue
        run = _excursion_run(stamps, odom, kept, k, rule)
        if run:
            dropped[ODOMETRY_EXCURSION].extend(range(k, k + run))
            k += run
            continue
        kept = k
        k += 1
    return dropped


def skip_glitches(log, rule: GlitchRule = GlitchRule()):
    """The log (a protocol.carmen.CarmenLog or a subclass) without its glitched scans;
    ``skipped`` says per reason the dropped scans' indices in the file's scan order."""
    dropped = glitched_scans(log.scan_stamps, log.scan_odom, rule)
    gone = sorted(i for idx in dropped.values() for i in idx)
    if not gone:
        return replace(log, skipped=dropped)
    keep = np.ones(len(log.scans), dtype=bool)
    keep[gone] = False
    return replace(log, scans=[s for s, k in zip(log.scans, keep, strict=True) if k],
                   scan_odom=log.scan_odom[keep], scan_pose=log.scan_pose[keep],
                   skipped=dropped)


def skipped_summary(skipped: dict) -> str:
    """One line: how many scans were dropped for which reason ('' when none)."""
    parts = [f"{len(idx)} {reason.replace('_', ' ')}" for reason, idx in skipped.items() if idx]
    return ", ".join(parts)


def skipped_report(skipped: dict) -> dict:
    """report.json's ``log_skipped``: per reason the count and the dropped scans' indices."""
    return {"counts": {reason: len(idx) for reason, idx in skipped.items()},
            "scans": {reason: list(idx) for reason, idx in skipped.items()}}


def merge_skipped(parts: list[dict]) -> dict:
    """The skipped scans of several logs read one after the other (indices kept per log)."""
    merged: dict[str, list[int]] = {}
    for part in parts:
        for reason, idx in part.items():
            merged.setdefault(reason, []).extend(idx)
    return merged
