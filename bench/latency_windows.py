"""The p99 ratio of fleets that ran at the same time, cut into common time windows, with a
bound over those windows and the verdict from it (`bench.latency --secure --concurrent`).

The rule: fleets of a block run at once (each its own router, center and agents on its
own port) and stop at one instant, so a stretch of the host's load falls on all of them.
Their steady state (from SETTLE_S after the last agent's first ack, of any fleet, to the
common stop) is cut into windows of `window_s`; window k holds each fleet's registrations
captured in it, and is a pair: both modes' p99 of the same seconds.

The verdict's figure (`median_of_windows`): the median over the windows of each window's
p99 ratio mode / tcp, with the sign test's distribution-free bound (bench/secure_pairs.py,
as for pairs of runs). Why: the host's load swings the fleets' tails together (their
window p99s correlate, `window_p99_correlation`), so each window's ratio cancels it, and
a stall on one fleet only moves that window's ratio, not the median; the sign test
assumes the windows' ratios independent, which `lag1_autocorrelation` (of their logs)
checks. Beside it (`pooled`): the p99 of every window's samples pooled, per mode, and
its ratio with a 90 % interval from resampling whole windows, the same for both modes
(a paired cluster bootstrap); its tail is the few worst stalls of the run, so its bound is
wide on a loaded machine. "met" when the bound's upper end is within the target, "missed"
when its lower end is beyond it, "undecided" otherwise. The run's verdict (`joint_verdict`)
asks both: met only when both figures are met, missed when either is missed; so neither a
typical window nor the run's few worst stalls alone can call a cost met.

    python3 -m bench.latency_windows RUN.json [RUN.json ...] [--window 5]

recomputes both figures from concurrent runs' folders (`out` in each run's JSON line), their
windows together; prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

if not __package__:  # run as `python bench/NAME.py`: `bench` lives in the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

DEFAULT_WINDOW_S = 5.0  # [s]: ~65 registrations of a 3-robot fleet; its p99, the one or two slowest
BOOTSTRAP_DRAWS = 2000
BOOTSTRAP_SEED = 15  # fixed: the same runs give the same interval
ALPHA = 0.05  # each side: a 90 % interval, as the pairs' sign-test bound
MIN_WINDOWS = 8  # fewer windows give no bound worth the name


def timelines(out: Path) -> list[list[list[float]]]:
    """Every agent's registration_timeline (rows: seq, capture, put, ack [s, Unix time])."""
    rows = [json.loads(p.read_text()).get("registration_timeline", [])
            for p in sorted((out / "agents").glob("agent_*.json"))]
    return [t for t in rows if t]


