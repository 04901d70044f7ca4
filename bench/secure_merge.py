"""The pairs of several `bench.latency --secure` / `bench.capacity --secure` runs as one
sample: every run's per-pair figures (its last JSON line, `runs`) put together, then the
median of the per-pair ratios, its sign-test bound and the verdict (bench/secure_pairs.py)
per mode and figure, as one run of that many pairs would give.

    python3 -m bench.secure_merge RUN.json [RUN.json ...]

For latency runs whose output folders are still there (`out` in their JSON), also the
pooled p50 / p99 (every pair's registrations together, per mode: what one long run would
report) with a 90 % interval from resampling whole pairs (a cluster bootstrap: a pair's
samples stay together, so a loaded stretch weighs on both modes of its pair alike), and the
verdict from that interval.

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

from bench.secure_pairs import ALPHA, PLAIN, SECURE, TARGET_COST, order_split, ratio_summary

# (figure, higher is worse) per benchmark
FIGURES = {
    "latency": (("p50_ms", True), ("p99_ms", True), ("p99_first_out_ms", True),
                ("p99_all_ms", True),
                ("ack_rtt_p99_ms", True),
                ("capture_to_put_p99_ms", True), ("agent_work_p99_ms", True)),
    "capacity": (("registrations_per_s", False), ("center_cpu_us_per_registration", True),
                 ("router_cpu_us_per_registration", True),
                 ("generator_cpu_us_per_registration", True)),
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


BOOTSTRAP_DRAWS = 2000
BOOTSTRAP_SEED = 15  # fixed: the same runs give the same interval


def pair_samples(results: list[dict], modes: list[str]) -> list[dict[str, list[float]]]:
    """Per pair of every latency result whose folder exists: mode -> its agents'
    latencies [ms] (bench/latency_secure.py's samples, warm-up left out)."""
    from bench.latency_secure import _agent_samples

    pairs = []
    for r in results:
        root = Path(r.get("out") or "")
        if not r.get("out") or not root.is_dir():
            continue
        for k in range(r["pairs"]):
            per_mode = {m: _agent_samples(root / f"pair{k}_{m}") for m in modes}
            if all(per_mode.values()):
                pairs.append(per_mode)
    return pairs


def pooled_ratio(pairs: list[dict[str, list[float]]], mode: str, q: float,
                 target: float = TARGET_COST) -> dict:
    """The ratio mode / tcp of the q-th percentile of every pair's samples pooled, its 90 %
    cluster-bootstrap interval (pairs resampled whole) and the verdict from it."""
    import numpy as np

    rng = np.random.default_rng(BOOTSTRAP_SEED)

    def ratio(chosen) -> float:
        plain = np.concatenate([pairs[i][PLAIN] for i in chosen])
        other = np.concatenate([pairs[i][mode] for i in chosen])
        return float(np.percentile(other, q) / np.percentile(plain, q))

    n = len(pairs)
    draws = sorted(ratio(rng.integers(0, n, n)) for _ in range(BOOTSTRAP_DRAWS))
    lo = draws[int(ALPHA * BOOTSTRAP_DRAWS)]
    hi = draws[int((1 - ALPHA) * BOOTSTRAP_DRAWS) - 1]
    limit = 1 + target
    verdict = "met" if hi <= limit else "missed" if lo > limit else "undecided"
    return {"pairs": n, "ratio": round(ratio(range(n)), 3),
            "interval": [round(lo, 3), round(hi, 3)], "confidence": 1 - 2 * ALPHA,
            "verdict": verdict}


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
            if len(modes) == 2 and all("place" in p[mode] for p in pairs):  # who ran first
                main_figure = "p99_ms" if bench == "latency" else "registrations_per_s"
                out[main_figure]["by_first"] = order_split(
                    [p[PLAIN].get(main_figure) for p in pairs],
                    [p[mode].get(main_figure) for p in pairs],
                    [p[mode]["place"] == 0 for p in pairs])
        else:
            out[mode] = summaries
    if bench == "latency":
        samples = pair_samples(results, modes)
        if len(samples) >= 2:
            out["pooled"] = {mode: {f"p{q}": pooled_ratio(samples, mode, q) for q in (50, 99)}
                             for mode in modes if mode != PLAIN}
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
