"""The viewer's pieces: the scan stream's key and message, the agents' ScanStream (off until
a viewer's token is up, then rate-limited; real Zenoh sessions on loopback), the viewer's
state and the page's pushes."""

import threading
import time

import numpy as np
import pytest
from zenoh_pair import peer_sessions, until

from mrmap.deploy.distributed import free_port
from mrmap.deploy.viewer.state import TRAIL_MIN_STEP_M, ViewState
from mrmap.deploy.viewer.web import _PageCursor, state_message, tile_frame
from mrmap.protocol import keys
from mrmap.protocol.codec import decode_for_key, encode
from mrmap.protocol.messages import PoseScan, Scan
from mrmap.robot_agent.scan_stream import RawFrameStream, ScanStream


def _scan(n=181) -> Scan:
    return Scan(1.0, -1.5, 3.0 / (n - 1), 0.1, 30.0, np.full(n, 2.0, np.float32))


def test_scan_key_and_message_round_trip():
    key = keys.scan_key("default", "r3")
    assert key == "mrmap/default/robot/r3/scan"
    payload = encode(PoseScan("r3", (1.0, 2.0, 0.5), _scan()))
    parsed, msg = decode_for_key(key, payload)
    assert parsed.kind is keys.KeyKind.SCAN and msg.pose == (1.0, 2.0, 0.5)
    assert np.array_equal(msg.scan.ranges, _scan().ranges)
    viewer = keys.parse_key(keys.alive_viewer_key("default", "v1"))
    assert viewer.kind is keys.KeyKind.ALIVE_VIEWER and "robot_id" not in viewer.fields




@pytest.mark.integration  # Zenoh sessions / a process
def test_scan_stream_is_off_until_a_viewer_and_rate_limited_then():
    agent_side, viewer_side = peer_sessions()
    got: list = []
    lock = threading.Lock()
    try:
        sub = viewer_side.declare_subscriber(keys.scan_key("default", "r0"),
                                             lambda s: (lock.acquire(), got.append(1),
                                                        lock.release()))
        stream = ScanStream(agent_side, "default", "r0", max_rate_hz=5.0)
        time.sleep(0.5)
        assert not any(stream.offer((0.0, 0.0, 0.0), _scan()) for _ in range(20))
        token = viewer_side.liveliness().declare_token(keys.alive_viewer_key("default", "v1"))
        assert until(lambda: stream.watched)
        sent = 0
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.0:  # offered at ~100 Hz for a second
            sent += stream.offer((0.0, 0.0, 0.0), _scan())
            time.sleep(0.01)
        assert 4 <= sent <= 7
        assert until(lambda: len(got) == sent)
        token.undeclare()
        assert until(lambda: not stream.watched)
        assert not stream.offer((0.0, 0.0, 0.0), _scan())
        stream.close()
        sub.undeclare()
    finally:
        agent_side.close()
        viewer_side.close()


def test_state_keeps_newest_tiles_and_pushes_only_changes():
    state = ViewState(0)
    assert state.put_tile(0, 0, 2, np.full((8, 8), 1.0, np.float32))
    assert not state.put_tile(0, 0, 1, np.zeros((8, 8), np.float32))  # older: refused
    cursor = _PageCursor()
    tiles = state.tiles_since(cursor.tiles_after)
    assert len(tiles) == 1 and len(tile_frame(tiles[0])) == 16 + 64
    cursor.tiles_after = tiles[0].changed
    assert state.tiles_since(cursor.tiles_after) == []
    for k in range(10):
        state.put_pose("r0", k * 0.1, (k * TRAIL_MIN_STEP_M * 2, 0.0, 0.0))
    first = state_message(state, cursor)["robots"][0]
    assert len(first["trail_new"]) == 10 and not first["trail_reset"]
    state.put_pose("r0", 2.0, (5.0, 0.0, 0.0))
    second = state_message(state, cursor)["robots"][0]
    assert second["trail_new"] == [[5.0, 0.0]]
    state.put_pose("r0", 0.0, (0.0, 0.0, 0.0))  # stamps started over: a new run
    third = state_message(state, cursor)["robots"][0]
    assert third["trail_reset"] and third["trail_new"] == [[0.0, 0.0]]


