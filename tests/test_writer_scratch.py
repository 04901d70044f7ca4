"""bench.writer_scratch: the center writer's path run on scratch state applies its stand-in
registrations, publishes their tiles and acks to nowhere and leaves no file behind."""

import tempfile
from pathlib import Path

from bench.writer_scratch import _POSES, warm_writer_path
from mrmap.center.config import CenterConfig


def test_the_scratch_writer_applies_everything_and_leaves_nothing():
    before = set(Path(tempfile.gettempdir()).glob("mrmap_writer_warm_*"))
    done = warm_writer_path(CenterConfig())
    assert done["applied"] == len(_POSES)
    assert done["tiles"] > len(_POSES)  # every stand-in scan allocated tiles of its own
    assert done["acks"] >= 3  # one batch at a time: each batch acked
    assert set(Path(tempfile.gettempdir()).glob("mrmap_writer_warm_*")) == before
