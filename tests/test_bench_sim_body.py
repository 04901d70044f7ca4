"""bench.sim_body: a child run gives its CPU per frame and a hash of its frames, the same
hash every run (what the before/after comparison's `same_frames` rests on)."""

import subprocess
import sys

from bench.checkouts import ROOT
from bench.sim_body import one_run


def test_a_run_is_measured_and_its_frames_hashed_the_same_every_time():
    a = one_run(ROOT, None, 2, "r1", 30)
    b = one_run(ROOT, None, 2, "r1", 30)
    assert a["cpu_us_per_frame"] > 0.0 and b["cpu_us_per_frame"] > 0.0
    assert a["frames_sha256"] == b["frames_sha256"]
    other = one_run(ROOT, None, 2, "r0", 30)  # another robot drives elsewhere
    assert other["frames_sha256"] != a["frames_sha256"]


def test_a_baseline_that_is_no_checkout_is_refused_in_one_line(tmp_path):
    out = subprocess.run([sys.executable, "-m", "bench.sim_body", "--baseline", str(tmp_path)],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0 and "not an mrmap checkout" in out.stderr