def test_a_trail_is_copied_from_where_its_reader_is_the_dropped_front_counted():
    from mrmap.deploy.viewer.state import TRAIL_MAX_POINTS

    state = ViewState(0)
    for k in range(TRAIL_MAX_POINTS + 5):
        state.put_pose("r0", k * 0.1, (k * TRAIL_MIN_STEP_M * 2, 0.0, 0.0))
    whole = state.robots()[0]
    assert whole.trail_dropped == 5 and len(whole.trail) == TRAIL_MAX_POINTS
    tail = state.robots(trail_from={"r0": TRAIL_MAX_POINTS + 2})[0]
    assert tail.trail == whole.trail[-3:] and tail.trail_dropped == TRAIL_MAX_POINTS + 2
    assert state.robots(trail_from={"r0": 3})[0].trail == whole.trail  # behind the front
    assert state.robots(trail_from={"r0": 10**9})[0].trail == whole.trail  # a new trajectory
    bare = state.robots(trails=False)[0]
    assert bare.trail == [] and bare.trail_dropped == TRAIL_MAX_POINTS + 5
    assert bare.pose == whole.pose


@pytest.mark.integration  # Zenoh sessions / a process
def test_raw_frames_go_out_only_while_a_recorder_is_up_several_a_put():
    from mrmap.protocol.codec import decode
    from mrmap.protocol.messages import RawFrames

    agent_side, recorder_side = peer_sessions()
    got: list = []
    try:
        sub = recorder_side.declare_subscriber(keys.raw_frames_key("default", "r0"),
                                               lambda s: got.append(s.payload.to_bytes()))
        raw = RawFrameStream(agent_side, "default", "r0", frames_per_put=3)
        time.sleep(0.5)
        assert not raw.offer(_scan(), 1.0, (0.0, 0.0, 0.0))
        token = recorder_side.liveliness().declare_token(
            keys.alive_recorder_key("default", "rec1"))
        assert until(lambda: raw.offer(_scan(), 1.0, (1.0, 0.0, 0.0)))
        for k in range(2, 6):  # frames 1..5: one put of 3, then 2 held
            assert raw.offer(_scan(), float(k), (float(k), 0.0, 0.0))
        assert until(lambda: len(got) == 1) and raw.puts == 1
        first = decode(got[0], expected_type=RawFrames)
        assert first.stamps == (1.0, 2.0, 3.0)
        assert [p[0] for p in first.odom] == [1.0, 2.0, 3.0] and len(first.scans) == 3
        raw.close()  # the frames held go out at close while a recorder is up
        assert until(lambda: len(got) == 2)
        assert decode(got[1], expected_type=RawFrames).stamps == (4.0, 5.0)
        assert raw.sent == 5
        token.undeclare()
        # a stream started once the token's undeclare has reached this session finds no
        # recorder (one started while it travels may see the token in its history reply
        # after the delete, and take frames for nobody until the next token change)
        wildcard = keys.alive_recorders_wildcard_key("default")
        assert until(lambda: not list(agent_side.liveliness().get(wildcard, timeout=1.0)))
        later = RawFrameStream(agent_side, "default", "r0", frames_per_put=3)
        assert until(lambda: not later.offer(_scan(), 9.0, (0.0, 0.0, 0.0)))
        later.close()
        sub.undeclare()
    finally:
        agent_side.close()
        recorder_side.close()


