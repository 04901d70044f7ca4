"""Whether a viewer adds to the agents' p99 latency (issue 14), decided over many short
blocks of sequential runs, with an A/A pair in the same design deciding whether the
design can tell.

    python3 -m bench.viewer_blocks [--robots 12] [--duration 20] [--blocks 2]
                                   [--modes without,with,with-no-record,without_twin]
                                   [--first-block K] [--lock FILE] [--seed 0]
    python3 -m bench.viewer_blocks --pool RUN.json [RUN.json ...]

A block runs each of `--modes` once, one after the other, as bench.viewer runs it (the paced
distributed fleet, late scans dropped; `with` the full viewer with its MCAP recording,
`with-no-record` the page and Foxglove only; `without` and `without_twin` no viewer, the
very same run twice). The runs are sequential, not two fleets at once: the viewer's own CPU
is part of what is measured. Block k runs the modes in row k of a Williams square
(`block_order`): over its rows every mode takes every position once and follows every other
mode once, so a position slower for reasons of its own (the first run after a lock's wait,
the last before the next bench) and what a run leaves to the next one (a viewer's exit, a
recording's writes) weigh on every mode alike. A plain rotation balances the positions
only: each mode then always follows the same one (`without_twin` after `with-no-record` in
three blocks of four, `without` after `without_twin`), so the A/A carried a viewer run's
aftermath that `without` never did. The blocks are stratified by their row (`position`) in
the bootstrap (bench/block_verdict.py), so every draw keeps that balance. Before each run
the previous one's processes must be gone and the host back to its load at the block's
start (bench/run_settle.py, bounded); each run keeps the CPU the host spent beside it
(`foreign_cpu_percent`).

A run's figure is the p99 (and p50) of its agents' capture -> ack latencies, registrations
captured in its steady state (bench.latency_phased.steady_from: SETTLE_S after the last
agent's first on-time ack, to the end); a block's, each mode's ratio to `without` of the
same block; `without_twin` / `without` is the A/A. The verdict per viewer mode: the
geometric mean of its blocks' ratios, its 90 % interval from a bootstrap of blocks
stratified by position, "met" when the upper end is within 1.1 (bench.viewer's
LATENCY_TARGET), "missed" when the lower end is beyond, and "undecided" unless the A/A's
interval holds 1 and stays within 1 -/+ 0.1 (block_verdict.decide).

Each block prints a JSON line on stderr; the run ends with one JSON line (its blocks and
the verdicts over them). `--pool` prints the verdicts over several runs' blocks (their JSON
lines in files; the same robots and duration), so blocks can be gathered over several
locked commands; `--first-block K` continues the design at block K.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

if not __package__:  # run as `python bench/NAME.py`: `bench` lives in the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.block_verdict import Strata, block_ratios, mode_verdicts  # noqa: E402
from bench.latency_phased import block_samples, ready_lag_max, steady_from  # noqa: E402
from bench.latency_secure import SETTLE_S, host_cpu_jiffies, steal_percent  # noqa: E402
from bench.run_settle import ForeignCpu, become_subreaper, busy_share, settle  # noqa: E402
from bench.scaling import SCAN_PERIOD_S  # noqa: E402
from bench.secure_pairs import measurement_lock  # noqa: E402
from bench.viewer import LATENCY_TARGET, WITH, WITH_NO_RECORD, WITHOUT  # noqa: E402

WITHOUT_TWIN = "without_twin"  # the run without a viewer again: the A/A
VIEWER_MODES = (WITH, WITH_NO_RECORD)
DEFAULT_MODES = (WITHOUT, WITH, WITH_NO_RECORD, WITHOUT_TWIN)
DEFAULT_ROBOTS = 12
DEFAULT_DURATION_S = 20.0
MIN_BLOCKS_PER_POSITION = 3
DESIGN = "williams"  # a run's block order (`block_order`); earlier runs rotated (no field)
OLDER_DESIGN = "rotation"
DEFAULT_BLOCKS = 1  # 12 robots x 20 s: four runs ~3.5 min, within one 5-minute lock
START_MARGIN_S = 8.0  # [s] the first scan this long after the run starts, and
START_MARGIN_PER_PROCESS_S = 1.0  # this much more per process: warm caches, a run's agents
# ready ~10 s before it (bench.scaling's 2.5 s a process leaves 20 s idle a run); an agent
# ready late only shortens its run's steady state (`ready_lag_max_s` > 0 says so)


def parse_modes(text: str) -> tuple[str, ...]:
    """--modes: `without`, `without_twin` and at least one viewer mode, each once."""
    modes = tuple(m.strip() for m in text.split(",") if m.strip())
    known = (WITHOUT, WITHOUT_TWIN, *VIEWER_MODES)
    if (len(set(modes)) != len(modes) or any(m not in known for m in modes)
            or WITHOUT not in modes or WITHOUT_TWIN not in modes
            or not any(m in VIEWER_MODES for m in modes)):
        raise ValueError(f"--modes {text!r}: {WITHOUT}, {WITHOUT_TWIN} and one or both of "
                         f"{', '.join(VIEWER_MODES)}, each once")
    return modes


def williams_rows(n: int) -> list[list[int]]:
    """A Williams design of n treatments: rows in which every treatment takes every
    position equally often and every ordered pair of treatments is adjacent (one right
    after the other) equally often. n even: n rows, the first 0, 1, n-1, 2, n-2, ... and
    each next one shifted by 1 (mod n); n odd: those rows and their mirrors (2n rows)."""
    first, low, high = [0], 1, n - 1
    while len(first) < n:
        first.append(low)
        low += 1
        if len(first) < n:
            first.append(high)
            high -= 1
    rows = [[(t + k) % n for t in first] for k in range(n)]
    return rows if n % 2 == 0 else rows + [row[::-1] for row in rows]


def block_order(k: int, modes: Sequence[str]) -> tuple[str, ...]:
    """The modes of block k: row k (mod the rows) of williams_rows(len(modes))."""
    rows = williams_rows(len(modes))
    return tuple(modes[t] for t in rows[k % len(rows)])


def design_rows(modes: Sequence[str]) -> int:
    """How many blocks make the design whole once (each a stratum, `position`)."""
    return len(williams_rows(len(modes)))


def position_strata(modes: Sequence[str]) -> Strata:
    """The blocks' strata: the design's row (block k mod design_rows), the bootstrap
    rescaled and MIN_BLOCKS_PER_POSITION blocks of each before any interval (a stratum of
    two gives too narrow an interval even rescaled)."""
    return Strata("position", {k: str(k) for k in range(design_rows(modes))},
                  "geomean_by_position", min_blocks=MIN_BLOCKS_PER_POSITION, rescaled=True)


def ratio_rows(blocks: Sequence[Mapping]) -> list[dict]:
    """Each block's ratio to `without` per mode as block_verdict's rows ({"mode",
    "position", "p50", "p99"})."""
    return [{"mode": mode, "position": b["position"], **figures}
            for b in blocks for mode, figures in b["ratios"].items()]


def verdicts(blocks: Sequence[Mapping], modes: Sequence[str]) -> dict:
    """Per mode beside `without` its p99 and p50 summaries over blocks, and per viewer
    mode its verdict with the A/A's (without_twin) say; `within_target` per viewer mode."""
    out = mode_verdicts(ratio_rows(blocks), modes, WITHOUT, WITHOUT_TWIN,
                        LATENCY_TARGET - 1, position_strata(modes))
    out["within_target"] = {m: d["verdict"] for m, d in out["decided"].items()}
    return out


