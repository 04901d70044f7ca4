"""RegisterScan and the grid guard themselves (issue 18): a pose or tile the grid cannot hold
is a MappingError naming it, never a segfault, a MemoryError or a swapping machine; a batch
that fails at scan k has written scans 0..k-1 and nothing else; after a failure the next
scans register as on a store that never saw the failed one."""

import json
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mrmap.mapping.errors import MappingError
from mrmap.mapping.grid import LevelGrid, TileStore
from mrmap.mapping.register import RegisterError, register_scan, register_scans
from mrmap.protocol.codec import decode, encode
from mrmap.protocol.errors import DecodeError
from mrmap.protocol.geometry import TileGeometry
from mrmap.protocol.messages import Scan

_FAR_POSES = """
import json
import numpy as np
from mrmap.mapping.grid import TileStore
from mrmap.mapping.register import RegisterError, register_scans, scan_raster, _register_one
from mrmap.protocol.geometry import TileGeometry
from mrmap.protocol.messages import Scan

scan = Scan(0.0, -2.0, 4.0 / 540, 0.1, 30.0, np.full(541, 2.0, dtype=np.float32))
out = {}
for name, pose in [("huge", (1e300, 0.0, 0.0)), ("far_corner", (1e6, 1e6, 0.0)),
                   ("far_axis", (1e9, 0.0, 0.0))]:
    store = TileStore(TileGeometry())
    register_scans(store, [(0.0, 0.0, 0.0)], [scan])
    before = store.all_tiles()
    try:
        register_scans(store, [pose], [scan])
        out[name] = "applied"
    except RegisterError as e:
        out[name] = [e.index, store.all_tiles() == before, str(e)]
# the kernel's own guard, without register_scans' check in front of it
store = TileStore(TileGeometry())
raster = scan_raster(store)
raster.beams(scan)
raster.use_params(__import__("mrmap.mapping.register", fromlist=["x"]).DEFAULT_PARAMS, None)
try:
    _register_one(store, raster, 1e300, 0.0, 0.0, np.ascontiguousarray(scan.ranges), 0.1, 30.0)
    out["kernel"] = "applied"
except Exception as e:
    out["kernel"] = [type(e).__name__, store.all_tiles() == []]
print(json.dumps(out))
"""


def _scan(n=91, r=2.0, fov=3.0):
    return Scan(0.0, -fov / 2, fov / (n - 1), 0.1, 30.0, np.full(n, r, dtype=np.float32))


def _snapshot(store: TileStore) -> dict:
    return {t: (store.tile(*t)[0].tobytes(), store.tile(*t)[1]) for t in store.all_tiles()}


def test_poses_beyond_the_grid_are_refused_not_a_crash():
    # in a child: on the code before issue 18 the first one was a SIGSEGV (exit 139) and
    # the last one asked for 23 GiB
    proc = subprocess.run([sys.executable, "-c", _FAR_POSES], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    for name in ("huge", "far_corner", "far_axis"):
        index, unchanged, text = out[name]
        assert index == 0 and unchanged, out
        assert len(text) < 300
    assert out["kernel"] == ["MappingError", True]


def test_the_tile_index_refuses_a_growth_beyond_its_limit_and_stays_as_it_was():
    grid = LevelGrid(64, 0.05, max_index_entries=400)
    grid.ensure_one(0, 0)
    index, origin = grid.index.copy(), (grid.tx0, grid.ty0)
    with pytest.raises(MappingError, match="index entries"):
        grid.ensure_one(1000, 0)
    with pytest.raises(MappingError, match="index entries"):
        grid.ensure([1, 500], [1, 500])
    assert np.array_equal(grid.index, index) and (grid.tx0, grid.ty0) == origin
    assert grid.n == 1
    assert grid.ensure_one(3, 3) == 1  # within the limit it still grows


def test_a_batch_failing_at_scan_k_wrote_scans_before_it_only_and_the_next_ones_are_exact():
    scans = [_scan(), _scan(r=3.0), _scan(r=1.5), _scan(r=2.5)]
    far = (2000.0, 0.0, 0.0)  # within the kernel's reach, beyond the small index limit
    poses = [(0.0, 0.0, 0.0), (0.2, 0.1, 0.3), far, (0.4, 0.0, -0.2)]
    store = TileStore(TileGeometry())
    for grid in store.levels:
        grid.max_index_entries = 2000
    with pytest.raises(RegisterError) as err:
        register_scans(store, poses, scans)
    assert err.value.index == 2
    expected = TileStore(TileGeometry())
    register_scans(expected, poses[:2], scans[:2])
    assert _snapshot(store) == _snapshot(expected)
    assert store.map_version == expected.map_version
    # the failed scan's masks must not leak into the next one
    register_scans(store, poses[3:], scans[3:])
    register_scans(expected, poses[3:], scans[3:])
    assert _snapshot(store) == _snapshot(expected)
    # the single-scan path refuses the same way
    with pytest.raises(RegisterError) as err:
        register_scan(store, far, scans[2])
    assert err.value.index == 0 and _snapshot(store) == _snapshot(expected)


def test_a_scan_too_wide_for_the_scratch_masks_is_refused():
    from mrmap.mapping.config import RegisterConfig

    params = RegisterConfig(usable_range=1e6, max_range_clear=1e6)
    scan = Scan(0.0, -1.0, 0.5, 0.0, 1e6, np.array([1e5, 9e5, 1e5, 5e5, 1e5], np.float32))
    store = TileStore(TileGeometry())
    with pytest.raises(RegisterError, match="spanning"):
        register_scans(store, [(0.0, 0.0, 0.0)], [scan], params)
    assert store.all_tiles() == []


_F32_MAX = float(np.finfo(np.float32).max)
_finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
_coordinate = st.one_of(st.floats(-50.0, 50.0), _finite, st.sampled_from([1e6, -1e9, 1e300]))


@st.composite
def _codec_scans(draw):
    """Scans as the codec accepts them (anything finite it lets through), round-tripped."""
    n = draw(st.integers(1, 64))
    inc = draw(st.floats(1e-6, 6.283185 / max(n - 1, 1)))
    range_min = draw(st.floats(0.0, 5.0))
    range_max = range_min + draw(st.floats(1e-3, 1e6))
    ranges = draw(st.lists(st.floats(0.0, _F32_MAX, width=32), min_size=n, max_size=n))
    scan = Scan(draw(_finite), draw(st.floats(-12.5, 12.5)), inc, range_min, range_max,
                np.array(ranges, dtype=np.float32))
    try:
        return decode(encode(scan), expected_type=Scan)
    except DecodeError:
        return None


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(x=_coordinate, y=_coordinate, theta=_finite, scan=_codec_scans())
def test_any_codec_scan_at_any_finite_pose_registers_or_is_refused_with_the_store_unchanged(
        x, y, theta, scan):
    if scan is None:
        return
    store = TileStore(TileGeometry())
    for grid in store.levels:
        grid.max_index_entries = 1 << 16  # the guard's logic, with cheap allocations
    register_scans(store, [(0.0, 0.0, 0.0)], [_scan()])
    before = _snapshot(store)
    try:
        register_scans(store, [(x, y, theta)], [scan])
    except RegisterError:
        assert _snapshot(store) == before
