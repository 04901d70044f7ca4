"""Exactly-once accounting from the agents' and the center's JSON-lines records."""

import json

import pytest

from mrmap.deploy.netns.errors import NetnsError
from mrmap.deploy.netns.ledger import MissingLedgerError, Row, account, account_run, read_rows
from mrmap.deploy.netns.scenarios import SCENARIOS, format_table


def _rows(*specs):
    return [Row((robot, boot, seq), t) for robot, boot, seq, t in specs]


def test_counts_lost_duplicated_and_unknown():
    created = _rows(("r0", "b", 0, 1.0), ("r0", "b", 1, 2.0), ("r0", "b", 2, 3.0),
                    ("r1", "c", 0, 1.0), ("r0", "b", 1, 9.0))  # a repeated created record
    applied = _rows(("r0", "b", 0, 1.1), ("r0", "b", 1, 2.5), ("r0", "b", 1, 7.0),
                    ("r9", "x", 0, 1.0))
    acc = account(created, applied, heal_times=[5.0])
    assert (acc.created, acc.applied, acc.duplicated, acc.lost, acc.unknown) == (4, 2, 1, 2, 1)
    assert acc.recovery_s is None  # something was lost: it never recovered


def test_recovery_is_time_after_the_last_heal_until_the_backlog_is_applied():
    created = _rows(("r0", "b", 0, 1.0), ("r0", "b", 1, 4.0), ("r0", "b", 2, 11.0))
    applied = _rows(("r0", "b", 0, 1.2), ("r0", "b", 1, 12.5), ("r0", "b", 2, 11.2))
    acc = account(created, applied, heal_times=[3.0, 10.0])
    assert acc.lost == 0 and acc.duplicated == 0
    assert acc.recovery_s == pytest.approx(2.5)
    assert account(created, applied).recovery_s is None  # no heal, nothing to recover from


def _write(path, records, tail=""):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps(r) + "\n" for r in records) + tail)


def test_files_under_a_run_torn_tail_and_replayed_lines(tmp_path):
    _write(tmp_path / "robot0" / "registrations_created.jsonl",
           [{"robot": "r0", "boot": "b", "seq": s, "t": float(s)} for s in range(3)],
           tail='{"robot": "r0", "bo')  # kill -9 mid-line
    _write(tmp_path / "center" / "registrations_applied.jsonl",
           [{"robot": "r0", "boot": "b", "seq": s, "t": s + 0.5} for s in range(3)]
           + [{"robot": "r0", "boot": "b", "seq": 0, "t": 9.0, "replay": True}])
    acc = account_run(tmp_path)
    assert (acc.created, acc.applied, acc.duplicated, acc.lost) == (3, 3, 0, 0)


def test_malformed_line_names_file_and_line(tmp_path):
    path = tmp_path / "registrations_created.jsonl"
    path.write_text('{"robot": "r0", "boot": "b", "seq": 0, "t": 1}\n{"oops": 1}\n\n')
    with pytest.raises(NetnsError, match=r"registrations_created.jsonl:2"):
        read_rows([path])


def test_missing_files_say_what_is_expected(tmp_path):
    with pytest.raises(MissingLedgerError, match="registrations_created.*registrations_applied"):
        account_run(tmp_path)


def test_scenario_set_and_table():
    assert {"baseline", "partition-10s", "partition-60s", "loss-30pct", "cap-256kbit",
            "fleet-router-restart", "center-kill9", "agent-kill9", "all"} == set(SCENARIOS)
    for s in SCENARIOS.values():
        assert all(0 <= step.at_s < s.duration_s for step in s.steps), s.name
    table = format_table([{"scenario": "x", "created": 3, "applied": 3, "duplicated": 0,
                           "lost": 0, "recovery_s": 1.25, "avg_grid_distance_m": 0.0412}])
    header, rule, line = table.splitlines()
    assert header.split() == ["scenario", "created", "applied", "duplicated", "lost",
                              "recovery_s", "avg_grid_distance_m"]
    assert line.split() == ["x", "3", "3", "0", "0", "1.250", "0.041"]
