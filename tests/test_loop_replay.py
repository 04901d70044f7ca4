"""Loop closure on a real log (slow): the first 3,000 scans of intel, serial, with and
without loop closure side by side."""

import pytest
from conftest import dataset_file

from mrmap.deploy.replay import ReplayOptions, run_replay


@pytest.mark.slow
def test_intel_with_loop_closure_beats_the_same_replay_without(tmp_path):
    log = dataset_file("intel", "intel.recon.clf.gz")
    relations = dataset_file("intel", "intel.relations")
    reports = {}
    for loops in (True, False):
        opts = ReplayOptions(log=log, relations=relations, serial=True, max_scans=3000,
                             out=tmp_path / str(loops), progress=False, loop_closure=loops)
        reports[loops] = run_replay(opts)
    with_loops = reports[True]["kummerle"]["trans_mean_m"]
    without = reports[False]["kummerle"]["trans_mean_m"]
    assert reports[True]["loop_closure"]["accepted"] > 10
    assert with_loops < without
    assert with_loops < 0.03
    assert (tmp_path / "True" / "robot_r0.online.tum").exists()


def test_serial_demo_with_loop_closure_writes_both_trajectories(tmp_path):
    """`mrmap demo --serial --loop-closure`: the optimized and the live TUM files, the
    closer's counters in the report, a map as good as the matcher's usual one."""
    import json

    from mrmap.deploy.cli import main

    rc = main(["demo", "--serial", "--fast", "--quiet", "--no-baseline", "--loop-closure",
               "--robots", "2", "--duration", "30", "--seed", "1", "--out", str(tmp_path)])
    assert rc == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["loop_closure"]["nodes"] > 50
    for rid in ("r0", "r1"):
        assert (tmp_path / f"robot_{rid}.online.tum").exists()
        assert (tmp_path / f"robot_{rid}.tum").exists()
    assert report["ate_rmse_m"] < 0.1
