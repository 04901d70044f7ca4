"""A re-render job's catch-up (center/loop_closure_thread.py): the registrations the writer
applied while the loop thread rendered are drawn into the job by the loop thread
(`_caught_up`), the writer draws only those applied after that at install; the map it
installs is the same, bit for bit, as when the writer drew them all itself."""

import math

import numpy as np

from mrmap.center.corrections import FrameBook
from mrmap.center.loop_closure_thread import CenterLoopCloser, RenderJob, _with_late
from mrmap.mapping.config import RegisterConfig
from mrmap.mapping.grid import TileStore
from mrmap.mapping.loop_closure import LoopClosureConfig
from mrmap.mapping.register import register_scans
from mrmap.mapping.rerender import render_moved, scan_box
from mrmap.protocol.messages import Registration, Scan

PARAMS = RegisterConfig()


def _scan(k: int) -> Scan:
    ranges = np.full(91, 2.0 + 0.1 * (k % 3), dtype=np.float32)
    ranges[::7] = 30.0  # some no-hit beams (>= range_max): cleared to max_range_clear
    return Scan(float(k), -math.pi / 2, math.pi / 90, 0.1, 30.0, ranges)


def _reg(seq: int) -> Registration:
    pose = (0.3 * seq, 0.1 * seq, 0.05 * seq)
    return Registration("r0", "b1", seq, float(seq), pose, pose, _scan(seq))


def _loop_closer() -> CenterLoopCloser:
    return CenterLoopCloser(LoopClosureConfig(), PARAMS, TileStore().geometry, math.inf,
                            FrameBook(None))


def _job_batch(regs):
    """A re-render of the first two registrations' scans, one moved by 0.2 m."""
    geometry = TileStore().geometry
    scans = [r.scan for r in regs]
    boxes = np.array([scan_box(s, math.inf, PARAMS.max_range_clear) for s in scans])
    poses = np.array([r.pose for r in regs], dtype=np.float64)
    old = poses[[1]].copy()
    poses[1, 0] += 0.2
    return render_moved(geometry, scans, boxes, poses, np.array([1]), old, PARAMS)


def _map_with_all(regs) -> TileStore:
    store = TileStore()
    register_scans(store, [r.pose for r in regs], [r.scan for r in regs], PARAMS)
    return store


def _tiles(store: TileStore) -> dict:
    return {t: store.tile(*t)[0].copy() for t in store.all_tiles()}


def test_late_registrations_drawn_in_two_parts_equal_one():
    regs = [_reg(k) for k in range(8)]
    batch = _job_batch(regs[:2])
    geometry = TileStore().geometry
    once = _with_late(geometry, batch, regs[2:], PARAMS)
    twice = _with_late(geometry, _with_late(geometry, batch, regs[2:5], PARAMS), regs[5:],
                       PARAMS)
    assert once.tiles.keys() == twice.tiles.keys()
    written = 0
    for key, data in once.tiles.items():
        other = twice.tiles[key]
        assert (data is None) == (other is None), key
        if data is not None:
            assert np.array_equal(data, other), key
            written += 1
    assert written > 0  # the late scans reach the job's tiles


def test_the_loop_thread_catches_up_and_the_writer_draws_only_the_rest():
    regs = [_reg(k) for k in range(8)]
    batch = _job_batch(regs[:2])

    # today's split: the loop thread took 2, the writer offered 6 more before installing
    old = _loop_closer()
    old_store = _map_with_all(regs)
    for reg in regs:
        old.offer(reg)
    old._jobs.put(RenderJob(batch, 2))
    old.install_due(old_store)
    assert old.late_on_writer == 6

    # caught up after the render (5 offered by then), 3 more offered before the install
    new = _loop_closer()
    new_store = _map_with_all(regs)
    new._taken = 2
    for reg in regs[:5]:
        new.offer(reg)
    caught, upto = new._caught_up(batch)
    assert upto == 5 and new.caught_up == 3
    for reg in regs[5:]:
        new.offer(reg)
    new._jobs.put(RenderJob(caught, upto))
    new.install_due(new_store)
    assert new.late_on_writer == 3  # the writer redrew only the ones after the catch-up

    old_tiles, new_tiles = _tiles(old_store), _tiles(new_store)
    assert old_tiles.keys() == new_tiles.keys()
    for key, data in old_tiles.items():
        assert np.array_equal(data, new_tiles[key]), key
    assert new_store.map_version == old_store.map_version
