"""Plain tcp against `--secure`, side by side: the run order and the ratio with its spread,
shared by `bench.latency --secure` and `bench.capacity --secure`.

Both modes run the same topology (a router between the center and the robots, every
process its client), so the ratio is what TLS, mutual TLS and the router's access control
add, not the router hop. Rounds alternate the order (plain first, then secure first, ...):
a load that drifts during the run weighs on both modes alike. A single run's ratio on this
shared machine swings more than the 10 % to be decided, so the verdict uses every round's
ratio: "met" when all of them are within the target, "missed" when all are beyond it,
"undecided" otherwise (the spread is larger than the effect: run more rounds, or quieter).
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence

PLAIN = "tcp"
SECURE = "secure"
TARGET_COST = 0.10  # issue 15: TLS and access control cost at most 10 %


def round_order(round_index: int) -> tuple[str, str]:
    """The modes of round k: plain first on even rounds, secure first on odd ones."""
    return (PLAIN, SECURE) if round_index % 2 == 0 else (SECURE, PLAIN)


def ratio_summary(plain: Sequence[float | None], secure: Sequence[float | None],
                  higher_is_worse: bool, pooled_plain: float | None = None,
                  pooled_secure: float | None = None) -> dict:
    """Per round secure / plain, their median, min and max, and the verdict against the
    target (higher_is_worse: latency, CPU per registration; else throughput). pooled_*:
    the figure over every round's samples together, when the caller has them."""
    ratios = [s / p for p, s in zip(plain, secure, strict=True)
              if p is not None and s is not None and p > 0]
    out: dict = {"ratios": [round(r, 3) for r in ratios]}
    if not ratios:
        return {**out, "verdict": "no data"}
    out.update({"ratio_median": round(statistics.median(ratios), 3),
                "ratio_min": round(min(ratios), 3), "ratio_max": round(max(ratios), 3)})
    if pooled_plain and pooled_secure is not None:
        out["ratio_pooled"] = round(pooled_secure / pooled_plain, 3)
    out["verdict"] = verdict(ratios, higher_is_worse)
    return out


def verdict(ratios: Sequence[float], higher_is_worse: bool,
            target: float = TARGET_COST) -> str:
    """"met" / "missed" when every ratio is on one side of the target, else "undecided"."""
    within = [r <= 1 + target if higher_is_worse else r >= 1 - target for r in ratios]
    if all(within):
        return "met"
    if not any(within):
        return "missed"
    return "undecided"
