"""Plain tcp against `--secure`, side by side: the run order and the paired statistic with its
bound, shared by `bench.latency --secure`, `bench.capacity --secure` and `bench.secure_rtt`.

Both modes run the same topology (a router between the center and the robots, every
process its client), so the ratio is what TLS, mutual TLS and the router's access control
add, not the router hop. A pair is one run of each mode back to back, the order alternating
from pair to pair (plain first, then secure first, ...): a load that drifts weighs on both
modes alike, and each pair's ratio secure / plain compares runs seconds apart.

One pair's ratio on this shared machine swings more than the 10 % to be decided, so the
verdict rests on the median of the per-pair ratios and a distribution-free bound on it (the
sign test's order statistics: with n pairs, the k-th smallest ratio lies below the true
median with probability P(Binomial(n, 1/2) >= k)); "met" when the whole two-sided
1 - 2 * ALPHA interval is within the target, "missed" when it is all beyond it, "undecided"
otherwise (too few pairs for a bound, or a spread larger than the effect: run more pairs,
or on a quieter machine).
"""

from __future__ import annotations

import contextlib
import math
import os
import statistics
from collections.abc import Iterator, Sequence
from pathlib import Path

PLAIN = "tcp"
SECURE = "secure"
TARGET_COST = 0.10  # issue 15: TLS and access control cost at most 10 %
ALPHA = 0.05  # each side of the median's bound: a 90 % interval, one-sided 95 % each way


def round_order(round_index: int, modes: Sequence[str] = (PLAIN, SECURE)) -> tuple[str, ...]:
    """The modes of pair (or block) k, rotated by k: with two modes plain first on even
    pairs and secure first on odd ones; with more, each mode takes every place in turn."""
    shift = round_index % len(modes)
    return tuple(modes[shift:]) + tuple(modes[:shift])


def median_bounds(values: Sequence[float], alpha: float = ALPHA) -> tuple[float, float] | None:
    """The sign test's (lower, upper) bound on the median of `values`, each one-sided at
    level 1 - alpha (exact for any continuous distribution); None with too few values for
    one (n < 5 at alpha 0.05: even the extremes bound the median with less confidence)."""
    xs = sorted(values)
    n = len(xs)
    # the largest k with P(Binomial(n, 1/2) <= k - 1) <= alpha: x_(k) is the lower bound
    k, tail = 0, 0.0
    while k < n:
        tail_next = tail + math.comb(n, k) / 2.0 ** n
        if tail_next > alpha:
            break
        tail, k = tail_next, k + 1
    if k == 0:
        return None
    return xs[k - 1], xs[n - k]


def order_split(plain: Sequence[float | None], secure: Sequence[float | None],
                secure_first: Sequence[bool]) -> dict:
    """Per-pair ratios secure / plain split by which mode ran first in the pair: the median
    of each side and their geometric mean (`balanced`). Why: a first (or second) run slower
    for reasons of its own (a falling load, a cache) pushes the two sides apart by the same
    factor, and the geometric mean of the two sides cancels it."""
    sides: dict[str, list[float]] = {"plain_first": [], "secure_first": []}
    for p, s, first in zip(plain, secure, secure_first, strict=True):
        if p is not None and s is not None and p > 0:
            sides["secure_first" if first else "plain_first"].append(s / p)
    out: dict = {side: {"ratios": [round(r, 3) for r in rs],
                        "median": round(statistics.median(rs), 3) if rs else None}
                 for side, rs in sides.items()}
    medians = [out[side]["median"] for side in sides]
    out["balanced"] = None if None in medians else round(math.sqrt(medians[0] * medians[1]), 3)
    return out


def ratio_summary(plain: Sequence[float | None], secure: Sequence[float | None],
                  higher_is_worse: bool, pooled_plain: float | None = None,
                  pooled_secure: float | None = None, target: float = TARGET_COST) -> dict:
    """Per pair secure / plain (pairs with a missing or zero figure left out), their median,
    min and max, the sign-test bound on the median, how many pairs are beyond the target,
    and the verdict (higher_is_worse: latency, CPU per registration; else throughput).
    pooled_*: the figure over every pair's samples together, when the caller has them."""
    ratios = [s / p for p, s in zip(plain, secure, strict=True)
              if p is not None and s is not None and p > 0]
    limit = 1 + target if higher_is_worse else 1 - target
    out: dict = {"ratios": [round(r, 3) for r in ratios], "pairs": len(ratios),
                 "limit": round(limit, 3)}
    if not ratios:
        return {**out, "verdict": "no data"}
    out.update({"ratio_median": round(statistics.median(ratios), 3),
                "ratio_min": round(min(ratios), 3), "ratio_max": round(max(ratios), 3),
                "pairs_beyond_target": sum(1 for r in ratios if not _within(r, limit,
                                                                            higher_is_worse))})
    if pooled_plain and pooled_secure is not None:
        out["ratio_pooled"] = round(pooled_secure / pooled_plain, 3)
    bounds = median_bounds(ratios)
    out["median_bound"] = None if bounds is None else [round(b, 3) for b in bounds]
    out["confidence"] = 1 - 2 * ALPHA
    out["verdict"] = verdict(ratios, higher_is_worse, target)
    return out


def verdict(ratios: Sequence[float], higher_is_worse: bool,
            target: float = TARGET_COST) -> str:
    """"met" / "missed" when the median's sign-test interval lies wholly within / beyond the
    target, "undecided" when it straddles it or there are too few pairs for one."""
    limit = 1 + target if higher_is_worse else 1 - target
    bounds = median_bounds(ratios)
    if bounds is None:
        return "undecided"
    inside = [_within(b, limit, higher_is_worse) for b in bounds]
    if all(inside):
        return "met"
    if not any(inside):
        return "missed"
    return "undecided"


def _within(ratio: float, limit: float, higher_is_worse: bool) -> bool:
    return ratio <= limit if higher_is_worse else ratio >= limit


@contextlib.contextmanager
def measurement_lock(path: str | Path | None) -> Iterator[float]:
    """Hold an exclusive flock on `path` (None: no lock) for one pair's runs and yield the
    1-minute load average taken once it is held. Why: on a machine shared by several
    benchmarks, one measures at a time, and a lock per pair (not per run of many pairs)
    keeps each hold short."""
    import fcntl

    if path is None:
        yield round(os.getloadavg()[0], 2)
        return
    with open(path, "a") as lock_file:
        fcntl.flock(lock_file, fcntl.LOCK_EX)
        try:
            yield round(os.getloadavg()[0], 2)
        finally:
            fcntl.flock(lock_file, fcntl.LOCK_UN)