@pytest.mark.integration  # Zenoh sessions / a process
@pytest.mark.parametrize("beams", [541, 1081])
def test_a_raw_frames_put_holds_as_many_frames_as_fit_one_zenoh_batch(beams):
    # 541 beams: 22 frames a put (not RAW_FRAMES_PER_PUT, 32); 1081 beams: 12; every put
    # within RAW_FRAMES_PUT_BYTES, so within one 65,535-byte Zenoh batch with its key
    from mrmap.protocol.codec import decode
    from mrmap.protocol.messages import RawFrames
    from mrmap.robot_agent.scan_stream import RAW_FRAMES_PER_PUT, RAW_FRAMES_PUT_BYTES

    agent_side, recorder_side = peer_sessions()
    got: list = []
    try:
        sub = recorder_side.declare_subscriber(keys.raw_frames_key("default", "r11"),
                                               lambda s: got.append(s.payload.to_bytes()))
        token = recorder_side.liveliness().declare_token(
            keys.alive_recorder_key("default", "rec1"))
        raw = RawFrameStream(agent_side, "default", "r11")
        scan = Scan(1.0, -1.5, 3.0 / (beams - 1), 0.1, 30.0,
                    np.linspace(0.5, 29.0, beams, dtype=np.float32), (0.1, 0.0, 0.0))
        assert until(lambda: raw.offer(scan, 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                       (0.0, 0.0, 0.0)))
        for k in range(1, 50):
            assert raw.offer(scan, k * 0.025, (k * 0.01, 0.0, 0.0), (k * 0.01, 0.0, 0.0),
                             (k * 0.01, 0.0, 0.0))
            # each put received before the next: an agent's come ~0.5 s apart, and puts
            # of ~55 KB back to back fill the link's queue, which drops (best effort)
            assert until(lambda: len(got) == raw.puts)
        raw.close()
        assert until(lambda: sum(len(decode(b, expected_type=RawFrames).stamps)
                                 for b in got) == 50)
        sizes = [len(decode(b, expected_type=RawFrames).stamps) for b in got]
        per_put = {541: 22, 1081: 12}[beams]
        assert sizes[:-1] == [per_put] * (len(sizes) - 1) and sizes[-1] <= per_put
        assert per_put < RAW_FRAMES_PER_PUT
        assert max(len(b) for b in got) <= RAW_FRAMES_PUT_BYTES
        token.undeclare()
        sub.undeclare()
    finally:
        agent_side.close()
        recorder_side.close()


@pytest.mark.integration  # Zenoh sessions / a process
def test_view_on_a_taken_address_says_so_in_one_line():
    import socket
    import subprocess

    from mrmap.deploy.distributed import cli_argv

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        for flag in ("--http", "--foxglove"):
            other = "--no-foxglove" if flag == "--http" else "--no-http"
            proc = subprocess.run(
                cli_argv("view", flag, f"127.0.0.1:{port}", other, "--connect",
                         f"tcp/127.0.0.1:{free_port()}", "--listen", "tcp/127.0.0.1:0"),
                capture_output=True, text=True, timeout=120)
            assert proc.returncode == 2
            lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("mrmap view: ")]
            assert len(lines) == 1 and flag in lines[0], proc.stderr
            assert "Traceback" not in proc.stderr


def test_a_scan_is_pushed_to_a_page_once():
    state = ViewState(0)
    state.put_pose("r0", 0.0, (0.0, 0.0, 0.0))
    state.put_scan("r0", (0.0, 0.0, 0.0), _scan())
    cursor = _PageCursor()
    first = state_message(state, cursor)["robots"][0]["scan_cm"]
    # x0, y0, x1, ... in whole centimetres; the beam straight ahead ends at 2 m
    assert len(first) == 2 * 181 and first[2 * 90] == 200 and first[2 * 90 + 1] == 0
    assert all(isinstance(v, int) for v in first)
    assert state_message(state, cursor)["robots"][0]["scan_cm"] is None
    state.put_scan("r0", (1.0, 0.0, 0.0), _scan())
    assert len(state_message(state, cursor)["robots"][0]["scan_cm"]) == 2 * 181


def test_the_page_is_one_self_contained_file():
    from mrmap.deploy.viewer.web import page_html

    html = page_html().decode()
    assert "<canvas" in html and "new WebSocket" in html
    assert "http://" not in html and "https://" not in html and "<script src" not in html
