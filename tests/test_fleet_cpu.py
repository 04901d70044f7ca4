"""bench.fleet_cpu's accounting: threads by kind, a real child sampled from /proc, roles."""

import subprocess
import sys
import time

import pytest

from bench.fleet_cpu import FleetThreads, by_role, thread_kind

# busy for 0.4 s of CPU, then says so and idles (a thread is counted while alive through
# the window)
BUSY_CHILD = ("import time\nt = time.process_time()\nwhile time.process_time() - t < 0.4: pass\n"
              "print('busy', flush=True)\ntime.sleep(30)")


def test_threads_are_grouped_by_kind():
    assert thread_kind("python", is_main=True) == "main"
    assert thread_kind("python3", is_main=False) == "python"
    assert thread_kind("rx-3", is_main=False) == "rx"
    assert thread_kind("net-0", is_main=False) == "net"
    assert thread_kind("center-loops", is_main=False) == "center-loops"


def test_a_busy_child_shows_under_its_name_with_its_cpu():
    with FleetThreads(period_s=0.05) as sampler:
        t0 = time.time()
        child = subprocess.Popen([sys.executable, "-c", BUSY_CHILD], stdout=subprocess.PIPE,
                                 text=True)
        try:
            assert child.stdout.readline().strip() == "busy"
            busy_at = time.time()
            for _ in range(200):  # a snapshot read after the busy part (<= 20 s)
                if sampler.snapshots and sampler.snapshots[-1].at > busy_at:
                    break
                time.sleep(0.1)
            t1 = time.time()
        finally:
            child.kill()
            child.wait(10)
    window = sampler.window(t0, t1)
    mains = {name: row for name, row in window["threads"].items() if name.endswith("/main")
             and not name.startswith("bench/")}
    assert mains, window  # the child's main thread was seen
    assert max(row["cpu_percent"] for row in mains.values()) > 0.0


def test_roles_average_agents_and_keep_the_rest():
    threads = {"r0/main": {"cpu_percent": 4.0, "wait_percent": 1.0, "runs": 10,
                           "wait_ms_per_run": 0.1},
               "r1/main": {"cpu_percent": 6.0, "wait_percent": 3.0, "runs": 10,
                           "wait_ms_per_run": 0.3},
               "center/python": {"cpu_percent": 20.0, "wait_percent": 5.0, "runs": 4,
                                 "wait_ms_per_run": 2.0}}
    roles = by_role(threads)
    assert roles["agents"]["cpu_percent_each"] == 5.0
    assert roles["agents"]["cpu_percent"] == 10.0
    assert roles["agents"]["kinds"]["main"]["wait_ms_per_run"] == pytest.approx(0.2)
    assert roles["center"]["cpu_percent_each"] == 20.0


def test_a_wrapped_stage_counts_its_calls_cpu_wall_and_slow_calls():
    from bench.agent_stages import SLOW_CALL_S, _wrap

    class Stage:
        def work(self, wait_s):
            time.sleep(wait_s)
            return wait_s

    totals: dict = {}
    _wrap(Stage, "work", "stage.work", totals)
    start = time.perf_counter()
    assert Stage().work(0.0) == 0.0
    quick_wall_s = time.perf_counter() - start  # a preempted test may itself take longer
    Stage().work(2 * SLOW_CALL_S)
    calls, cpu_s, wall_s, longest_s, slow = totals["stage.work"]
    assert calls == 2 and slow in ({1} if quick_wall_s <= SLOW_CALL_S else {1, 2})
    assert longest_s >= 2 * SLOW_CALL_S and wall_s >= longest_s
    assert 0.0 <= cpu_s < wall_s  # sleeping is wall time, not CPU


def test_stage_files_sum_per_frame_handed_over(tmp_path):
    import json

    from bench.agent_stages import per_frame

    (tmp_path / "stages_r0.json").write_text(json.dumps(
        {"next_frame": [100, 0.05, 2.5, 0.03, 0], "tracker.step": [100, 0.02, 0.03, 0.004, 0]}))
    (tmp_path / "stages_r1.json").write_text(json.dumps(
        {"next_frame": [300, 0.15, 7.5, 0.02, 1], "tracker.step": [300, 0.06, 0.07, 0.02, 2]}))
    rows = per_frame(sorted(tmp_path.glob("stages_*.json")))
    assert rows["next_frame"]["calls_per_frame"] == 1.0
    assert rows["next_frame"]["cpu_us_per_frame"] == 500.0  # 0.2 s over 400 frames
    assert rows["tracker.step"]["cpu_us_per_frame"] == 200.0
    assert rows["tracker.step"]["max_ms"] == 20.0 and rows["tracker.step"]["slow_calls"] == 2
    assert list(rows) == ["next_frame", "tracker.step"]  # most CPU first


def test_a_thread_missing_from_the_last_snapshot_still_counts():
    from bench.fleet_cpu import Snapshot, ThreadSample

    sampler = FleetThreads(period_s=0.5)  # not entered: its snapshots are set by hand
    def snap(at, *rows):
        return Snapshot(at, {tid: ThreadSample(p, k, cpu, 0.0, 1) for tid, p, k, cpu in rows})
    sampler.snapshots = [snap(0.0, (1, "r0", "rx", 0.0), (2, "r1", "rx", 0.0)),
                         snap(5.0, (1, "r0", "rx", 0.5), (2, "r1", "rx", 0.5)),
                         snap(10.0, (1, "r0", "rx", 1.0))]  # r1's /proc unreadable here
    threads = sampler.window(0.0, 10.0)["threads"]
    assert threads["r0/rx"]["cpu_percent"] == 10.0
    assert threads["r1/rx"]["cpu_percent"] == 5.0  # seen up to 5 s: not left out
