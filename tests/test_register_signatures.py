"""RegisterScan compiles each of its kernels once: one signature per kernel, whatever form a
scan's ranges come in (a decoded scan's read-only view or a writable array) and without
specialisations for literal arguments. Why: every extra signature is a whole compile more
on a fresh clone's first `mrmap demo` (docs/results.md, "cold start")."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from mrmap.mapping.config import RegisterConfig
from mrmap.mapping.grid import TileGeometry, TileStore
from mrmap.mapping.register import raster, register_scan, register_scans
from mrmap.mapping.warm_up import stand_in_scan, writable
from mrmap.protocol.codec import decode, encode
from mrmap.protocol.messages import Scan

ROOT = Path(__file__).resolve().parents[1]


def _store() -> TileStore:
    return TileStore(TileGeometry(0.05, 3, 64))


def test_a_read_only_scan_runs_the_writable_kernel_and_maps_the_same():
    scan = stand_in_scan()
    decoded = decode(encode(scan), expected_type=Scan)
    assert not decoded.ranges.flags.writeable  # the form the center's tiles and links carry
    a, b = _store(), _store()
    register_scan(a, (0.3, -0.2, 0.4), decoded, RegisterConfig())
    register_scan(b, (0.3, -0.2, 0.4), writable(scan), RegisterConfig())
    register_scans(a, [(0.1, 0.0, 0.0)], [decoded], RegisterConfig())
    register_scans(b, [(0.1, 0.0, 0.0)], [writable(scan)], RegisterConfig())
    for sig in raster._raster_scan.signatures:
        assert sig[3].mutable, f"_raster_scan has a read-only ranges signature: {sig}"
    assert not decoded.ranges.flags.writeable  # the caller's scan is left as it was
    for ga, gb in zip(a.levels, b.levels, strict=True):
        assert ga.n == gb.n > 0
        for tx, ty, sa in ga.tiles():
            sb = gb.slot(tx, ty)
            assert sb >= 0
            np.testing.assert_array_equal(ga.logodds[sa], gb.logodds[sb])
            np.testing.assert_array_equal(ga.prob[sa], gb.prob[sb])


_COMPILE_ALL = textwrap.dedent("""
    import json
    from numba.core import event
    from mrmap.mapping.config import MappingConfig
    from mrmap.mapping.warm_up import stand_in_scan, warm_kernels

    sigs = []

    class Listener(event.Listener):
        def on_start(self, ev):
            d = ev.data["dispatcher"]
            if d.py_func.__module__.startswith("mrmap.mapping.register"):
                sigs.append([d.py_func.__qualname__, [str(a) for a in ev.data["args"]]])

        def on_end(self, ev):
            pass

    with event.install_listener("numba:compile", Listener()):
        warm_kernels(MappingConfig(), stand_in_scan())  # both forms, one scan and a batch
    print(json.dumps(sigs))
""")


@pytest.mark.slow
def test_from_an_empty_cache_every_register_kernel_compiles_one_signature(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    out = subprocess.run([sys.executable, "-c", _COMPILE_ALL], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=1200)
    assert out.returncode == 0, out.stderr[-2000:]
    sigs = json.loads(out.stdout.strip().splitlines()[-1])
    names = [name for name, _ in sigs]
    assert "_raster_scan" in names and "_raster_batch" in names and "_fill_free" in names
    twice = sorted({n for n in names if names.count(n) > 1})
    assert twice == [], f"compiled more than once: {twice}: {sigs}"
    literal = [(n, a) for n, a in sigs if any("Literal" in t for t in a)]
    assert literal == [], f"specialised on a literal argument: {literal}"
