"""The distributed demo end to end (center + 3 agent processes over Zenoh on loopback,
--fast): every output file, every registration applied exactly once, latency in the report,
and a map as good as the serial pipeline's on the same seed (avg grid distance within 20 %)."""

import json

import pytest

from mrmap.deploy.demo_options import DemoOptions
from mrmap.deploy.distributed import run_distributed_demo
from mrmap.deploy.serial import run_serial

pytestmark = pytest.mark.integration  # real processes / Zenoh sessions (pyproject markers)

DURATION_S = 15.0


def test_distributed_demo_matches_the_serial_pipeline(tmp_path):
    opts = DemoOptions(robots=3, duration=DURATION_S, seed=0, fast=True, progress=False,
                       out=tmp_path / "dist")
    report = run_distributed_demo(opts)
    out = tmp_path / "dist"
    for name in ("map.pgm", "map.yaml", "map.png", "report.json", "center.toml"):
        assert (out / name).is_file(), name
    for rid in ("r0", "r1", "r2"):
        assert (out / f"robot_{rid}.tum").is_file() and (out / f"robot_{rid}.truth.tum").is_file()
        assert (out / f"robot_{rid}.online.tum").is_file()  # the center closes loops
    on_disk = json.loads((out / "report.json").read_text())
    assert on_disk["loop_closure"]["enabled"] and on_disk["loop_closure"]["nodes"] == \
        sum(r["registered"] for r in report["robots"].values())
    assert on_disk["latency_ms"]["p50"] > 0 and on_disk["latency_ms"]["p99"] >= \
        on_disk["latency_ms"]["p50"]
    # exactly once: what every agent created was acknowledged and counted once by the center
    for rid, r in report["robots"].items():
        assert r["registered"] == r["registrations_sent"] > 0, rid
        assert report["center"]["registered"][rid] == r["registered"], rid
    # nothing refused but, at most, replays of a resend after a stalled ack (deduplicated)
    assert set(report["center"]["rejected"]) <= {"duplicate"}

    serial = run_serial(DemoOptions(robots=3, duration=DURATION_S, seed=0, fast=True,
                                    progress=False, odometry_baseline=False,
                                    out=tmp_path / "serial"))
    d, s = report["avg_grid_distance_m"], serial["avg_grid_distance_m"]
    assert d <= 1.2 * s, f"distributed {d:.4f} m vs serial {s:.4f} m"
