"""The viewer's Foxglove server, spoken to as Foxglove does: a WebSocket client with the
`foxglove.sdk.v1` subprotocol reads the advertised channels, subscribes to all of them and
receives Grid, FrameTransform, PosesInFrame, LaserScan and stats messages; with no client
the bridge makes none of them."""

import asyncio
import json
import struct
import time

import numpy as np

from mrmap.deploy.viewer.foxglove_bridge import map_rgba
from mrmap.deploy.viewer.foxglove_out import FoxgloveOutputs
from mrmap.deploy.viewer.state import UNKNOWN, ViewState, occupancy_bytes
from mrmap.protocol.messages import MapMeta, Scan, Stats

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01  # binary opcode: u32 subscription id, u64 log time [ns], payload


def _state() -> ViewState:
    state = ViewState(level=0)
    state.set_meta(MapMeta(resolution=0.05, levels=3, tile_size=64, map_version=1))
    wall = np.zeros((64, 64), np.float32)
    wall[:, :10] = -3.0  # free
    wall[:, 10] = 4.0  # occupied
    state.put_tile(0, 0, 1, wall)
    state.put_tile(1, 0, 1, np.full((64, 64), -2.0, np.float32))
    state.set_alive("r0", True)
    state.put_pose("r0", 0.0, (1.0, 2.0, 0.5))
    state.put_pose("r0", 0.1, (1.2, 2.0, 0.5))
    state.put_scan("r0", (1.2, 2.0, 0.5), Scan(0.1, -1.0, 0.01, 0.1, 30.0,
                                               np.full(201, 3.0, np.float32)))
    state.set_stats(Stats(1.0, 0, {"r0": 5}, {}, 1.0, 2.0))
    return state


def test_occupancy_bytes_and_grid_layout():
    occ = occupancy_bytes(np.array([[0.0, 4.0], [-4.0, 0.5]], np.float32))
    assert occ[0, 0] == UNKNOWN and occ[0, 1] > 240 and occ[1, 0] < 10
    rgba, origin, cell = map_rgba(_state())
    assert rgba.shape == (64, 128, 4) and origin == (0.0, 0.0) and cell == 0.05
    assert (rgba[:, 10, :3] < 10).all() and (rgba[:, :10, :3] > 240).all()  # wall, free
    assert (rgba[:, 11:64, 3] == 0).all() and (rgba[:, 64:, 3] == 255).all()  # unknown


async def _session(url: str, wanted: set[str], timeout_s: float) -> tuple[dict, dict]:
    from websockets.asyncio.client import connect

    channels, received = {}, {}
    async with connect(url, subprotocols=[SUBPROTOCOL], max_size=None) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        deadline = time.monotonic() + timeout_s
        subscribed: dict[int, str] = {}
        while time.monotonic() < deadline and not wanted <= set(received):
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=1.0)
            except TimeoutError:
                continue
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "advertise":
                    new = []
                    for ch in msg["channels"]:
                        channels[ch["id"]] = ch
                        sub_id = len(subscribed) + 1
                        subscribed[sub_id] = ch.get("schemaName") or ch["topic"]
                        new.append({"id": sub_id, "channelId": ch["id"]})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
            elif frame[0] == MESSAGE_DATA:
                sub_id, _log_time = struct.unpack_from("<IQ", frame, 1)
                name = subscribed[sub_id]
                received.setdefault(name, []).append(len(frame) - 13)
    return channels, received


def test_a_foxglove_client_receives_the_advertised_channels():
    outputs = FoxgloveOutputs(_state(), ("127.0.0.1", 0))
    try:
        time.sleep(1.5)  # 15 ticks of the bridge with no client: nothing made for no one
        assert not any(outputs.bridge.published.values()), outputs.bridge.published
        wanted = {"foxglove.Grid", "foxglove.FrameTransform", "foxglove.PosesInFrame",
                  "foxglove.LaserScan"}
        channels, received = asyncio.run(_session(outputs.url, wanted, 20.0))
    finally:
        outputs.close()
    topics = {ch["topic"]: ch.get("schemaName") for ch in channels.values()}
    assert topics["/map"] == "foxglove.Grid"
    assert topics["/tf"] == "foxglove.FrameTransform"
    assert topics["/robots/r0/trajectory"] == "foxglove.PosesInFrame"
    assert topics["/robots/r0/scan"] == "foxglove.LaserScan"
    assert "/center/stats" in topics
    assert wanted <= set(received), received.keys()
    assert max(received["foxglove.Grid"]) > 128 * 64 * 4  # the whole RGBA grid


def test_the_recording_takes_the_map_less_often_than_the_live_server(tmp_path):
    import foxglove
    from mcap.reader import make_reader

    from mrmap.deploy.viewer.foxglove_bridge import (
        RECORD_MAP_PERIOD_S,
        SINK_METADATA_KEY,
        SLOW_PERIOD_S,
        FoxgloveBridge,
        for_record,
    )

    state, path = _state(), tmp_path / "run.mcap"
    context = foxglove.Context()
    writer = foxglove.open_mcap(str(path), context=context, channel_filter=for_record)
    bridge = FoxgloveBridge(state, context, live=True, record=True)  # its thread not started
    step_s, steps = SLOW_PERIOD_S / 2, int(2 * RECORD_MAP_PERIOD_S / (SLOW_PERIOD_S / 2))
    for k in range(steps):  # a tile changes every half live period, for two record periods
        state.put_tile(0, 0, 2 + k, np.full((64, 64), -1.0 - k, np.float32))
        bridge.publish_map(float(k), clock=100.0 + k * step_s)
    bridge.publish_map(99.0, final=True)
    bridge.publish_map(99.5, final=True)  # nothing changed since: nothing more
    # no live sink in this context: its Grids are never made; the recording's every period
    assert bridge.grids_published() == {"live": 0, "record": 3}
    writer.close()
    with open(path, "rb") as f:
        maps = [c.metadata for _s, c, _m in make_reader(f).iter_messages(topics=["/map"])]
    assert len(maps) == 3 and all(m[SINK_METADATA_KEY] == "record" for m in maps)
