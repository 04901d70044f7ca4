"""Robots with an unknown start: the global placement function and the serial pipeline that
keeps an unplaced robot in its own frame until several probes agree where it is."""

import math

import numpy as np
import pytest
from loop_world import drifted, loop_path, loop_scans
from synthetic_world import ROOM_SEGMENTS, raycast

from mrmap.mapping.config import GatingConfig, MappingConfig
from mrmap.mapping.global_placement import (
    PlacementConfig,
    place_robot,
    shared_map_grids,
)
from mrmap.mapping.grid import TileStore
from mrmap.mapping.joining import JoiningMapper
from mrmap.mapping.loop_pipeline import LoopClosingMapper
from mrmap.mapping.matching import MatcherKind
from mrmap.mapping.pipeline import PipelineError
from mrmap.mapping.scan_points import scan_endpoints
from mrmap.protocol import se2

CONFIG = MappingConfig(gating=GatingConfig(hector_min_distance=0.2, hector_min_angle=0.1))


@pytest.fixture(scope="module")
def loop():
    rng = np.random.default_rng(3)
    truth = loop_path()
    return truth, drifted(truth, 0.002, rng), loop_scans(truth, rng)


def _transform_error(found, truth) -> tuple[float, float]:
    d = se2.between(tuple(truth), tuple(found))
    return math.hypot(d[0], d[1]), math.degrees(abs(se2.wrap(d[2])))


def test_place_robot_finds_a_frame_turned_by_any_angle(loop):
    """Scans of the loop's second half, given in a frame turned by 2.4 rad and shifted, are
    placed on a map of the first 120 scans within 0.1 m / 2 degrees."""
    truth, _, scans = loop
    pts = np.concatenate([se2.transform_points(tuple(truth[k]), scan_endpoints(scans[k]))
                          for k in range(0, 120, 2)])
    grids = shared_map_grids(pts)
    own_from_shared = (-5.0, 7.0, 2.4)
    idx = range(50, 90)
    own = np.array([se2.compose(own_from_shared, tuple(truth[k])) for k in idx])
    placement = place_robot(grids, own, [scan_endpoints(scans[k]) for k in idx])
    assert placement.placed, placement.as_dict()
    assert placement.agreeing >= PlacementConfig().min_agree
    dxy, dth = _transform_error(placement.transform, se2.inverse(own_from_shared))
    assert dxy < 0.1 and dth < 2.0


def test_place_robot_refuses_without_enough_scans_or_map(loop):
    truth, _, scans = loop
    own = np.array([tuple(p) for p in truth[:5]])
    pts = [scan_endpoints(s) for s in scans[:5]]
    assert place_robot(None, own, pts).why == "too_few_scans"
    n = PlacementConfig().min_scans()
    own = np.array([tuple(p) for p in truth[:n]])
    assert place_robot(None, own, [scan_endpoints(s) for s in scans[:n]]).why == "empty_map"


def test_a_straight_corridor_is_not_placed():
    """A probe in a long featureless corridor matches all along it: every probe is refused
    as ambiguous (or the probes disagree), so the robot is not placed."""
    corridor = np.array([(-30.0, -1.0, 30.0, -1.0), (-30.0, 1.0, 30.0, 1.0)])
    rng = np.random.default_rng(0)
    truth = [(x, 0.0, 0.0) for x in np.arange(-20.0, 20.0, 0.5)]
    scans = [raycast(p, corridor, n_beams=360, fov=math.radians(359.0), range_max=12.0,
                     noise=0.01, rng=rng) for p in truth]
    pts = np.concatenate([se2.transform_points(p, scan_endpoints(s))
                          for p, s in zip(truth, scans, strict=True)])
    grids = shared_map_grids(pts)
    idx = range(30, 65)
    own = np.array([se2.compose((1.0, 2.0, 0.7), truth[k]) for k in idx])
    placement = place_robot(grids, own, [scan_endpoints(scans[k]) for k in idx])
    assert not placement.placed
    assert placement.why in ("no_good_match", "inconsistent")


def _run(robots: dict, unknown=(), mapper_class=JoiningMapper, attempt_every: int = 10):
    """robots: id -> (start pose or None, [(scan, odom), ...]); scans handed in turn by turn
    (a robot whose list is shorter stops early). Returns the mapper."""
    known = {rid: start for rid, (start, _) in robots.items() if rid not in unknown}
    if mapper_class is JoiningMapper:
        mapper = JoiningMapper(TileStore(), known, list(unknown), MatcherKind.HECTOR, True,
                               CONFIG, attempt_every=attempt_every)
    else:
        mapper = mapper_class(TileStore(), known, MatcherKind.HECTOR, True, CONFIG)
    longest = max(len(frames) for _, frames in robots.values())
    for k in range(longest):
        for rid, (_, frames) in robots.items():
            if k < len(frames):
                scan, odom = frames[k]
                mapper.process(rid, scan, odom)
    return mapper


