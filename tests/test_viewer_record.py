"""`mrmap demo --record FILE.mcap`: the file read back with `mcap` holds every channel with
its schema, every registration the center applied and every pose of every robot; `mrmap
replay FILE.mcap` re-runs the pipeline from its raw scans and odometry."""

import json
import subprocess
from collections import Counter

import pytest
from mcap.reader import make_reader

from mrmap.deploy.distributed import cli_argv
from mrmap.protocol.codec import decode
from mrmap.protocol.messages import PoseStamped, Registration

pytestmark = pytest.mark.integration  # real processes / Zenoh sessions (pyproject markers)

FOXGLOVE_TOPICS = {"/map": "foxglove.Grid", "/tf": "foxglove.FrameTransform"}


def test_a_recorded_demo_reads_back_with_every_schema_and_message(tmp_path):
    mcap_path = tmp_path / "run.mcap"
    out = tmp_path / "demo"
    proc = subprocess.run(cli_argv("demo", "--fast", "--robots", "2", "--duration", "6",
                                   "--record", str(mcap_path), "--out", str(out), "--quiet"),
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads((out / "report.json").read_text())
    counts, schemas, regs = Counter(), {}, {}
    with open(mcap_path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            counts[channel.topic] += 1
            schemas[channel.topic] = (schema.name, channel.message_encoding)
            if channel.topic.endswith("/register"):
                reg = decode(message.data, expected_type=Registration)
                regs.setdefault(reg.robot_id, set()).add(reg.seq)
            elif channel.topic.startswith("/mrmap/") and channel.topic.endswith("/pose"):
                decode(message.data, expected_type=PoseStamped)
    for topic, name in FOXGLOVE_TOPICS.items():
        assert schemas[topic] == (name, "protobuf") and counts[topic] >= 1
    assert schemas["/center/stats"][1] == "json" and counts["/center/stats"] >= 1
    for rid, robot in report["robots"].items():
        assert schemas[f"/mrmap/robot/{rid}/register"] == ("mrmap.Registration", "msgpack")
        assert len(regs[rid]) == robot["registered"] > 0
        # poses and truth go best effort (congestion drop): nearly all reach the recorder
        for kind in ("pose", "truth"):
            assert 0.95 * robot["captured"] <= counts[f"/mrmap/robot/{rid}/{kind}"] \
                <= robot["captured"]
        assert schemas[f"/mrmap/robot/{rid}/truth"] == ("mrmap.PoseStamped", "msgpack")
        assert schemas[f"/robots/{rid}/trajectory"] == ("foxglove.PosesInFrame", "protobuf")
        assert schemas[f"/robots/{rid}/scan"] == ("foxglove.LaserScan", "protobuf")
        assert schemas[f"/mrmap/robot/{rid}/raw/scan"] == ("mrmap.ScanMillimetres", "msgpack")
        assert schemas[f"/mrmap/robot/{rid}/raw/odom"] == ("mrmap.Odometry", "msgpack")
        assert 0.95 * robot["captured"] <= counts[f"/mrmap/robot/{rid}/raw/scan"] \
            <= robot["captured"]

    replayed = tmp_path / "replayed"
    proc = subprocess.run(cli_argv("replay", str(mcap_path), "--out", str(replayed)),
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    again = json.loads((replayed / "report.json").read_text())
    assert again["mode"] == "mcap" and set(again["robots"]) == set(report["robots"])
    # the demo wrote its preset into the recording and the replay mapped with it
    assert again["preset"] == "simulation" and again["preset_from"] == "recorded config"
    assert again["config"] == report["config"]  # the demo's own resolved mapping config
    for rid, robot in again["robots"].items():
        assert robot["captured"] == counts[f"/mrmap/robot/{rid}/raw/scan"]
        assert robot["registered"] > 0
    assert again["ate_rmse_m"] < 0.1  # the live run's: ~0.035 m
    assert (replayed / "map.pgm").exists() and (replayed / "robot_r0.tum").exists()


def test_replay_of_a_file_that_is_no_recording_says_so(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file")
    proc = subprocess.run(cli_argv("replay", str(bad), "--out", str(tmp_path / "o")),
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.startswith("mrmap replay: ") and "Traceback" not in proc.stderr
