"""A recording names the mapping preset its fleet ran (MCAP metadata), and from `demo` /
`replay LOG` its resolved mapping config; `mrmap replay FILE.mcap` maps with it; without
one, the simulation preset. The shipped Foxglove layout
names only topics the viewer publishes."""

import json
from importlib import resources

import foxglove
import numpy as np
import pytest
from mcap.reader import make_reader

from mrmap.deploy.mcap_replay import (
    RecordingError,
    recorded_config,
    recorded_preset,
    replay_recording,
)
from mrmap.deploy.viewer.foxglove_bridge import MAP_FRAME
from mrmap.deploy.viewer.foxglove_out import FoxgloveOutputs
from mrmap.deploy.viewer.raw_record import RECORDING_METADATA_NAME, schema_for
from mrmap.deploy.viewer.scan_pack import pack_scan
from mrmap.deploy.viewer.state import ViewState
from mrmap.mapping.presets import LOG_GATE
from mrmap.protocol import keys
from mrmap.protocol.codec import encode
from mrmap.protocol.messages import MapMeta, Odometry, PoseStamped, Scan


def _write_recording(path, preset: str | None, scans: int = 12,
                     mapping_config: str | None = None) -> None:
    """A small recording as the viewer writes one: r0 driving 5 cm a scan along a corridor
    (raw scans, odometry and poses on the /mrmap/ topics), with `preset` (and
    `mapping_config`, JSON) in its metadata."""
    context = foxglove.Context()
    writer = foxglove.open_mcap(str(path), allow_overwrite=True, context=context)
    meta = {k: v for k, v in (("preset", preset), ("mapping_config", mapping_config)) if v}
    if meta:
        writer.write_metadata(RECORDING_METADATA_NAME, meta)
    channels = {kind: foxglove.Channel(f"/mrmap/robot/r0/{what}", message_encoding="msgpack",
                                       schema=schema_for(kind), context=context)
                for kind, what in ((keys.KeyKind.RAW_SCAN, "raw/scan"),
                                   (keys.KeyKind.RAW_ODOM, "raw/odom"),
                                   (keys.KeyKind.POSE, "pose"))}
    angles = np.linspace(-np.pi / 2, np.pi / 2, 181)
    # walls 1 m either side of the corridor, 8 m ahead at most
    ranges = np.minimum(1.0 / np.maximum(np.abs(np.sin(angles)), 1e-3), 8.0).astype(np.float32)
    for k in range(scans):
        x, stamp = 0.05 * k, 0.025 * k
        channels[keys.KeyKind.RAW_SCAN].log(pack_scan(encode(Scan(  # as the recorder does
            stamp, -np.pi / 2, np.pi / 180, 0.1, 30.0, ranges))))
        channels[keys.KeyKind.RAW_ODOM].log(encode(Odometry("r0", stamp, (x, 0.0, 0.0))))
        channels[keys.KeyKind.POSE].log(encode(PoseStamped("r0", stamp, (x, 0.0, 0.0))))
    writer.close()


def test_the_replay_maps_with_the_recorded_preset(tmp_path):
    rec = tmp_path / "logs.mcap"
    _write_recording(rec, "real_logs")
    assert recorded_preset(rec) == "real_logs"
    report = replay_recording(rec, tmp_path / "out")
    assert report["preset"] == "real_logs" and report["preset_from"] == "recording"
    gating = report["config"]["gating"]
    assert (gating["min_distance"], gating["min_angle"]) == LOG_GATE  # the real logs' gate
    assert gating["hector_min_distance"] is None  # one gate for both matchers
    assert report["config"]["hector"]["odometry_prior_translation"] > 0  # Hector's prior
    assert report["robots"]["r0"]["captured"] == 12


def test_a_recording_without_a_preset_replays_with_the_simulation_preset(tmp_path):
    rec = tmp_path / "old.mcap"
    _write_recording(rec, None)
    assert recorded_preset(rec) is None
    report = replay_recording(rec, tmp_path / "out")
    assert report["preset"] == "simulation" and report["preset_from"] == "default"
    assert report["config"]["gating"]["hector_min_distance"] == 0.2  # the sim's gate
    assert report["config"]["hector"]["odometry_prior_translation"] == 0.0


def test_the_replay_maps_with_the_recorded_config(tmp_path):
    from mrmap.mapping.presets import real_logs

    rec = tmp_path / "tuned.mcap"
    tuned = real_logs(gate=(0.3, 0.2), usable_range=12.0)
    _write_recording(rec, "real_logs", mapping_config=json.dumps(tuned.to_dict()))
    assert recorded_config(rec) == tuned
    report = replay_recording(rec, tmp_path / "out")
    assert report["preset_from"] == "recorded config"
    assert report["config"]["gating"]["min_distance"] == 0.3
    assert report["config"]["sensor"]["usable_range"] == 12.0


def test_a_recorded_config_that_does_not_check_is_refused(tmp_path):
    rec = tmp_path / "bad_config.mcap"
    _write_recording(rec, "real_logs", mapping_config=json.dumps({"gating": {"nope": 1}}))
    with pytest.raises(RecordingError, match="recorded mapping config"):
        replay_recording(rec, tmp_path / "out")


def test_a_recorded_preset_that_is_none_is_refused(tmp_path):
    rec = tmp_path / "bad.mcap"
    _write_recording(rec, "underwater")
    with pytest.raises(RecordingError, match="underwater"):
        replay_recording(rec, tmp_path / "out")


def test_the_viewer_writes_the_preset_into_its_recording(tmp_path):
    rec = tmp_path / "view.mcap"
    outputs = FoxgloveOutputs(ViewState(0), None, rec, {"preset": "real_logs"})
    outputs.close()
    assert recorded_preset(rec) == "real_logs"


def _layout_topics(layout: dict) -> set[str]:
    topics = set()
    for panel in layout["configById"].values():
        topics |= set(panel.get("topics", {}))
        if "topicPath" in panel:
            topics.add(panel["topicPath"].split(".")[0])
    return topics


def test_the_foxglove_layout_names_only_published_topics(tmp_path):
    layout = json.loads(resources.files("mrmap.deploy.viewer")
                        .joinpath("foxglove_layout.json").read_text())
    wanted = _layout_topics(layout)
    assert {"/map", "/center/stats", "/robots/r0/scan", "/robots/r0/trajectory"} <= wanted
    robots = sorted({t.split("/")[2] for t in wanted if t.startswith("/robots/")})
    assert len(robots) >= 12  # a 12-robot fleet shows without layout work
    # the viewer's own channels for those robots, read back from a recording of its state
    state = ViewState(0)
    state.set_meta(MapMeta(resolution=0.05, levels=3, tile_size=64, map_version=1))
    state.put_tile(0, 0, 1, np.full((64, 64), -2.0, np.float32))
    for k, rid in enumerate(robots):
        state.put_pose(rid, 0.0, (float(k), 0.0, 0.0))
        state.put_scan(rid, (float(k), 0.0, 0.0),
                       Scan(0.0, -1.0, 0.01, 0.1, 30.0, np.full(201, 3.0, np.float32)))
    rec = tmp_path / "layout.mcap"
    FoxgloveOutputs(state, None, rec).close()
    with open(rec, "rb") as f:
        published = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert wanted <= published, sorted(wanted - published)
    panel = layout["configById"]["3D!mrmap"]
    assert panel["followTf"] == MAP_FRAME
    assert set(layout["configById"]) == _layout_panels(layout["layout"])


def _layout_panels(node) -> set[str]:
    if isinstance(node, str):
        return {node}
    return _layout_panels(node["first"]) | _layout_panels(node["second"])
