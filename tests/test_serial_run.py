"""mapping.serial_run: a robot's consecutive scans in one compiled call give what
SerialMapper.process gives scan by scan, bit for bit (poses, counters, tracker state, every
level's cells, versions and dirty tiles), through tile allocation, a grown raster scratch,
interleaved robots and a prediction that is not finite."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import mrmap.mapping.serial_run as serial_run
from mrmap.mapping.config import MappingConfig
from mrmap.mapping.grid import TileStore
from mrmap.mapping.matching import MatcherKind
from mrmap.mapping.pipeline import SerialMapper
from mrmap.mapping.presets import real_logs
from mrmap.mapping.register import ScanRaster
from mrmap.mapping.serial_run import process_in_order
from mrmap.protocol.carmen import read_carmen
from mrmap.protocol.geometry import TileGeometry

EXCERPT = Path(__file__).parent / "data" / "intel_excerpt.clf.gz"  # intel's first 400 scans


@pytest.fixture(scope="module")
def excerpt():
    log = read_carmen(EXCERPT, max_range=30.0)
    return log.scans[:300], np.array(log.scan_odom[:300])


def _mapper(initial: dict, config: MappingConfig, small_scratch: bool = False):
    g = config.grid
    store = TileStore(TileGeometry(g.resolution, g.levels, g.tile_size))
    if small_scratch:  # too small for any scan: the first registration must grow it
        store.scratch["register"] = ScanRaster(g.levels, g.tile_size, mask_cells=256,
                                               rows=8, crossings=16, tiles=2)
    return SerialMapper(store, initial, MatcherKind.HECTOR, True, config)


def _scan_by_scan(mapper, scans, odoms, items):
    for rid, k in items:
        mapper.process(rid, scans[k], tuple(float(v) for v in odoms[k]))


def _in_runs(mapper, scans, odoms, items, chunk=64):
    for c in range(0, len(items), chunk):
        process_in_order(mapper, scans, odoms, items[c:c + chunk])


def _assert_same(a: SerialMapper, b: SerialMapper) -> None:
    for rid in a.robot_ids:
        sa, pa = a.trajectory(rid)
        sb, pb = b.trajectory(rid)
        assert np.array_equal(sa, sb) and np.array_equal(pa, pb), rid
        assert a.counters[rid] == b.counters[rid]
        ta, tb = a.tracker(rid), b.tracker(rid)
        assert (ta.pose, ta._previous, ta._odom, ta.gate.last_registered, ta.rescued,
                ta.slides_refused) == (tb.pose, tb._previous, tb._odom,
                                       tb.gate.last_registered, tb.rescued, tb.slides_refused)
    assert a.store.map_version == b.store.map_version
    for ga, gb in zip(a.store.levels, b.store.levels, strict=True):
        assert ga.layout == gb.layout
        for name in ("index", "logodds", "prob", "versions", "dirty"):
            assert np.array_equal(getattr(ga, name), getattr(gb, name)), name


@pytest.mark.parametrize("gate", [(0.1, 0.05), (0.4, 0.9)])
def test_one_robot_runs_equal_scan_by_scan(excerpt, gate, monkeypatch):
    scans, odoms = excerpt
    config = real_logs(gate=gate)
    items = [("r0", k) for k in range(len(scans))]
    initial = {"r0": tuple(odoms[0])}
    a = _mapper(initial, config)
    _scan_by_scan(a, scans, odoms, items)
    finished = []
    real_finish = serial_run._finish_registration
    monkeypatch.setattr(serial_run, "_finish_registration",
                        lambda *args: finished.append(args[-1]) or real_finish(*args))
    b = _mapper(initial, config)
    _in_runs(b, scans, odoms, items)
    _assert_same(a, b)
    assert a.counters["r0"].registered >= 5
    assert finished, "no registration needed tiles allocated: the hand-back is untested"


def test_grown_scratch_and_interleaved_robots(excerpt):
    """Two robots on one map, handed in in blocks of 1-12 scans (runs shorter than MIN_RUN
    go scan by scan), with a raster scratch too small for the first scan."""
    scans, odoms = excerpt
    config = real_logs()
    rng = np.random.default_rng(3)
    items, k = [], {"r0": 0, "r1": 150}
    while k["r0"] < 150 or k["r1"] < 300:
        rid = "r0" if (k["r1"] >= 300 or (k["r0"] < 150 and rng.random() < 0.5)) else "r1"
        stop = 150 if rid == "r0" else 300
        n = int(rng.integers(1, 13))
        items += [(rid, j) for j in range(k[rid], min(stop, k[rid] + n))]
        k[rid] = min(stop, k[rid] + n)
    initial = {"r0": tuple(odoms[0]), "r1": tuple(odoms[150])}
    a = _mapper(initial, config, small_scratch=True)
    _scan_by_scan(a, scans, odoms, items)
    b = _mapper(initial, config, small_scratch=True)
    _in_runs(b, scans, odoms, items)
    _assert_same(a, b)
    assert b.store.scratch["register"].mask_cells > 256  # it grew


def test_prediction_not_finite_raises_as_scan_by_scan(excerpt):
    scans, odoms = excerpt
    config = real_logs()
    odoms = odoms[:60].copy()
    odoms[40] = (np.inf, 0.0, 0.0)
    items = [("r0", k) for k in range(60)]
    errors = []
    mappers = []
    for run in (_scan_by_scan, _in_runs):
        m = _mapper({"r0": tuple(odoms[0])}, config)
        with pytest.raises(Exception) as caught:
            run(m, scans, odoms, items)
        errors.append((type(caught.value), str(caught.value)))
        mappers.append(m)
    assert errors[0] == errors[1]
    assert len(mappers[1].trajectory("r0")[0]) == 40
    _assert_same(*mappers)
