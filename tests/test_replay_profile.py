"""bench.logs' stage profile of a serial replay runs (its warm-up call matched warm_up's
signature only after session 9: it used to raise TypeError before its first scan)."""

from conftest import dataset_file

from mrmap.deploy.replay import ReplayOptions
from mrmap.deploy.replay_profile import profile_serial_replay


def test_the_stage_profile_of_a_serial_replay_runs():
    log = dataset_file("intel", "intel.recon.clf.gz")
    profile = profile_serial_replay(ReplayOptions(log=log, serial=True, max_scans=40,
                                                  progress=False, loop_closure=False))
    assert profile["scans"] == 40 and profile["registrations"] >= 1
    assert profile["total_us"] > profile["register_us"] > 0
