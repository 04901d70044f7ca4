"""`mrmap replay --split 2` as processes: the center and two log-source agents over Zenoh on
loopback write the same files as the serial replay, every scan of each segment once."""

import json
import shutil

import numpy as np
import pytest
from conftest import DATASETS

from mrmap.deploy.cli import main as cli_main
from mrmap.protocol.carmen import read_carmen
from mrmap.protocol.tum import read_tum

CSAIL_LOG = DATASETS / "mit-csail" / "mit-csail.clf.gz"
CSAIL_RELATIONS = DATASETS / "mit-csail" / "mit-csail.relations"

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not CSAIL_LOG.exists(), reason=f"dataset {CSAIL_LOG} not present"),
    pytest.mark.skipif(shutil.which("python3") is None, reason="needs python3 for children"),
]


def test_distributed_split_replay(tmp_path, capsys):
    out = tmp_path / "run"
    code = cli_main(["replay", str(CSAIL_LOG), "--relations", str(CSAIL_RELATIONS),
                     "--split", "2", "--max-scans", "160", "--out", str(out), "--quiet"])
    assert code == 0, capsys.readouterr().err
    report = json.loads((out / "report.json").read_text())
    assert report["mode"] == "distributed"
    stamps = read_carmen(CSAIL_LOG).scan_stamps[:160]
    for rid, (a, b) in report["segments"].items():
        s, _ = read_tum(out / f"robot_{rid}.tum")
        assert np.array_equal(s, stamps[a:b]), rid
        robot = report["robots"][rid]
        assert robot["registered"] == robot["registrations_sent"] > 0
    for name in ("map.pgm", "map.yaml", "map.png", "trajectory.tum"):
        assert (out / name).stat().st_size > 0
    assert report["kummerle"]["n"] == report["kummerle_intra"]["n"] + \
        report["kummerle_inter"]["n"]
    assert report["kummerle"]["rot_mean_deg"] < report["kummerle_odometry"]["rot_mean_deg"]
