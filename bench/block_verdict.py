"""The verdict of phased blocks (`bench.latency --secure --concurrent --phased`): each
block's p99 (and p50) ratio mode / tcp, a bound over BLOCKS, and an A/A pair that must be
tight before any verdict but "undecided" stands.

The rule. Two fleets running at once on two cores keep one phase between their 40 Hz
sensor cycles for a whole run, so one fleet's scans can keep landing just behind the
other's: a bias as large as the target that a block's windows cannot cancel (they share
it). So each block sets the phase itself: the other fleet's lidars start `offset` after
or before tcp's, the sign and the start order going through PHASE_CYCLE from block to
block, so that each fleet is behind in half the blocks and starts first in half of
those. A block is one ratio; the figure is the geometric mean of the blocks' ratios (the
median beside it), its 90 % interval from resampling blocks within each offset sign (a
stratified bootstrap: every draw keeps the design's balance, so the phase's bias cancels
in it as in the figure). "met" when the upper end is within 1 + target, "missed" when the
lower end is beyond it, "undecided" otherwise or with fewer than MIN_BLOCKS_PER_SIGN of
either sign.

The A/A pair (tcp against tcp_twin, the same fleet twice, in the same design) is the
design's resolution: its interval must contain 1 and lie within 1 -/+ target
(`aa_tight`), else every verdict of the run is "undecided": a design whose two equal
fleets differ by the target cannot call a cost met or missed.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from bench.secure_pairs import ALPHA, TARGET_COST, median_bounds

# (sign of the other fleet's phase offset, the other fleet started first): over four blocks
# each fleet is behind in two and starts first in two, once with each sign
PHASE_CYCLE = ((+1, False), (-1, True), (+1, True), (-1, False))
MIN_BLOCKS_PER_SIGN = 2  # fewer: no spread to bound within a sign
BOOTSTRAP_DRAWS = 4000
BOOTSTRAP_SEED = 15  # fixed: the same blocks give the same interval
TWIN = "tcp_twin"  # the A/A mode of bench.latency's phased design


def block_plan(k: int, others: Sequence[str]) -> dict:
    """Block k of a phased run: the mode set beside tcp (others in turn) and its place in
    PHASE_CYCLE, counted per mode so that each mode's blocks go through the whole cycle."""
    mode = others[k % len(others)]
    sign, other_first = PHASE_CYCLE[(k // len(others)) % len(PHASE_CYCLE)]
    return {"mode": mode, "offset_sign": sign, "other_first": other_first}


def fleet_starts(start: float, robots: int, period_s: float, offset_s: float = 0.0
                 ) -> list[float]:
    """Each robot's first scan instant [s, Unix time] of a fleet whose lidars start offset_s
    after `start`: robot k k/robots of a scan period after robot 0 (a fleet's robots are
    not in phase with each other), the whole fleet shifted by offset_s."""
    return [start + offset_s + period_s * k / robots for k in range(robots)]


def block_ratios(plain: Sequence[float], other: Sequence[float]) -> dict:
    """One block's p50 and p99 [ms] of each fleet's samples and their ratios other / plain."""
    out: dict = {}
    for q in (50, 99):
        if not len(plain) or not len(other):
            out[f"p{q}"] = None
            continue
        a, b = (float(np.percentile(np.asarray(s, dtype=np.float64), q)) for s in (plain, other))
        out[f"p{q}"] = {"plain_ms": round(a, 3), "other_ms": round(b, 3),
                        "ratio": round(b / a, 4) if a > 0 else None}
    return out


@dataclass(frozen=True)
class Strata:
    """How a design's blocks are stratified for the bootstrap: by the block field `field`,
    its values (in this order) mapped to their labels in the summary's `summary_key`; no
    interval with fewer than min_blocks in a stratum. rescaled: each stratum's draws spread
    by sqrt(n / (n - 1)) about its mean (the rescaled bootstrap): resampling a stratum's n
    blocks shrinks their spread by (n - 1) / n, so with 2-4 blocks a stratum the plain
    interval is too narrow (its coverage on made-up blocks: docs/results.md, session 15)."""

    field: str
    labels: Mapping
    summary_key: str
    min_blocks: int = MIN_BLOCKS_PER_SIGN
    rescaled: bool = False


PHASE_SIGNS = Strata("offset_sign", {+1: "+", -1: "-"}, "geomean_by_sign")


def blocks_summary(blocks: Sequence[Mapping], mode: str, q: int = 99,
                   target: float = TARGET_COST, draws: int = BOOTSTRAP_DRAWS,
                   seed: int = BOOTSTRAP_SEED, strata: Strata = PHASE_SIGNS) -> dict:
    """mode's blocks (each {"mode", strata.field, "p50"/"p99": {"ratio"}}): every ratio in
    order, their geometric mean and median, the geometric mean by stratum, the stratified
    bootstrap's 90 % interval and the verdict against 1 + target (this mode alone; see
    decide for the A/A's say). Fewer than strata.min_blocks blocks in any stratum: no
    interval, "undecided"."""
    rows = [(b[strata.field], b[f"p{q}"]["ratio"]) for b in blocks
            if b["mode"] == mode and b.get(f"p{q}") and b[f"p{q}"].get("ratio")]
    limit = 1 + target
    out: dict = {"mode": mode, "q": q, "blocks": len(rows), "limit": round(limit, 3),
                 "ratios": [r for _s, r in rows]}
    by_stratum = {s: np.log([r for t, r in rows if t == s]) for s in strata.labels}
    if not rows:
        return {**out, "verdict": "no data"}
    logs = np.log([r for _s, r in rows])
    out["geomean"] = round(math.exp(float(logs.mean())), 4)
    out["median"] = round(statistics.median(out["ratios"]), 4)
    sign_bound = median_bounds(out["ratios"])
    out["median_sign_test_bound"] = None if sign_bound is None else \
        [round(v, 4) for v in sign_bound]
    out[strata.summary_key] = {strata.labels[s]: round(math.exp(float(v.mean())), 4)
                               if len(v) else None for s, v in by_stratum.items()}
    if min(len(v) for v in by_stratum.values()) < strata.min_blocks:
        return {**out, "interval": None, "verdict": "undecided"}
    rng = np.random.default_rng(seed)
    # each draw: as many blocks of each stratum as there were, resampled within it
    draws_log = np.zeros(draws)
    for v in by_stratum.values():
        picked = v[rng.integers(0, len(v), (draws, len(v)))]
        if strata.rescaled:
            picked = v.mean() + math.sqrt(len(v) / (len(v) - 1)) * (picked - v.mean())
        draws_log += picked.sum(axis=1)
    means = np.exp(draws_log / len(rows))
    lo, hi = (float(x) for x in np.quantile(means, [ALPHA, 1 - ALPHA]))
    out["interval"] = [round(lo, 4), round(hi, 4)]
    out["confidence"] = 1 - 2 * ALPHA
    out["verdict"] = "met" if hi <= limit else "missed" if lo > limit else "undecided"
    return out


def aa_tight(aa: Mapping | None, target: float = TARGET_COST, twin: str = TWIN
             ) -> tuple[bool, str]:
    """Whether the A/A pair's summary (blocks_summary of the twin mode) resolves the target:
    its interval contains 1 and lies within [1 - target, 1 + target]; and why not."""
    if aa is None:
        return False, f"no A/A pair ({twin}) in the run"
    interval = aa.get("interval")
    if interval is None:
        return False, f"A/A: {aa.get('blocks', 0)} blocks, too few for an interval"
    lo, hi = interval
    if not lo <= 1.0 <= hi:
        return False, f"A/A interval {lo}-{hi} does not contain 1"
    if lo < 1 - target or hi > 1 + target:
        return False, f"A/A interval {lo}-{hi} wider than 1 -/+ {target}"
    return True, f"A/A interval {lo}-{hi} within 1 -/+ {target}"


def decide(summary: Mapping, aa: Mapping | None, target: float = TARGET_COST,
           twin: str = TWIN) -> dict:
    """A mode's verdict with the A/A pair's say: its own verdict when the A/A pair is tight,
    else "undecided" (never met nor missed from a design that cannot resolve the target)."""
    tight, why = aa_tight(aa, target, twin)
    verdict = summary["verdict"] if tight else "undecided"
    return {"verdict": verdict, "own_verdict": summary["verdict"], "aa_tight": tight,
            "aa_reason": why}


def mode_verdicts(blocks: Sequence[Mapping], modes: Sequence[str], base: str, twin: str,
                  target: float = TARGET_COST, strata: Strata = PHASE_SIGNS) -> dict:
    """Per mode beside `base` its blocks' p99 and p50 summaries, and per mode but the twin
    its verdict, the twin's (A/A) p99 deciding whether any verdict stands."""
    summaries = {m: {f"p{q}": blocks_summary(blocks, m, q, target, strata=strata)
                     for q in (99, 50)} for m in modes if m != base}
    aa = summaries.get(twin, {}).get("p99")
    return {"summary": summaries,
            "decided": {m: decide(s["p99"], aa, target, twin) for m, s in summaries.items()
                        if m != twin}}
