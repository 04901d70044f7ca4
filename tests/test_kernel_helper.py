"""The cold demo's helper process compiles the simulated robots' kernels into numba's cache
while the demo's own process compiles the matcher's; a helper
that fails is said in one line and the demo compiles its part itself."""

import os
import subprocess
import sys

import pytest

from mrmap.deploy.demo_options import DemoOptions
from mrmap.deploy.kernel_helper import helper_argv, main
from mrmap.deploy.kernels import _helper_done


@pytest.mark.slow
@pytest.mark.integration
def test_the_helper_fills_numbas_cache_and_the_route_memo(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba"),
           "MRMAP_CACHE_DIR": str(tmp_path / "routes")}
    proc = subprocess.run(helper_argv(DemoOptions(robots=2, duration=5.0), False), env=env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    cached = {p.name.split("-")[0] for p in (tmp_path / "numba").rglob("*.nbi")}
    assert {"raycast._cast_rays", "replica._view_tiles_kernel"} <= cached
    # neither the matcher nor RegisterScan (the demo's and the center's parts)
    assert not any(name.startswith(("hector", "raster", "apply")) for name in cached)


def test_a_bad_spec_is_one_line_and_exit_1(capsys):
    assert main(["{}"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mrmap kernel_helper: KeyError")


def test_a_failed_helper_is_said_and_left_to_the_demo():
    lines = []
    helper = subprocess.Popen([sys.executable, "-c",
                               "import sys; print('no world here', file=sys.stderr); "
                               "sys.exit(1)"], stderr=subprocess.PIPE, text=True)
    assert _helper_done(helper, lines.append) is False
    assert lines == ["[demo] the simulation's kernels did not compile in a helper (no world "
                     "here); compiling them here"]
    ok = subprocess.Popen([sys.executable, "-c", "pass"], stderr=subprocess.PIPE, text=True)
    assert _helper_done(ok, lines.append) is True and len(lines) == 1
