"""`mrmap demo --serial` end to end: a short run writes every output file, the report has
its keys, and the matcher's map beats the odometry-only map of the same run.

The run uses the paper's odometry noise (alphas of Eq. 12, b read as a variance: sim2d's
default), which drifts by metres per minute, as in the paper's Figure 1: that is what the
matcher must be shown to correct."""

import json

import numpy as np
import pytest

from mrmap.deploy.cli import main
from mrmap.protocol.mapserver import load_map

REPORT_KEYS = ("avg_grid_distance_m", "avg_grid_distance_cells",
               "avg_grid_distance_map_to_truth_m", "avg_grid_distance_map_to_truth_cells",
               "ate_rmse_m", "ate_rmse_m_per_robot", "coverage", "robots", "config",
               "odometry_only")


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    rc = main(["demo", "--serial", "--fast", "--quiet", "--robots", "3", "--duration", "15",
               "--seed", "1", "--out", str(out)])
    return rc, out


def test_serial_demo_writes_everything(demo_run):
    rc, out = demo_run
    assert rc == 0
    for name in ("map.pgm", "map.yaml", "map.png", "report.json"):
        assert (out / name).stat().st_size > 0, name
    report = json.loads((out / "report.json").read_text())
    for key in REPORT_KEYS:
        assert key in report, key
    assert sorted(report["robots"]) == ["r0", "r1", "r2"]
    for rid, r in report["robots"].items():
        assert (out / f"robot_{rid}.tum").stat().st_size > 0
        assert (out / f"robot_{rid}.truth.tum").stat().st_size > 0
        assert r["captured"] >= r["optimized"] >= r["registered"] > 0
        assert rid in report["ate_rmse_m_per_robot"]
    assert report["config"]["grid"]["resolution"] == 0.05


def test_saved_map_reloads_to_the_scored_grid(demo_run):
    _, out = demo_run
    m = load_map(out / "map.yaml")
    assert m.resolution == 0.05
    assert set(np.unique(m.trinary)) <= {-1, 0, 100}
    assert (m.trinary == 100).any() and (m.trinary == 0).any()


def test_matcher_beats_odometry_alone(demo_run):
    _, out = demo_run
    report = json.loads((out / "report.json").read_text())
    base = report["odometry_only"]
    assert report["avg_grid_distance_m"] < 0.5 * base["avg_grid_distance_m"], report
    assert report["ate_rmse_m"] < 0.5 * base["ate_rmse_m"], report


def test_eval_command_rescores_the_saved_map(demo_run, capsys):
    _, out = demo_run
    truth_yaml = out / "truth.yaml"
    capsys.readouterr()
    rc = main(["eval", "--map", str(out / "map.yaml"), "--truth", str(truth_yaml), "--json",
               "--traj", str(out / "robot_r0.tum"), "--truth-traj",
               str(out / "robot_r0.truth.tum")])
    assert rc == 0
    got = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    report = json.loads((out / "report.json").read_text())
    assert got["map"]["avg_grid_distance_m"] == pytest.approx(report["avg_grid_distance_m"])
    assert got["ate"]["per_robot"]["robot_r0"]["ate_rmse_m"] == pytest.approx(
        report["ate_rmse_m_per_robot"]["r0"], abs=1e-4)


def test_write_map_reloads_exactly_and_report_is_valid_json(tmp_path):
    from mrmap.deploy.outputs import evaluate_run, map_trinary, write_map, write_report
    from mrmap.mapping.grid import TileStore
    from mrmap.mapping.pipeline import RobotCounters

    store = TileStore()
    rng = np.random.default_rng(2)
    for tx, ty in [(0, 0), (1, 0), (-1, 2)]:
        data = rng.choice([0.0, -3.0, 3.0, -0.5, 0.5], size=(64, 64)).astype(np.float32)
        store.put_tile(0, tx, ty, data, 1)
    trinary, origin = map_trinary(store)
    t = np.linspace(0, 3, 40)
    traj = {"r0": (t, np.column_stack([t, t, t])), "r1": (t, np.column_stack([-t, 5 + t, t]))}
    paths = write_map(tmp_path, store, traj, traj)
    m = load_map(paths["yaml"])
    np.testing.assert_array_equal(m.trinary, trinary)
    assert m.origin[:2] == pytest.approx(origin)
    truth = trinary.copy()
    report = evaluate_run(store, truth, origin, traj, traj,
                          {"r0": RobotCounters(3, 2, 1), "r1": {"captured": 1}})
    assert report["avg_grid_distance_m"] == 0.0 and report["ate_rmse_m"] == 0.0
    assert report["robots"]["r0"]["registered"] == 1 and report["captured_total"] == 4
    report["nan"] = float("nan")
    assert json.loads(write_report(tmp_path, report).read_text())["nan"] is None
