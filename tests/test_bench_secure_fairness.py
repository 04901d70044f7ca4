"""What makes bench.latency --secure and bench.capacity --secure fair to both modes: the
latency's steady state (registrations captured after every agent is up) and the capacity
flood's fixed number of registrations (the same work for both modes' centers)."""

import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # `bench` is in the repo root

from bench.capacity import _registrations, publish_paced  # noqa: E402
from bench.latency_secure import (  # noqa: E402
    SETTLE_S,
    _agent_samples,
    _agent_samples_first_out,
)


def _agent(folder: Path, robot: str, rows: list[list[float]]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"agent_{robot}.json").write_text(json.dumps(
        {"robot_id": robot, "registration_timeline": rows,
         "latency_samples_ms": [(r[3] - r[1]) * 1e3 for r in rows]}))


def test_steady_state_starts_settle_s_after_the_last_agents_first_ack(tmp_path):
    # r0 (the lead) captures from t=100 s, every 0.25 s; r1's first ack comes at 104.01 s
    r0 = [[k, 100.0 + 0.25 * k, 100.0 + 0.25 * k, 100.0 + 0.25 * k + 0.2] for k in range(40)]
    r1 = [[k, 103.9 + 0.25 * k, 103.9 + 0.25 * k, 104.0 + 0.25 * k + 0.01]
          for k in range(20)]
    _agent(tmp_path / "agents", "r0", r0)
    _agent(tmp_path / "agents", "r1", r1)
    steady = _agent_samples(tmp_path)
    steady_from = r1[0][3] + SETTLE_S  # r1 is up last
    expected = [(r[3] - r[1]) * 1e3 for r in r0 + r1 if r[1] >= steady_from]
    assert sorted(steady) == sorted(expected)
    assert 0 < len(steady) < len(r0) + len(r1)
    # the earlier figure leaves only each agent's first five out: the lead's start-up is in
    assert len(_agent_samples_first_out(tmp_path)) == len(r0) + len(r1) - 10


def test_a_run_without_timelines_has_no_samples(tmp_path):
    (tmp_path / "agents").mkdir()
    assert _agent_samples(tmp_path) == []


class _Collect:
    def __init__(self):
        self.payloads = []

    def put(self, payload):
        self.payloads.append(payload)


def _recording(beams: int = 11, scans: int = 30) -> dict:
    ranges = np.full((scans, beams), 3.0, dtype=np.float32)
    poses = np.zeros((scans, 3))
    return {"robot_ids": np.array(["r0", "r1"]), "r0/ranges": ranges, "r0/truth": poses,
            "r0/odom": poses, "r1/ranges": ranges, "r1/truth": poses, "r1/odom": poses,
            "angle_min": -1.0, "angle_increment": 0.2, "range_min": 0.1, "range_max": 30.0}


def test_the_flood_stops_at_its_count_in_whole_ticks():
    rec = _recording()
    pubs = [_Collect() for _ in range(3)]
    gens = [_registrations(rec, k, "boot") for k in range(3)]
    # 10 asked of 3 publishers: 4 ticks of 3, long before the 60 s would end it
    assert publish_paced(pubs, gens, 60.0, None, time.monotonic(), max_count=10) == 12
    assert [len(p.payloads) for p in pubs] == [4, 4, 4]
    # without a count the flood runs for its seconds: at 200 ticks/s, 0.05 s is at most 11
    n = publish_paced([_Collect()], [_registrations(rec, 0, "boot")], 0.05, 200.0,
                      time.monotonic())
    assert 1 <= n <= 11


def test_order_split_cancels_a_slower_first_run():
    from bench.secure_pairs import order_split

    # no cost at all, but the first run of every pair is 1.5x slower: the per-pair ratios
    # swing 1.5 / (1 / 1.5) by order, their balanced mean is 1
    secure_first = [False, True, False, True, False]
    plain = [150.0 if not first else 100.0 for first in secure_first]
    secure = [100.0 if not first else 150.0 for first in secure_first]
    split = order_split(plain, secure, secure_first)
    assert split["plain_first"]["median"] == round(1 / 1.5, 3)
    assert split["secure_first"]["median"] == 1.5
    assert abs(split["balanced"] - 1.0) < 1e-3
    # a real 30 % cost shows through it
    costly = order_split(plain, [1.3 * s for s in secure], secure_first)
    assert abs(costly["balanced"] - 1.3) < 1e-2
    # one side missing: no balanced figure
    assert order_split([10.0], [12.0], [False])["balanced"] is None
