"""`mrmap sim` end to end (bundled world and an off-the-shelf map_server file) and the
scan recorder other benchmarks load."""

import json
from pathlib import Path

import numpy as np
import pytest

from mrmap.deploy.cli import main
from mrmap.protocol import mapserver
from mrmap.protocol.tum import read_tum

DATA = Path(__file__).parent / "data"


@pytest.mark.parametrize("world", ["box", str(DATA / "floorplan.yaml")])
def test_mrmap_sim_writes_every_output(tmp_path, world, capsys):
    out = tmp_path / "run"
    rc = main(["sim", "--world", world, "--robots", "2", "--duration", "3", "--seed", "4",
               "--out", str(out)])
    assert rc == 0
    names = {p.name for p in out.iterdir()}
    expected = {"truth.png", "truth.pgm", "truth.yaml", "odometry_map.png",
                "odometry_map.pgm", "odometry_map.yaml", "report.json"}
    expected |= {f"r{k}_{kind}.tum" for k in range(2) for kind in ("truth", "odom")}
    assert expected <= names
    report = json.loads((out / "report.json").read_text())
    assert report["scans"] == {"r0": 120, "r1": 120}
    assert report["duration_s"] == 3.0 and report["seed"] == 4
    assert set(report["odometry"]["r0"]) >= {"final_position_error_m", "distance_travelled_m"}
    stamps, poses = read_tum(out / "r1_truth.tum")
    assert len(stamps) == 120 and poses.shape == (120, 3)
    truth = mapserver.load_map(out / "truth.yaml")
    assert (truth.trinary == mapserver.OCCUPIED).any() and (truth.trinary == 0).any()
    odom_map = mapserver.load_map(out / "odometry_map.yaml")
    assert (odom_map.trinary == mapserver.FREE).sum() > 1000
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert line["scans"] == {"r0": 120, "r1": 120}


def test_mrmap_sim_reports_a_bad_world(tmp_path, capsys):
    assert main(["sim", "--world", "no_such_world", "--out", str(tmp_path)]) == 1
    assert "no bundled world" in capsys.readouterr().err


def test_record_scans_and_cache(tmp_path, monkeypatch):
    from bench import record

    monkeypatch.setattr(record, "DATA_DIR", tmp_path)
    rec = record.load_or_record("box", n_robots=1, duration=1.0, seed=2)
    path = record.recording_path("box", 1, 1.0, 2)
    assert path.parent == tmp_path and path.is_file()
    assert rec["r0/ranges"].shape == (40, 541) and rec["r0/ranges"].dtype == np.float32
    assert rec["r0/odom"].shape == rec["r0/truth"].shape == (40, 3)
    assert float(rec["angle_increment"]) > 0 and list(rec["robot_ids"]) == ["r0"]
    again = record.load_or_record("box", n_robots=1, duration=1.0, seed=2)  # from the cache
    assert np.array_equal(again["r0/ranges"], rec["r0/ranges"])
