"""A cold center (numba's cache empty) answers SIGTERM while it compiles RegisterScan: its
warm-up runs on a thread of its own (center.warm_thread), so the main thread runs the
handler and the center exits cleanly long before the compile would have ended. Before, it
compiled to the end first (the lead needed SIGKILL)."""

import os
import signal
import subprocess
import time

import pytest

from mrmap.center.config import CenterConfig, RobotEntry
from mrmap.deploy.distributed import center_argv, free_port

pytestmark = [pytest.mark.slow, pytest.mark.integration]


def test_a_cold_center_exits_on_sigterm_in_the_middle_of_its_compile(tmp_path):
    cache = tmp_path / "numba"
    cfg = CenterConfig(robots=(RobotEntry("r0", (0.0, 0.0, 0.0)),), out_dir=tmp_path / "c")
    toml = tmp_path / "center.toml"
    toml.write_text(cfg.to_toml())
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    proc = subprocess.Popen(center_argv(toml, free_port()), env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300
        # RegisterScan's first small kernels are saved: its compile is under way
        while not list(cache.rglob("*.nbi")) and time.monotonic() < deadline:
            assert proc.poll() is None, proc.stderr.read()[-2000:]
            time.sleep(0.05)
        assert list(cache.rglob("*.nbi")), "the center never started compiling"
        proc.send_signal(signal.SIGTERM)
        _out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err[-2000:]
    saved = {p.name.split("-")[0] for p in cache.rglob("*.nbi")}
    # it left before the batch kernel, the last of RegisterScan's ~15 CPU s, was compiled
    assert "raster._raster_batch" not in saved, sorted(saved)
    assert "Traceback" not in err, err[-2000:]
