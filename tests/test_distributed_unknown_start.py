"""`mrmap demo --unknown-start r1` distributed, end to end (a center and 2 agent processes
over Zenoh on loopback, --fast): r1's roster entry has no initial pose, its agent maps in its
own frame, the center places it in the shared map and tells it; report.json says it joined,
within 0.1 m / 2 degrees of the truth, and its whole trajectory is in the shared frame."""

import json
from pathlib import Path

import pytest

from mrmap.deploy.demo_options import DemoOptions
from mrmap.deploy.distributed import run_distributed_demo

pytestmark = pytest.mark.integration  # real processes / Zenoh sessions (pyproject markers)

WORLD = Path(__file__).parent / "data" / "join_room.world"


def test_a_distributed_demo_with_an_unknown_start_robot_joins(tmp_path):
    out = tmp_path / "demo"
    opts = DemoOptions(world=str(WORLD), robots=2, duration=30.0, seed=0, fast=True,
                       progress=False, unknown_start=("r1",), out=out)
    report = run_distributed_demo(opts)
    assert "initial_pose" not in (out / "center.toml").read_text().split('id = "r1"')[1]
    r1 = report["joining"]["r1"]
    assert report["joining"]["r0"] == {"start": "known", "joined": True,
                                       "joined_after_s": 0.0}
    assert r1["start"] == "unknown" and r1["joined"] is True, r1
    assert 0 < r1["joined_after_s"] < 30.0
    assert r1["placement_error_m"] < 0.1 and r1["placement_error_deg"] < 2.0, r1
    # its agent was told: frame 1 from the placement on; its trajectory in the shared frame
    agent = json.loads((out / "agents" / "agent_r1.json").read_text())
    assert agent["corrections"] and agent["corrections"][0][1] == 1
    assert report["robots"]["r1"]["ate_rmse_m"] < 0.1
    # exactly once, kept registrations too
    for rid, r in report["robots"].items():
        assert r["registered"] == r["registrations_sent"] > 0, rid
    assert json.loads((out / "center" / "joining.json").read_text())["robots"]["r1"]["joined"]


def test_a_distributed_replay_split_unknown_start_reports_every_robot(tmp_path, capsys):
    """`mrmap replay EXCERPT --split 2 --unknown-start` as processes: r1's agent runs with
    --unknown-start (no --initial-pose), report.json says per robot joined / joined_after_s,
    and an unjoined r1's registrations are all kept apart by the center."""
    from mrmap.deploy.cli import main

    excerpt = Path(__file__).parent / "data" / "intel_excerpt.clf.gz"
    assert main(["replay", str(excerpt), "--split", "2", "--unknown-start", "-q",
                 "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["mode"] == "distributed"
    joining = report["joining"]
    assert joining["r0"] == {"start": "known", "joined": True, "joined_after_s": 0.0}
    r1 = joining["r1"]
    assert r1["start"] == "unknown" and (r1["joined_after_s"] is None) == (not r1["joined"])
    if not r1["joined"]:
        assert r1["kept_scans"] == report["robots"]["r1"]["registered"] > 0
    assert "r1: unknown start" in capsys.readouterr().out
