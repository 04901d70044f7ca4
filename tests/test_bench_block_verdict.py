"""bench.latency --secure --concurrent --phased: the blocks' plan (phase sign and start order
balanced per mode), the verdict over blocks on synthetic block figures (met, missed,
undecided by the A/A pair), a phase bias as large as the target cancelled by the design,
the blocks' samples from real folders' files and several runs pooled."""

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # `bench` is in the repo root

from bench.block_verdict import (  # noqa: E402
    MIN_BLOCKS_PER_SIGN,
    PHASE_CYCLE,
    aa_tight,
    block_plan,
    block_ratios,
    blocks_summary,
    decide,
    fleet_starts,
)
from bench.latency_phased import block_samples, steady_from, verdicts  # noqa: E402
from bench.latency_phased import main as phased_main  # noqa: E402

OTHERS = ("tcp_twin", "secure")


def _blocks(mode: str, cost: float, phase_bias: float, noise: float, count: int,
            seed: int) -> list[dict]:
    """count blocks of `mode` in the plan's order: ratio = cost x phase_bias^sign x noise
    (the fleet behind, sign +1, slower by phase_bias), p50 alike."""
    rng = np.random.default_rng(seed)
    rows = []
    for j in range(count):
        sign, other_first = PHASE_CYCLE[j % len(PHASE_CYCLE)]
        ratio = cost * phase_bias ** sign * math.exp(rng.normal(0.0, noise))
        figure = {"plain_ms": 20.0, "other_ms": 20.0 * ratio, "ratio": ratio}
        rows.append({"mode": mode, "offset_sign": sign, "other_first": other_first,
                     "p99": figure, "p50": figure})
    return rows


def test_each_modes_blocks_go_through_every_sign_and_start_order():
    plans = [block_plan(k, OTHERS) for k in range(16)]
    assert [p["mode"] for p in plans[:4]] == ["tcp_twin", "secure", "tcp_twin", "secure"]
    for mode in OTHERS:
        cells = [(p["offset_sign"], p["other_first"]) for p in plans if p["mode"] == mode]
        assert len(cells) == 8
        assert sorted(cells[:4]) == sorted(PHASE_CYCLE)  # one whole cycle every 4 blocks
        assert sum(s > 0 for s, _ in cells) == sum(f for _, f in cells) == 4


def test_a_fleets_lidars_are_spread_over_a_period_and_shifted_by_the_offset():
    assert fleet_starts(100.0, 3, 0.025) == pytest.approx([100.0, 100.0 + 0.025 / 3,
                                                           100.0 + 0.05 / 3], abs=1e-9)
    assert fleet_starts(100.0, 3, 0.025, -0.003) == pytest.approx(
        [v - 0.003 for v in fleet_starts(100.0, 3, 0.025)])


def test_a_phase_bias_as_large_as_the_target_cancels_in_the_design():
    # the fleet behind is 12 % slower (the session-13 A/A's size): one sign alone says so,
    # the design's geometric mean and its interval stay at 1
    aa = _blocks("tcp_twin", 1.0, 1.12, 0.02, 8, seed=1)
    summary = blocks_summary(aa, "tcp_twin")
    assert summary["geomean_by_sign"]["+"] == pytest.approx(1.12, rel=0.03)
    assert summary["geomean_by_sign"]["-"] == pytest.approx(1 / 1.12, rel=0.03)
    assert summary["geomean"] == pytest.approx(1.0, abs=0.02)
    lo, hi = summary["interval"]
    assert 0.95 < lo <= 1.0 <= hi < 1.05
    assert aa_tight(summary)[0]
    # the same bias with every block of one sign: far outside what an A/A pair allows
    one_sided = [dict(b, offset_sign=+1) for b in aa if b["offset_sign"] > 0] * 2
    assert blocks_summary(one_sided, "tcp_twin")["interval"] is None  # no "-" blocks