def block_windows(outs: Mapping[str, Path], stop_at: float, window_s: float,
                  settle_s: float) -> list[dict[str, list[float]]]:
    """The windows of one block of fleets that ran at once: per window, mode -> the
    capture -> ack latencies [ms] of that fleet's registrations captured in it. Windows
    run from settle_s after the last first ack of every fleet's agents to stop_at [s, Unix
    time]; only whole ones; none when a fleet has no registration."""
    per_mode = {mode: timelines(out) for mode, out in outs.items()}
    if not per_mode or any(not t for t in per_mode.values()):
        return []
    start = max(t[0][3] for tl in per_mode.values() for t in tl) + settle_s
    count = int((stop_at - start) // window_s)
    windows: list[dict[str, list[float]]] = [{m: [] for m in outs} for _ in range(max(0, count))]
    for mode, tl in per_mode.items():
        for t in tl:
            for _seq, capture, _put, ack in t:
                k = int((capture - start) // window_s)
                if capture >= start and k < count:
                    windows[k][mode].append(1e3 * (ack - capture))
    return windows


def windowed_ratio(windows: Sequence[Mapping[str, Sequence[float]]], plain: str, mode: str,
                   q: float = 99.0, target: float = 0.10, draws: int = BOOTSTRAP_DRAWS,
                   seed: int = BOOTSTRAP_SEED) -> dict:
    """The q-th percentile of mode's pooled samples over plain's, its 90 % interval from
    resampling windows (paired), and the verdict against 1 + target."""
    windows = [w for w in windows if len(w[plain]) and len(w[mode])]
    n = len(windows)
    limit = 1 + target
    out: dict = {"windows": n, "limit": round(limit, 3), "q": q}
    if n == 0:
        return {**out, "verdict": "no data"}
    plain_w = [np.asarray(w[plain], dtype=np.float64) for w in windows]
    mode_w = [np.asarray(w[mode], dtype=np.float64) for w in windows]

    def percentile_of(ws, chosen) -> float:
        return float(np.percentile(np.concatenate([ws[i] for i in chosen]), q))

    everything = range(n)
    p_plain, p_mode = percentile_of(plain_w, everything), percentile_of(mode_w, everything)
    out.update({f"{plain}_ms": round(p_plain, 3), f"{mode}_ms": round(p_mode, 3),
                "samples": {plain: int(sum(map(len, plain_w))),
                            mode: int(sum(map(len, mode_w)))},
                "ratio": round(p_mode / p_plain, 3)})
    if n < MIN_WINDOWS:
        return {**out, "interval": None, "verdict": "undecided"}
    rng = np.random.default_rng(seed)
    ratios = np.empty(draws)
    for d in range(draws):
        chosen = rng.integers(0, n, n)
        ratios[d] = percentile_of(mode_w, chosen) / percentile_of(plain_w, chosen)
    lo, hi = np.quantile(ratios, [ALPHA, 1 - ALPHA])
    out["interval"] = [round(float(lo), 3), round(float(hi), 3)]
    out["confidence"] = 1 - 2 * ALPHA
    out["verdict"] = "met" if hi <= limit else "missed" if lo > limit else "undecided"
    return out


def per_window_ratios(windows: Sequence[Mapping[str, Sequence[float]]], plain: str,
                      mode: str, q: float = 99.0) -> list[float]:
    """Each window's own q-th percentile ratio (a few dozen samples each: for the eye, how
    the ratio moves through the run; the verdict is the pooled one's)."""
    return [round(float(np.percentile(w[mode], q) / np.percentile(w[plain], q)), 3)
            for w in windows if len(w[plain]) and len(w[mode])]


def window_median_ratio(windows: Sequence[Mapping[str, Sequence[float]]], plain: str,
                        mode: str, q: float = 99.0, target: float = 0.10) -> dict:
    """The median over windows of each window's q-th percentile ratio mode / plain, its
    sign-test bound (90 %), the verdict against 1 + target, and two checks of the design:
    the lag-1 autocorrelation of the windows' log ratios (near 0: independent enough for
    the sign test) and the correlation of the two modes' window percentiles (high: the
    host's load hit both alike)."""
    from bench.secure_pairs import median_bounds, verdict

    pairs = [(float(np.percentile(w[plain], q)), float(np.percentile(w[mode], q)))
             for w in windows if len(w[plain]) and len(w[mode])]
    out: dict = {"windows": len(pairs), "limit": round(1 + target, 3), "q": q}
    pairs = [(a, b) for a, b in pairs if a > 0 and b > 0]
    if not pairs:
        return {**out, "verdict": "no data"}
    ratios = [b / a for a, b in pairs]
    bounds = median_bounds(ratios)
    out.update({"median": round(float(np.median(ratios)), 3),
                "bound": None if bounds is None else [round(b, 3) for b in bounds],
                "confidence": 1 - 2 * ALPHA,
                "verdict": verdict(ratios, True, target)})
    if len(pairs) >= 3:
        logs = np.log(np.asarray(pairs))
        log_ratio = logs[:, 1] - logs[:, 0]
        out["lag1_autocorrelation"] = _round_corr(log_ratio[:-1], log_ratio[1:])
        out["window_p99_correlation"] = _round_corr(logs[:, 0], logs[:, 1])
    return out


def joint_verdict(*verdicts: str) -> str:
    """One verdict from several figures' verdicts: "missed" when any is missed, "met" when
    all are met, "undecided" otherwise (one undecided figure leaves the run undecided)."""
    if "missed" in verdicts:
        return "missed"
    return "met" if verdicts and all(v == "met" for v in verdicts) else "undecided"


def _round_corr(a, b) -> float | None:
    if np.std(a) == 0 or np.std(b) == 0:
        return None
    return round(float(np.corrcoef(a, b)[0, 1]), 3)


def run_windows(result: dict, window_s: float, settle_s: float) -> list[dict[str, list[float]]]:
    """The windows of every block of one `bench.latency --secure --concurrent` result whose
    folders are still there (each block's stop read from its runs' stop_at.json)."""
    from bench.fleet_stop import stop_of

    root, modes, windows = Path(result["out"]), result["modes"], []
    for k in range(result["pairs"]):
        outs = {m: root / f"pair{k}_{m}" for m in modes}
        stops = {stop_of(out) for out in outs.values() if out.is_dir()}
        if len(stops) == 1 and None not in stops and all(o.is_dir() for o in outs.values()):
            windows += block_windows(outs, stops.pop(), window_s, settle_s)
    return windows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="windowed p99 ratios of concurrent latency runs")
    p.add_argument("runs", nargs="+", type=Path, help="files holding a run's JSON line")
    p.add_argument("--window", type=float, default=DEFAULT_WINDOW_S, metavar="S")
    args = p.parse_args(argv)
    from bench.latency_secure import SETTLE_S
    from bench.secure_merge import last_json

    try:
        results = [last_json(path) for path in args.runs]
        if any(not r.get("concurrent") for r in results):
            raise ValueError("runs of bench.latency --secure --concurrent only")
        modes = results[0]["modes"]
        windows = [w for r in results for w in run_windows(r, args.window, SETTLE_S)]
    except (OSError, ValueError, KeyError) as e:
        raise SystemExit(f"bench.latency_windows: {e}") from None
    windowed = {m: {f"p{q}": {"median_of_windows": window_median_ratio(windows, modes[0], m, q),
                              "pooled": windowed_ratio(windows, modes[0], m, q)}
                    for q in (50, 99)} for m in modes[1:]}
    print(json.dumps({"runs": len(results), "window_s": args.window, "windows": len(windows),
                      "windowed": windowed,
                      "p99_verdict": {m: joint_verdict(*(f["verdict"] for f in w["p99"].values()))
                                      for m, w in windowed.items()}}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