def test_an_unknown_start_robot_joins_within_a_tenth_of_a_metre(loop):
    """r0 starts known and drives the loop; r1 starts 40 steps behind it, 20 poses along
    the corridor, its start unknown: it is placed within 0.1 m / 2 degrees, its kept scans
    go into the shared map and it ends on the truth."""
    truth, odometry, scans = loop
    r0 = list(zip(scans, map(tuple, odometry), strict=True))
    start = 20
    wait = 40  # r1's first scan comes after r0's 40th: r0 has mapped where r1 starts
    r1 = [(scans[k], tuple(odometry[k])) for k in range(start, len(truth))]
    mapper = JoiningMapper(TileStore(), {"r0": tuple(truth[0])}, ["r1"], MatcherKind.HECTOR,
                           True, CONFIG)
    for k in range(len(r0)):
        mapper.process("r0", *r0[k])
        j = k - wait
        if 0 <= j < len(r1):
            mapper.process("r1", *r1[j])
    info = mapper.joining()
    assert info["r0"] == {"start": "known", "joined": True, "joined_after_s": 0.0}
    assert info["r1"]["joined"], info["r1"]
    assert info["r1"]["joined_after_s"] > 0.0
    # own frame: r1's first pose is (0, 0, 0), so shared <- own is its true start
    dxy, dth = _transform_error(mapper.joins["r1"].transform, truth[start])
    assert dxy < 0.1 and dth < 2.0
    _, est = mapper.trajectory("r1")
    err = np.hypot(*(est[:, :2] - truth[start:start + len(est), :2]).T)
    assert err.max() < 0.15
    assert mapper.counters["r1"].registered > 0


def _room_frames(rng):
    """A robot driving back and forth twice inside the synthetic room (never in the loop
    world), with its odometry."""
    xs = np.arange(-0.5, 5.5, 0.1)
    path = [(x, 0.5, 0.0) for x in xs] + [(x, 0.5, math.pi) for x in xs[::-1]]
    path = path * 2
    scans = [raycast(p, ROOM_SEGMENTS, n_beams=360, fov=math.radians(359.0), range_max=12.0,
                     noise=0.01, rng=rng, stamp=0.1 * k) for k, p in enumerate(path)]
    return list(zip(scans, path, strict=True))


def test_a_robot_that_never_overlaps_stays_unjoined_and_leaves_the_shared_map_alone(loop):
    """A robot mapping a room that is not in the shared map is searched for, never placed,
    and the shared map is cell for cell the map r0 alone makes."""
    truth, odometry, scans = loop
    r0 = list(zip(scans[:120], map(tuple, odometry[:120]), strict=True))
    room = _room_frames(np.random.default_rng(1))
    alone = _run({"r0": (tuple(truth[0]), r0)}, mapper_class=LoopClosingMapper)
    both = _run({"r0": (tuple(truth[0]), r0), "room": (None, room)}, unknown=("room",),
                attempt_every=25)
    info = both.joining()["room"]
    assert info["joined"] is False and info["joined_after_s"] is None
    assert info["attempts"] >= 2
    assert both.counters["room"].registered == 0
    assert alone.store.all_tiles() == both.store.all_tiles()
    for lv in range(alone.store.geometry.levels):
        a, oa = alone.store.dense(lv)
        b, ob = both.store.dense(lv)
        assert oa == ob
        np.testing.assert_array_equal(a, b)
    stamps, poses = both.trajectory("room")
    assert len(stamps) == len(room) == len(poses)


def test_a_robot_cannot_be_both_known_and_unknown():
    with pytest.raises(PipelineError):
        JoiningMapper(TileStore(), {"r0": (0, 0, 0)}, ["r0"], MatcherKind.HECTOR)
    with pytest.raises(PipelineError):
        JoiningMapper(TileStore(), {}, ["r1"], MatcherKind.HECTOR)


def _one_line_error(capsys, command: str) -> str:
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"mrmap {command}: "), err
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize("argv, says", [
    (["demo", "--unknown-start", "r0,r1,r2"], "known start"),  # distributed: the same check
    (["demo", "--serial", "--unknown-start", "r0,r1,r2"], "known start"),
    (["demo", "--serial", "--robots", "2", "--unknown-start", "r2"], "no robot r2"),
    (["replay", "{excerpt}", "--unknown-start"], "--split"),  # distributed: the same check
    (["replay", "{excerpt}", "--serial", "--unknown-start"], "--split"),
])
def test_unknown_start_misuse_is_one_line(tmp_path, capsys, argv, says):
    from pathlib import Path

    from mrmap.deploy.cli import main

    excerpt = Path(__file__).parent / "data" / "intel_excerpt.clf.gz"
    argv = [a.format(excerpt=excerpt) for a in argv] + ["--out", str(tmp_path / "o")]
    assert main(argv) != 0
    assert says in _one_line_error(capsys, argv[0])
    assert not (tmp_path / "o" / "report.json").exists()


def test_unknown_start_list_is_checked_at_parse_time(capsys):
    from mrmap.deploy.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["demo", "--serial", "--unknown-start", "r1,,r 2"])
    assert exc.value.code != 0
    _one_line_error(capsys, "demo")


