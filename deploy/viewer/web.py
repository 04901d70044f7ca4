"""The built-in page: one HTTP + WebSocket server (websockets, asyncio, on its own thread).

`GET /` is the page (deploy/viewer/page.html: no build step, nothing fetched from elsewhere);
`/ws` is the WebSocket the page opens. When the viewer installs tiles (`notify`) the server
sends each page, at once, the tiles changed since its last push (each tile's newest version
only) as ONE binary frame: records of a 16-byte header (little-endian int32 tx, ty,
tile_size, version mod 2**31) and tile_size**2 occupancy bytes (row = cell y), one after the
other (a frame per tile was ~500 WebSocket frames a second at 12 robots, most of the page
thread's CPU). At most every PUSH_PERIOD_S it also sends one JSON text frame ("type":
"state") with the map geometry, the robots (pose, the trajectory's new points, the latest
scan's endpoints as one flat list of whole centimetres x0, y0, x1, ...: integers encode ~3x
faster than floats, and a 12-robot push carries thousands), the roster and the center's
stats: poses and stats need no more, and the tiles do not wait for it. A page that opens
`/ws?timing=1` (a benchmark's) also gets, after each tile frame, a JSON frame ("type":
"tile_timing") with per tile sent [tx, ty, version, taken, installed, sent] (seconds, Unix):
when the viewer took its sample from Zenoh, decoded it, and started sending it.
"""

from __future__ import annotations

import asyncio
import json
import logging
import struct
import threading
import time
from importlib import resources

import numpy as np
from websockets.asyncio.server import ServerConnection, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Response

from .errors import ViewerError
from .state import ViewState

log = logging.getLogger("mrmap.viewer")

PUSH_PERIOD_S = 0.1  # the JSON state (poses, scans, stats) at most this often and late
TILE_HEADER = struct.Struct("<iiii")


def page_html() -> bytes:
    return resources.files("mrmap.deploy.viewer").joinpath("page.html").read_bytes()


def tile_frame(tile) -> bytes:
    """One tile's record: header + occupancy bytes (see the module docstring)."""
    return TILE_HEADER.pack(tile.tx, tile.ty, tile.occupancy.shape[0],
                            tile.version % 2**31) + tile.occupancy.tobytes()


def tiles_frame(tiles) -> bytes:
    """Tiles as one binary frame: their records one after the other."""
    return b"".join(tile_frame(t) for t in tiles)


def split_tiles_frame(frame: bytes) -> list[tuple[int, int, int, int, bytes]]:
    """A tiles frame -> [(tx, ty, tile_size, version, occupancy bytes)] (a page client's
    reading of tiles_frame)."""
    out, offset = [], 0
    while offset + TILE_HEADER.size <= len(frame):
        tx, ty, size, version = TILE_HEADER.unpack_from(frame, offset)
        offset += TILE_HEADER.size
        out.append((tx, ty, size, version, frame[offset:offset + size * size]))
        offset += size * size
    return out


def scan_centimetres(endpoints: np.ndarray) -> list[int]:
    """World endpoints [m] (k x 2) -> [x0, y0, x1, y1, ...] in whole centimetres."""
    return np.rint(np.asarray(endpoints) * 100.0).astype(np.int64).ravel().tolist()


class _PageCursor:
    """What one page has been sent: the tiles' change number, each robot's trail length."""

    def __init__(self, timing: bool = False):
        self.timing = timing  # the page asked for tile_timing (/ws?timing=1)
        self.tiles_after = 0
        self.counter = -1
        self.trail_sent: dict[str, int] = {}
        self.scan_sent: dict[str, object] = {}  # the scan array last sent, by robot
        self.state_due = 0.0  # monotonic [s]: the next JSON state not before


def state_message(state: ViewState, cursor: _PageCursor) -> dict:
    """The JSON push for one page (advances its trail cursor)."""
    g = state.geometry()
    robots = []
    # only the trail points this page lacks are copied (ViewState.robots)
    for r in sorted(state.robots(trail_from=cursor.trail_sent), key=lambda r: r.robot_id):
        total = r.trail_dropped + len(r.trail)
        sent = cursor.trail_sent.get(r.robot_id, 0)
        reset = sent > total  # a new trajectory (the robot's stamps started over)
        start = r.trail_dropped if reset else max(sent, r.trail_dropped)
        new = r.trail[start - r.trail_dropped:]
        cursor.trail_sent[r.robot_id] = total
        new_scan = r.scan is not None and cursor.scan_sent.get(r.robot_id) is not r.scan
        if new_scan:
            cursor.scan_sent[r.robot_id] = r.scan
        robots.append({
            "id": r.robot_id, "alive": r.alive, "stamp": r.stamp,
            "pose": list(r.pose) if r.pose is not None else None,
            "trail_reset": reset, "trail_new": [[round(x, 3), round(y, 3)]
                                                       for x, y in new],
            # only a new scan (the page keeps the last one)
            "scan_cm": scan_centimetres(r.scan) if new_scan else None})
    s = state.stats
    stats = None if s is None else {
        "stamp": s.stamp, "queue_depth": s.queue_depth,
        "registered": sum(s.registered.values()), "rejected": sum(s.rejected.values()),
        "latency_p50_ms": s.latency_p50_ms, "latency_p99_ms": s.latency_p99_ms}
    return {"type": "state", "level": state.level,
            "cell": g.cell_size(state.level), "tile_size": g.tile_size,
            "center_alive": state.center_alive, "tiles": state.tile_count(),
            "robots": robots, "stats": stats}


