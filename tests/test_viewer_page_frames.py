"""The page's WebSocket pushes (a real PageServer on loopback, a websockets client as the
page): the tiles changed since a push go as one binary frame, each tile's newest version
once, and the JSON state at most every PUSH_PERIOD_S."""

import json
import time

import numpy as np

from mrmap.deploy.viewer.state import ViewState
from mrmap.deploy.viewer.web import PUSH_PERIOD_S, PageServer, split_tiles_frame, tiles_frame


def _tile(value: float) -> np.ndarray:
    return np.full((8, 8), value, np.float32)


def test_a_tiles_frame_splits_back_into_its_tiles():
    state = ViewState(0)
    for k in range(3):
        state.put_tile(k, -k, 5 + k, _tile(k - 1.0))
    tiles = state.tiles_since(0)
    parts = split_tiles_frame(tiles_frame(tiles))
    assert [(tx, ty, size, version) for tx, ty, size, version, _ in parts] == \
        [(t.tx, t.ty, 8, t.version) for t in tiles]
    assert all(occ == t.occupancy.tobytes() for (*_, occ), t in zip(parts, tiles, strict=True))
    assert split_tiles_frame(b"") == []


def _frames(ws, seconds: float) -> list:
    out, deadline = [], time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            out.append((time.monotonic(), ws.recv(timeout=0.05)))
        except TimeoutError:
            continue
    return out


def test_changed_tiles_go_in_one_frame_and_the_state_at_most_every_period():
    from websockets.sync.client import connect

    state = ViewState(0)
    # a tile changed 3 times and two others before the page connects: its first push
    for version in (1, 2, 3):
        state.put_tile(0, 0, version, _tile(float(version)))
    state.put_tile(1, 0, 1, _tile(1.0))
    state.put_tile(2, 0, 1, _tile(1.0))
    page = PageServer(state, "127.0.0.1", 0)
    page.start()
    try:
        with connect(f"ws://127.0.0.1:{page.port}/ws", max_size=None) as ws:
            got = _frames(ws, 0.5)
            binary = [f for _, f in got if isinstance(f, bytes)]
            assert len(binary) == 1, got
            assert sorted((tx, ty, v) for tx, ty, _, v, _ in split_tiles_frame(binary[0])) == \
                [(0, 0, 3), (1, 0, 1), (2, 0, 1)]
            # tiles installed 40 times a second for 1.2 s: the JSON state (poses) not more
            # often than every PUSH_PERIOD_S, the tiles not held back by it
            t0 = time.monotonic()
            frames = []
            for k in range(48):
                state.put_tile(3, 0, 10 + k, _tile(0.5))
                state.put_pose("r0", float(k), (0.1 * k, 0.0, 0.0))
                page.notify()
                frames += _frames(ws, 0.025)
            elapsed = time.monotonic() - t0
            frames += _frames(ws, 0.3)
            texts = [json.loads(f) for _, f in frames if isinstance(f, str)]
            states = [m for m in texts if m["type"] == "state"]
            tiles = [f for _, f in frames if isinstance(f, bytes)]
            assert 1 <= len(states) <= elapsed / PUSH_PERIOD_S + 3, len(states)
            assert states[-1]["robots"][0]["pose"][0] == 4.7  # the newest pose got there
            versions = [v for f in tiles for *_, v, _ in split_tiles_frame(f)]
            assert versions == sorted(set(versions)) and versions[-1] == 57
    finally:
        page.close()
