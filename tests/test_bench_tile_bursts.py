"""bench.tile_bursts runs its subscriber processes, measures every variant's bursts on the
same links and ends them all: one JSON line with a figure per variant and burst."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration  # real processes / Zenoh sessions (pyproject markers)

ROOT = Path(__file__).resolve().parents[1]


def test_tile_bursts_reports_each_variant_and_leaves_no_process():
    out = subprocess.run([sys.executable, "-m", "bench.tile_bursts", "--tiles", "6",
                          "--subscribers", "1", "--bursts", "2", "--gap", "0.05"],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout.strip().splitlines()[-1])
    assert {"raw", "zlib1"} <= set(report["variants"])
    for name, fig in report["variants"].items():
        assert len(fig["burst_cpu_ms"]) == 2 and fig["max"] >= fig["p50"] > 0
        assert fig["bytes_per_tile"] < report["variants"]["raw"]["bytes_per_tile"] \
            or name == "raw"
    assert set(report["meets"]) == set(report["ratio_to_raw"]) == set(report["variants"]) - {"raw"}
    # only the subscribers this run started (another run of the bench may be up meanwhile)
    assert len(report["subscriber_pids"]) == 1
    assert [pid for pid in report["subscriber_pids"] if _is_tile_bursts_subscriber(pid)] == []


def _is_tile_bursts_subscriber(pid: int) -> bool:
    """pid is a running bench.tile_bursts subscriber (a reused pid is some other program)."""
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return False
    return b"bench.tile_bursts" in cmdline and b"--subscriber" in cmdline
