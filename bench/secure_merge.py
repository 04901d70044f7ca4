"""The pairs of several `bench.latency --secure` / `bench.capacity --secure` runs as one
sample: every run's per-pair figures (its last JSON line, `runs`) put together, then the
median of the per-pair ratios, its sign-test bound and the verdict (bench/secure_pairs.py)
per mode and figure, as one run of that many pairs would give.

    python3 -m bench.secure_merge RUN.json [RUN.json ...]

Why: on a machine shared by others the lock is held for a few minutes at a time, so the
pairs that decide the target come from several short runs, minutes apart; each pair is
still two runs seconds apart with the order alternating, which is what the statistic
assumes. Runs of different benchmarks or figures are refused. Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

if not __package__:  # run as `python bench/NAME.py`: `bench` lives in the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.secure_pairs import PLAIN, SECURE, ratio_summary

# (figure, higher is worse) per benchmark
FIGURES = {
    "latency": (("p50_ms", True), ("p99_ms", True), ("ack_rtt_p99_ms", True),
                ("capture_to_put_p99_ms", True), ("agent_work_p99_ms", True)),
    "capacity": (("registrations_per_s", False), ("center_cpu_us_per_registration", True),
                 ("router_cpu_us_per_registration", True)),
}


def last_json(path: Path) -> dict:
    """The last line of `path` that parses as a JSON object (a benchmark's result line)."""
    for line in reversed(path.read_text().strip().splitlines()):
        try:
            value = json.loads(line)
        except ValueError:
            continue
        if isinstance(value, dict):
            return value
    raise ValueError(f"{path}: no JSON result line")


def merge(results: list[dict]) -> dict:
    """Every result's pairs renumbered into one list; the summary per mode and figure."""
    benches = {r.get("bench") for r in results}
    if len(benches) != 1 or next(iter(benches)) not in FIGURES:
        raise ValueError(f"bench.secure_merge: runs of one benchmark (latency or capacity) "
                         f"with --secure, not {sorted(map(str, benches))}")
    bench = next(iter(benches))
    modes = [m for m in results[0]["modes"] if all(m in r["modes"] for r in results)]
    pairs: list[dict[str, dict]] = []  # per pair: mode -> run
    for r in results:
        by_pair: dict[int, dict[str, dict]] = {}
        for run in r["runs"]:
            by_pair.setdefault(run["pair"], {})[run["mode"]] = run
        pairs += [p for _, p in sorted(by_pair.items()) if all(m in p for m in modes)]
    out: dict = {"bench": bench, "compare": "secure", "merged_runs": len(results),
                 "pairs": len(pairs), "modes": modes}
    for mode in modes:
        if mode == PLAIN:
            continue
        summaries = {}
        for figure, worse_up in FIGURES[bench]:
            plain = [p[PLAIN].get(figure) for p in pairs]
            other = [p[mode].get(figure) for p in pairs]
            summaries[figure] = ratio_summary(plain, other, worse_up)
        if mode == SECURE:
            out.update(summaries)
        else:
            out[mode] = summaries
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("runs", nargs="+", type=Path, help="files holding a run's JSON line")
    args = p.parse_args(argv)
    try:
        results = [last_json(path) for path in args.runs]
        print(json.dumps(merge(results)))
    except (OSError, ValueError, KeyError) as e:
        raise SystemExit(f"bench.secure_merge: {e}") from None
    return 0


if __name__ == "__main__":
    sys.exit(main())
