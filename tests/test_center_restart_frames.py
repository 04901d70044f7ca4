"""A center's restart after a shutdown that skipped its last re-render: the corrections it
recorded but never sent (center/shutdown.py skipped the job that carries them) must not count
when it restarts (center/corrections.py), or the rebuild would put the robot in a frame it
was never told of and its next correction would move the robot by that unsent frame.

The center's loop closer runs here on this thread (its loop thread's body, `_add` and
`_finish`), on the corridor loop driven once by a drifting robot, with the writer's side
(`install_due`) called on a map of its own; what it publishes is what a robot applies."""

import math

import numpy as np
import pytest
from loop_world import drifted, loop_path, loop_scans

from mrmap.center.corrections import CORRECTIONS_NAME, FrameBook
from mrmap.center.loop_closure_thread import CenterLoopCloser
from mrmap.mapping.config import RegisterConfig
from mrmap.mapping.grid import TileStore
from mrmap.mapping.loop_closure import LoopClosureConfig
from mrmap.protocol import se2
from mrmap.protocol.codec import decode
from mrmap.protocol.messages import Correction, Registration


class _Robot:
    """The agent's frame bookkeeping (robot_agent.corrections' rule): a correction one
    generation on is applied as its transform, one that skips generations through
    since_start; a resumed agent (since_start unknown) can only take the transform."""

    def __init__(self, resumed: bool = False):
        self.frame, self.since = 0, None if resumed else (0.0, 0.0, 0.0)
        self.correction = (0.0, 0.0, 0.0)  # frame 0 -> the frame it is in

    def apply(self, c: Correction) -> None:
        if c.generation <= self.frame:
            return
        step = c.transform if c.generation == self.frame + 1 or self.since is None \
            else se2.compose(c.since_start, se2.inverse(self.since))
        self.correction = se2.compose(step, self.correction)
        self.frame, self.since = c.generation, c.since_start


def _loop_closer(path, published: list) -> CenterLoopCloser:
    return CenterLoopCloser(LoopClosureConfig(), RegisterConfig(), TileStore().geometry,
                            math.inf, FrameBook(path),
                            lambda rid, payload: published.append(decode(payload)))


def _drive(loops: CenterLoopCloser, store: TileStore, robot: _Robot, published: list,
           estimate, scans) -> list[Registration]:
    """The robot registers each scan at its drifting estimate in the frame it is in, applying
    each correction as it comes; after its first correction no job is due any more (a
    re-render waits RENDER_MIN_PERIOD_S), so the corrections after it wait, recorded."""
    sent = []
    for k, (est, scan) in enumerate(zip(estimate, scans, strict=True)):
        for c in published:
            robot.apply(c)
        reg = Registration("r0", "boot1", k, float(scan.stamp),
                           se2.compose(robot.correction, tuple(est)), tuple(est), scan,
                           frame=robot.frame)
        sent.append(reg)
        loops.offer(reg)
        loops._inbox.get_nowait()  # taken by this thread, as the loop thread takes it
        loops._taken += 1
        loops._add(reg, live=True)
        loops.install_due(store)
        if published:
            loops._next_render = math.inf
    return sent


@pytest.mark.parametrize("resumed", [False, True])
def test_a_restart_after_a_skipped_last_rerender_follows_the_frame_the_robot_was_sent(
        tmp_path, resumed):
    rng = np.random.default_rng(7)
    truth = loop_path()
    estimate, scans = drifted(truth, 0.004, rng), loop_scans(truth, rng)
    path = tmp_path / CORRECTIONS_NAME
    published: list[Correction] = []
    loops = _loop_closer(path, published)
    robot = _Robot()
    regs = _drive(loops, TileStore(), robot, published, estimate, scans)
    for c in published:
        robot.apply(c)
    assert published, "the loop closed and a correction went out"
    # the shutdown (loop closer stopping): the last batch runs, its correction and the ones
    # waiting are recorded, and the re-render that would send them is skipped (_finish)
    loops._stop.set()
    update = loops.closer.finish()
    loops._optimized(update, live=True)
    loops.install_due(TileStore())  # nothing rendered: nothing more sent
    last_sent = published[-1].generation
    assert loops.frames.generation("r0") > last_sent  # recorded, never sent

    # the restarted center: the frames file says what the robot was sent, nothing more
    book = FrameBook(path)
    assert book.generation("r0") == last_sent
    assert book.since_start("r0") == pytest.approx(published[-1].since_start)
    assert FrameBook(path).generation("r0") == last_sent  # the rewritten file reads the same
    again: list[Correction] = []
    restarted = CenterLoopCloser(LoopClosureConfig(), RegisterConfig(), TileStore().geometry,
                                 math.inf, book,
                                 lambda rid, payload: again.append(decode(payload)))
    restarted.rebuild(regs)
    restarted.install_due(TileStore())
    assert again, "the rebuild sends the robot its correction"
    c = again[-1]
    assert c.generation == last_sent + 1  # the next one after the robot's frame
    agent = _Robot(resumed=resumed)  # a resumed agent knows its frame, not its since_start
    agent.frame, agent.correction = robot.frame, robot.correction
    if not resumed:
        agent.since = robot.since
    agent.apply(c)
    # the robot's newest pose moved by what it was sent is the rebuilt graph's pose of it
    newest = np.asarray(se2.compose(agent.correction, tuple(estimate[-1])))
    graph = restarted.closer.graph.poses()[-1]
    assert np.hypot(*(newest[:2] - graph[:2])) < 1e-6
    assert abs(se2.wrap_angle(newest[2] - graph[2])) < 1e-6
    assert FrameBook(path).generation("r0") == c.generation  # and it was marked sent


def test_one_sent_line_marks_every_robot_of_a_rerender_and_a_restart_counts_only_those(tmp_path):
    path = tmp_path / CORRECTIONS_NAME
    book = FrameBook(path)
    book.add("r0", (0.1, 0.0, 0.0), sent=False)
    book.add("r1", (0.0, 0.2, 0.0), sent=False)
    book.mark_sent({"r0": 1, "r1": 1})  # one re-render carried both: one line, one fsync
    book.add("r0", (0.3, 0.0, 0.0), sent=False)  # recorded, the center stopped first
    lines = path.read_text().splitlines()
    assert sum('"sent"' in line for line in lines) == 1
    restarted = FrameBook(path)
    assert restarted.generation("r0") == 1 and restarted.generation("r1") == 1
    assert restarted.since_start("r1") == pytest.approx((0.0, 0.2, 0.0))