def run_figures(mode: str, row: Mapping, samples: Sequence[float]) -> dict:
    """One run's figures kept in its block: its steady-state samples' count, bench.viewer's
    whole-run p99 beside, its drops and the CPU of the center, the agents and the viewer;
    a viewer's tile -> page p99, a recording's raw scans against the handled ones."""
    keys = ("latency_p99_ms", "dropped_per_robot", "real_time", "center_cpu_percent",
            "agent_cpu_percent", "slow_frames", "machine_steal_percent", "out")
    figures = {"samples": len(samples), **{k: row.get(k) for k in keys}}
    if mode in VIEWER_MODES:
        figures["viewer_cpu_percent"] = row.get("viewer_cpu_percent")
        figures["tile_to_page_p99_s"] = (row.get("tile_to_page") or {}).get("p99_s")
    if mode == WITH:  # the recording kept up: every handled scan in it
        for k in ("recording_kept_up", "recorded_raw_scans", "handled_scans",
                  "recording_mb_per_robot_minute"):
            figures[k] = row.get(k)
    return figures


def run_block(k: int, modes: Sequence[str], args) -> dict:
    """Block k: every mode once in block_order's order, as bench.viewer.run_once runs it,
    each run once the host has settled from the one before."""
    from bench.viewer import run_once

    order = block_order(k, modes)
    samples: dict[str, list[float]] = {}
    runs: dict[str, dict] = {}
    with measurement_lock(args.lock) as load_before:
        jiffies_before = host_cpu_jiffies()
        start_share = busy_share()
        for mode in order:
            settled = settle(start_share)
            start_at = time.time() + START_MARGIN_S \
                + START_MARGIN_PER_PROCESS_S * (args.robots + 2)
            with ForeignCpu() as foreign:
                row = run_once(args.robots, args.duration, args.seed, mode in VIEWER_MODES,
                               recording=mode == WITH, start_at=start_at)
            out = {mode: Path(row["out"])}
            samples[mode] = block_samples(out, float("inf"), SETTLE_S, SCAN_PERIOD_S)[mode]
            start = steady_from(out, SETTLE_S, SCAN_PERIOD_S)
            runs[mode] = run_figures(mode, row, samples[mode])
            runs[mode]["settle"] = settled
            runs[mode]["foreign_cpu_percent"] = foreign.percent
            runs[mode]["steady_s"] = None if start is None else round(
                start_at + args.duration - start, 2)
            runs[mode]["ready_lag_max_s"] = ready_lag_max(out)
        steal = steal_percent(jiffies_before, host_cpu_jiffies())
        load_after = round(os.getloadavg()[0], 2)
    return {"block": k, "position": k % design_rows(modes), "order": list(order),
            "start_busy_share": round(start_share, 3),
            "ratios": {m: block_ratios(samples[WITHOUT], samples[m])
                       for m in modes if m != WITHOUT},
            "runs": runs, "all_real_time": all(r["real_time"] for r in runs.values()),
            "steal_percent": steal, "load_avg_1min": [load_before, load_after]}