class PageServer:
    """`start()` binds and serves on a thread; `url`; `close()` stops it."""

    def __init__(self, state: ViewState, host: str = "127.0.0.1", port: int = 8080):
        self._state = state
        self._host, self._port = host, port
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._stop: asyncio.Event | None = None
        self._error: BaseException | None = None
        self._wakeups: set[asyncio.Event] = set()  # one per connected page
        self.pages_served = 0
        self.port = port

    @property
    def url(self) -> str:
        return f"http://{self._host}:{self.port}/"

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="viewer-http", daemon=True)
        self._thread.start()
        self._ready.wait(10.0)
        if self._error is not None:
            raise ViewerError(f"the page cannot listen on {self._host}:{self._port} "
                              f"({self._error}); pick another --http HOST:PORT")

    def _run(self) -> None:
        try:
            asyncio.run(self._serve())
        except BaseException as e:  # noqa: BLE001 - reported to start()
            self._error = e
            self._ready.set()

    async def _serve(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        async with serve(self._connection, self._host, self._port,
                         process_request=self._http, compression=None) as server:
            self.port = server.sockets[0].getsockname()[1]
            self._ready.set()
            await self._stop.wait()

    def _http(self, connection: ServerConnection, request):
        if request.path.split("?")[0] == "/ws":
            return None  # the WebSocket handshake
        if request.path.split("?")[0] in ("/", "/index.html"):
            self.pages_served += 1
            body = page_html()
            return Response(200, "OK", Headers({"Content-Type": "text/html; charset=utf-8",
                                                 "Content-Length": str(len(body)),
                                                 "Cache-Control": "no-store"}), body)
        return connection.respond(404, "not found\n")

    def notify(self) -> None:
        """Push to every page now (from any thread): tiles were installed."""
        loop = self._loop
        if loop is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(self._wake_all)
            except RuntimeError:  # the loop closed meanwhile
                pass

    def _wake_all(self) -> None:
        for wakeup in self._wakeups:
            wakeup.set()

    async def _connection(self, ws: ServerConnection) -> None:
        cursor = _PageCursor(timing="timing=1" in ws.request.path.partition("?")[2])
        wakeup = asyncio.Event()
        self._wakeups.add(wakeup)
        try:
            # ends with the server: its close waits for every handler
            while not self._stop.is_set():
                wakeup.clear()  # before reading: a notify during the push is kept
                counter = self._state.counter
                if counter != cursor.counter:
                    cursor.counter = counter
                    tiles, sent_at = self._state.tiles_since(cursor.tiles_after), time.time()
                    if tiles:
                        await ws.send(tiles_frame(tiles))
                        cursor.tiles_after = max(t.changed for t in tiles)
                        if cursor.timing:
                            await ws.send(json.dumps({"type": "tile_timing", "tile_timing": [
                                [t.tx, t.ty, t.version % 2**31, t.taken_at, t.installed_at,
                                 sent_at] for t in tiles]}))
                    if time.monotonic() >= cursor.state_due:
                        cursor.state_due = time.monotonic() + PUSH_PERIOD_S
                        await ws.send(json.dumps(state_message(self._state, cursor)))
                    else:
                        cursor.counter = -1  # the state is still to send: look again
                try:
                    await asyncio.wait_for(
                        wakeup.wait(),
                        max(0.0, min(PUSH_PERIOD_S, cursor.state_due - time.monotonic()))
                        if cursor.counter == -1 else PUSH_PERIOD_S)
                except TimeoutError:
                    pass
        except ConnectionClosed:
            return
        finally:
            self._wakeups.discard(wakeup)

    def close(self) -> None:
        alive = self._thread is not None and self._thread.is_alive()
        if alive and self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        if self._thread is not None:
            self._thread.join(10.0)