def test_replay_split_unknown_start_reports_every_robot(tmp_path, capsys):
    """`mrmap replay EXCERPT --serial --split 2 --unknown-start`: report.json says per robot
    joined / joined_after_s; a robot that joined has registrations in the shared map, one
    that did not has none."""
    import json
    from pathlib import Path

    from mrmap.deploy.cli import main

    excerpt = Path(__file__).parent / "data" / "intel_excerpt.clf.gz"
    rc = main(["replay", str(excerpt), "--serial", "--split", "2", "--unknown-start", "-q",
               "--out", str(tmp_path)])
    assert rc == 0
    report = json.loads((tmp_path / "report.json").read_text())
    joining = report["joining"]
    assert joining["r0"] == {"start": "known", "joined": True, "joined_after_s": 0.0}
    r1 = joining["r1"]
    assert r1["start"] == "unknown" and isinstance(r1["joined"], bool)
    assert (r1["joined_after_s"] is None) == (not r1["joined"])
    assert (report["robots"]["r1"]["registered"] > 0) == r1["joined"]
    assert "r1: unknown start" in capsys.readouterr().out


def test_unplaced_robots_found_in_each_others_maps_join_together(loop):
    """r0 maps only the loop's first 8 m; r1 starts unknown on the far side; r2, unknown
    too, drives where r1 has been but never where r0 was: r2 is found in r1's map, and both
    join once r1 reaches r0's part, on their true trajectories."""
    truth, odometry, scans = loop
    r0 = [(scans[k], tuple(odometry[k])) for k in range(0, 32)]
    r1 = [(scans[k], tuple(odometry[k])) for k in range(100, len(truth))]
    r2 = [(scans[k], tuple(odometry[k])) for k in range(118, 175)]
    mapper = JoiningMapper(TileStore(), {"r0": tuple(truth[0])}, ["r1", "r2"],
                           MatcherKind.HECTOR, True, CONFIG)
    r2_from = 70  # r2's first scan after r1's 70th: r1 has mapped the top corridor
    for k in range(len(r1)):
        if k < len(r0):
            mapper.process("r0", *r0[k])
        mapper.process("r1", *r1[k])
        if 0 <= k - r2_from < len(r2):
            mapper.process("r2", *r2[k - r2_from])
    info = mapper.joining()
    assert mapper.merges and mapper.merges[0]["group"] == "r2"
    assert info["r1"]["joined"] and info["r2"]["joined"], (info["r1"], info["r2"])
    assert info["r2"]["found_in_map_of"] == "r1"
    # placed where they are: each optimized trajectory follows the truth (a wrong
    # placement is metres off; the own-frame drift of r1's 30 m before it joined remains)
    for rid, start in (("r1", 100), ("r2", 118)):
        _, est = mapper.trajectory(rid)
        err = np.hypot(*(est[:, :2] - truth[start:start + len(est), :2]).T)
        assert err.max() < 0.2 and err[-1] < 0.1, (rid, err.max(), err[-1])


def _half_turn(boxes, cx: float = 10.0, cy: float = 6.0):
    return [(2 * cx - x0, 2 * cy - y0, 2 * cx - x1, 2 * cy - y1) for x0, y0, x1, y1 in boxes]


def test_a_layout_symmetric_under_a_half_turn_is_not_placed():
    """The corridor ring with its pillars repeated under a half turn about its centre, and
    two small notches that only one side has: the probes match the true place best, but
    the half-turned transform nearly as well (and every probe verifies it), so the robot
    stays unplaced (a wrong placement would corrupt the shared map); without the rotation
    check the same search places it (the true transform, this time)."""
    from dataclasses import replace

    from loop_world import _box

    pillars = (_box(6.0, 0.0, 6.4, 0.5) + _box(19.4, 4.2, 20.0, 5.1)
               + _box(9.0, 11.2, 9.3, 12.0) + _box(2.5, 4.6, 3.0, 5.6))
    segments = np.array(_box(0.0, 0.0, 20.0, 12.0) + _box(3.0, 3.0, 17.0, 9.0) + pillars
                        + _half_turn(pillars) + _box(12.0, 0.0, 13.0, 0.6)
                        + _box(8.0, 2.4, 8.5, 3.0))
    rng = np.random.default_rng(3)
    truth = loop_path()
    scans = [raycast(tuple(p), segments, n_beams=360, fov=math.radians(359.0),
                     range_max=12.0, noise=0.01, rng=rng) for p in truth]
    grids = shared_map_grids(np.concatenate(
        [se2.transform_points(tuple(truth[k]), scan_endpoints(scans[k]))
         for k in range(0, len(truth), 2)]))
    own_from_shared = (-5.0, 7.0, 2.4)
    idx = range(0, 40)
    own = np.array([se2.compose(own_from_shared, tuple(truth[k])) for k in idx])
    points = [scan_endpoints(scans[k]) for k in idx]
    placement = place_robot(grids, own, points)
    assert not placement.placed and placement.why == "ambiguous_rotation", placement.as_dict()
    unchecked = place_robot(grids, own, points, replace(PlacementConfig(), rotated_fit_ratio=1.01))
    assert unchecked.placed, unchecked.as_dict()
    dxy, dth = _transform_error(unchecked.transform, se2.inverse(own_from_shared))
    assert dxy < 0.1 and dth < 2.0