def run_blocks(args) -> int:
    """The blocks of one invocation; one JSON line."""
    from bench.scaling import warm_kernel_caches

    try:
        modes = parse_modes(args.modes)
    except ValueError as e:
        raise SystemExit(f"bench.viewer_blocks: {e}") from None
    warm_kernel_caches()
    become_subreaper()  # a run's orphaned grandchildren are waited for before the next
    whole_before = host_cpu_jiffies()
    blocks = []
    for k in range(args.first_block, args.first_block + args.blocks):
        block = run_block(k, modes, args)
        print(json.dumps(block), file=sys.stderr, flush=True)
        blocks.append(block)
    print(json.dumps({"bench": "viewer_blocks", "design": DESIGN, "modes": list(modes),
                      "robots": args.robots,
                      "duration_s": args.duration, "seed": args.seed,
                      "first_block": args.first_block, "blocks_planned": args.blocks,
                      "target": LATENCY_TARGET, "blocks": blocks, **verdicts(blocks, modes),
                      "steal_percent": steal_percent(whole_before, host_cpu_jiffies()),
                      "load_avg_1min": round(os.getloadavg()[0], 2)}))
    return 0


def pool(paths: Sequence[Path]) -> dict:
    """The verdicts over the blocks of several runs (their result lines in `paths`)."""
    from bench.secure_merge import last_json

    results = [last_json(path) for path in paths]
    if any(r.get("bench") != "viewer_blocks" for r in results):
        raise ValueError("runs of bench.viewer_blocks only")
    setups = {(r["robots"], r["duration_s"], tuple(r["modes"]), r.get("design", OLDER_DESIGN))
              for r in results}
    if len(setups) > 1:
        raise ValueError("runs of different robots, durations, modes or designs: "
                         f"{sorted(setups)}")
    blocks = [b for r in results for b in r["blocks"]]
    modes = results[0]["modes"]
    return {"runs": len(results), "blocks": len(blocks), "robots": results[0]["robots"],
            "design": results[0].get("design", OLDER_DESIGN),
            "duration_s": results[0]["duration_s"],
            "block_numbers": sorted(b["block"] for b in blocks),
            "steal_percent": [r.get("steal_percent") for r in results],
            "all_real_time": all(b["all_real_time"] for b in blocks),
            **verdicts(blocks, modes)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--pool", nargs="+", type=Path, default=None, metavar="RUN.json",
                   help="print the verdicts over these runs' blocks (runs nothing)")
    p.add_argument("--robots", type=int, default=DEFAULT_ROBOTS)
    p.add_argument("--duration", type=float, default=DEFAULT_DURATION_S,
                   help="seconds per run")
    p.add_argument("--blocks", type=int, default=DEFAULT_BLOCKS)
    p.add_argument("--first-block", type=int, default=0,
                   help="continue the design at this block")
    p.add_argument("--modes", default=",".join(DEFAULT_MODES),
                   help="a block's runs: without, without_twin and with / with-no-record")
    p.add_argument("--lock", default=None, metavar="FILE",
                   help="hold an exclusive flock on FILE for each block (not between blocks)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.pool:
        try:
            print(json.dumps(pool(args.pool)))
        except (OSError, ValueError, KeyError) as e:
            raise SystemExit(f"bench.viewer_blocks: {e}") from None
        return 0
    return run_blocks(args)


if __name__ == "__main__":
    sys.exit(main())
