"""The p99 ratio of fleets that ran at the same time, cut into common time windows, with a
bootstrap bound over those windows and the verdict from it (`bench.latency --secure
--concurrent`).

The rule: fleets of a block run at once (each its own router, center and agents on its
own port) and stop at one instant, so a stretch of the host's load falls on all of them.
Their steady state (from SETTLE_S after the last agent's first ack, of any fleet, to the
common stop) is cut into windows of `window_s`; window k holds each fleet's registrations
captured in it. The figure is the p99 of every window's samples pooled, per mode, and the
ratio mode / tcp; its bound comes from resampling whole windows with replacement, the same
windows for both modes (a paired cluster bootstrap). Why windows and not samples: a
scheduler stall delays several registrations in a row, and a loaded minute delays both
fleets, so samples are neither independent nor independent across modes; whole windows
keep both dependencies inside the draw. "met" when the upper end of the 90 % interval is
within the target, "missed" when its lower end is beyond it, "undecided" otherwise.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

DEFAULT_WINDOW_S = 10.0  # [s]: a periodic map save (every 10 s) falls into each window once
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