def test_met_with_no_cost_missed_with_one_when_the_aa_pair_is_tight():
    aa = _blocks("tcp_twin", 1.0, 1.10, 0.03, 8, seed=2)
    met = verdicts(aa + _blocks("secure", 1.01, 1.10, 0.03, 8, seed=3), ["tcp", *OTHERS])
    assert met["decided"]["secure"]["aa_tight"]
    assert met["within_target"] == "met"
    assert met["summary"]["secure"]["p99"]["interval"][1] <= 1.10
    missed = verdicts(aa + _blocks("secure", 1.40, 1.10, 0.03, 8, seed=3), ["tcp", *OTHERS])
    assert missed["within_target"] == "missed"
    assert missed["summary"]["secure"]["p99"]["interval"][0] > 1.10


def test_a_loose_aa_pair_leaves_every_verdict_undecided():
    secure = _blocks("secure", 1.0, 1.0, 0.01, 8, seed=4)
    assert blocks_summary(secure, "secure")["verdict"] == "met"
    loose = blocks_summary(_blocks("tcp_twin", 1.0, 1.0, 0.25, 8, seed=5), "tcp_twin")
    lo, hi = loose["interval"]
    assert lo < 0.90 or hi > 1.10
    d = decide(blocks_summary(secure, "secure"), loose)
    assert (d["verdict"], d["own_verdict"], d["aa_tight"]) == ("undecided", "met", False)
    # an A/A interval off 1 (one fleet always slower: the design does not cancel it)
    off = blocks_summary(_blocks("tcp_twin", 1.06, 1.0, 0.01, 8, seed=6), "tcp_twin")
    assert off["interval"][0] > 1.0
    assert decide(blocks_summary(secure, "secure"), off)["verdict"] == "undecided"
    # a missed cost is not called missed either without the A/A's say
    slowed = blocks_summary(_blocks("secure", 1.5, 1.0, 0.01, 8, seed=7), "secure")
    assert slowed["verdict"] == "missed"
    assert decide(slowed, None) == {"verdict": "undecided", "own_verdict": "missed",
                                    "aa_tight": False,
                                    "aa_reason": "no A/A pair (tcp_twin) in the run"}


def test_too_few_blocks_of_a_sign_are_undecided_however_large_the_ratio():
    few = _blocks("secure", 2.0, 1.0, 0.01, 2 * MIN_BLOCKS_PER_SIGN - 1, seed=8)
    summary = blocks_summary(few, "secure")
    assert summary["interval"] is None and summary["verdict"] == "undecided"
    assert summary["geomean"] == pytest.approx(2.0, rel=0.03)


def test_a_blocks_ratios_are_its_fleets_percentiles():
    plain, other = list(range(1, 101)), [2.0 * v for v in range(1, 101)]
    r = block_ratios(plain, other)
    assert r["p50"]["ratio"] == pytest.approx(2.0) and r["p99"]["ratio"] == pytest.approx(2.0)
    assert r["p99"]["plain_ms"] == pytest.approx(float(np.percentile(plain, 99)))
    assert block_ratios([], other) == {"p50": None, "p99": None}


def _agent(folder: Path, robot: str, rows) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"agent_{robot}.json").write_text(json.dumps(
        {"robot_id": robot, "registration_timeline": rows, "source": {"ready_lag_s": -1.0}}))


def test_a_blocks_samples_run_from_the_last_first_ack_of_both_fleets_to_the_stop(tmp_path):
    a = [[k, 100.0 + 0.1 * k, 0.0, 100.0 + 0.1 * k + 0.020] for k in range(300)]
    b = [[k, 100.003 + 0.1 * k, 0.0, 100.003 + 0.1 * k + 0.030] for k in range(300)]
    _agent(tmp_path / "a" / "agents", "r0", a)
    _agent(tmp_path / "b" / "agents", "r0", b)
    samples = block_samples({"tcp": tmp_path / "a", "secure": tmp_path / "b"}, 120.0, 1.0,
                            0.025)
    start = b[0][3] + 1.0
    assert len(samples["tcp"]) == sum(1 for r in a if start <= r[1] < 120.0)
    assert len(samples["secure"]) == sum(1 for r in b if start <= r[1] < 120.0)
    assert samples["secure"] == pytest.approx([30.0] * len(samples["secure"]))


