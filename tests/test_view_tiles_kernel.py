"""The replica's view kernel in plain loops (robot_agent.replica._view_tiles_kernel, cheaper
to compile than numba's array min / max / sum / slice forms) gives exactly the tiles a
direct reading of its rule gives: every level's tiles holding an endpoint, dilated by the
margin, for any margin, a single endpoint and endpoints spread over negative tiles."""

import numpy as np
import pytest

from mrmap.mapping.grid import TileStore
from mrmap.robot_agent.replica import view_tiles


def _expected(geometry, pose, endpoints, margin):
    x, y, th = pose
    c, s = np.cos(th), np.sin(th)
    wx = x + c * endpoints[:, 0] - s * endpoints[:, 1]
    wy = y + s * endpoints[:, 0] + c * endpoints[:, 1]
    out = set()
    steps = range(-margin, margin + 1)
    for lv in range(geometry.levels):
        tx, ty = geometry.world_to_tile(lv, wx, wy)
        for a, b in zip(tx.tolist(), ty.tolist(), strict=True):
            out |= {(lv, a + da, b + db) for da in steps for db in steps}
    return out


@pytest.mark.parametrize("margin", [0, 1, 2, 3])
@pytest.mark.parametrize("seed", [0, 1])
def test_the_view_is_every_endpoints_tile_dilated_by_the_margin(margin, seed):
    geometry = TileStore().geometry
    rng = np.random.default_rng(seed)
    endpoints = rng.uniform(-25.0, 25.0, size=(int(rng.integers(50, 400)), 2))
    pose = tuple(rng.uniform(-30.0, 30.0, 2)) + (float(rng.uniform(-3.1, 3.1)),)
    assert view_tiles(geometry, pose, endpoints, margin) == _expected(geometry, pose,
                                                                      endpoints, margin)


def test_one_endpoint_is_its_tiles_and_their_neighbours():
    geometry = TileStore().geometry
    endpoints = np.array([[-0.01, 7.3]])
    pose = (-1.0, -2.0, 0.2)
    got = view_tiles(geometry, pose, endpoints, 1)
    assert got == _expected(geometry, pose, endpoints, 1)
    assert len(got) == 9 * geometry.levels
