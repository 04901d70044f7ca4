"""sim2d.normal_stream: a stream's normals taken from blocks are the values its own
standard_normal calls give, bit for bit, across block ends and for takes beyond a block."""

from __future__ import annotations

import numpy as np
import pytest

from mrmap.sim2d.normal_stream import NormalStream

SIZES = [3, 541, 1, 7, 16, 17, 40, 3, 3, 100, 2]  # takes straddling the block ends below


@pytest.mark.parametrize("block", [1, 16, 50, 541])
def test_array_takes_are_the_streams_own_draws(block):
    stream = NormalStream(np.random.default_rng([5, 6, 7]), block)
    plain = np.random.default_rng([5, 6, 7])
    for n in SIZES * 4:
        got = stream.array(n)
        assert got.shape == (n,) and got.dtype == np.float64
        assert got.tobytes() == plain.standard_normal(n).tobytes()


@pytest.mark.parametrize("block", [1, 3, 10, 768])
def test_float_takes_are_the_streams_own_draws_as_python_floats(block):
    stream = NormalStream(np.random.default_rng(11), block)
    plain = np.random.default_rng(11)
    for n in SIZES * 4:
        got = stream.floats(n)
        assert all(type(v) is float for v in got)
        assert got == plain.standard_normal(n).tolist()


def test_a_block_below_one_is_refused():
    with pytest.raises(ValueError, match="block"):
        NormalStream(np.random.default_rng(0), 0)