def test_an_agent_ready_late_counts_once_it_keeps_up_with_its_sensor(tmp_path):
    # b's agent was ready 3 s after its first planned scan: its first 30 registrations are
    # the missed scans worked off (put late); only after those does its steady state begin
    a = [[k, 100.0 + 0.1 * k, 100.0 + 0.1 * k + 0.005, 100.0 + 0.1 * k + 0.020]
         for k in range(300)]
    b = [[k, 100.0 + 0.1 * k, 103.0 + 0.0025 * k, 103.0 + 0.0025 * k + 0.01]
         for k in range(30)]
    b += [[k, 100.0 + 0.1 * k, 100.0 + 0.1 * k + 0.004, 100.0 + 0.1 * k + 0.015]
          for k in range(30, 300)]
    _agent(tmp_path / "a" / "agents", "r0", a)
    _agent(tmp_path / "b" / "agents", "r0", b)
    outs = {"tcp": tmp_path / "a", "secure": tmp_path / "b"}
    assert steady_from(outs, 1.0, 0.025) == pytest.approx(b[30][3] + 1.0)
    samples = block_samples(outs, 120.0, 1.0, 0.025)
    assert max(samples["secure"]) == pytest.approx(15.0)  # no worked-off scan among them
    b_never = [[k, 100.0 + 0.1 * k, 110.0 + 0.1 * k, 110.0 + 0.1 * k + 0.01] for k in range(9)]
    _agent(tmp_path / "b" / "agents", "r0", b_never)
    assert steady_from(outs, 1.0, 0.025) is None
    assert block_samples(outs, 120.0, 1.0, 0.025) == {"tcp": [], "secure": []}


def test_an_aa_run_and_a_secure_run_are_pooled_into_one_verdict(tmp_path, capsys):
    def run(blocks, modes):
        path = tmp_path / f"{modes[1]}.json"
        path.write_text("log line\n" + json.dumps(
            {"design": "phased", "modes": modes, "blocks": blocks, "steal_percent": 0.5}))
        return path

    aa = run(_blocks("tcp_twin", 1.0, 1.08, 0.02, 8, seed=9), ["tcp", "tcp_twin"])
    secure = run(_blocks("secure", 1.02, 1.08, 0.02, 8, seed=10), ["tcp", "secure"])
    assert phased_main([str(secure)]) == 0
    alone = json.loads(capsys.readouterr().out.strip())
    assert alone["within_target"] == "undecided"  # no A/A in it
    assert alone["decided"]["secure"]["own_verdict"] == "met"
    assert phased_main([str(aa), str(secure)]) == 0
    both = json.loads(capsys.readouterr().out.strip())
    assert both["blocks"] == 16 and both["within_target"] == "met"
    assert both["decided"]["secure"]["aa_tight"]


def test_a_modes_blocks_slowed_differently_are_refused_an_aa_beside_a_slowed_run_not(
        tmp_path, capsys):
    def run(name, blocks, slowed_ms):
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps({"design": "phased", "modes": ["tcp", blocks[0]["mode"]],
                                    "blocks": [dict(b, slowed_ms=slowed_ms) for b in blocks]}))
        return str(path)

    plain = run("plain", _blocks("secure", 1.0, 1.0, 0.02, 8, seed=11), 0.0)
    slowed = run("slowed", _blocks("secure", 1.5, 1.0, 0.02, 8, seed=12), 2.0)
    aa = run("aa", _blocks("tcp_twin", 1.0, 1.0, 0.02, 8, seed=13), 0.0)
    with pytest.raises(SystemExit, match="secure's blocks slowed differently"):
        phased_main([plain, slowed])
    assert phased_main([aa, slowed]) == 0
    assert json.loads(capsys.readouterr().out.strip())["within_target"] == "missed"


@pytest.mark.parametrize(("argv", "message"), [
    (["--secure", "--phased"], "--phased needs --secure --concurrent"),
    (["--secure", "--concurrent", "--phased", "--fast"], "--phased needs"),
    (["--secure", "--concurrent", "--phased", "--blocks", "0"], "--blocks must be >= 1"),
    (["--secure", "--concurrent", "--phased", "--first-block", "-1"], "--first-block >= 0"),
    (["--secure", "--concurrent", "--phased", "--phase-offset-ms", "30"], "within 0-25"),
])
def test_bad_phased_options_are_one_line_and_exit_2(argv, message, capsys):
    from bench.latency import main

    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
