"""Across-robot against within-robot relations of a `--split K` replay, and why the ratio is
what it is: the same sets scored on a single-robot run, and both by the relation's time gap.

    python3 -m bench.split_relations --split-run DIR [--single-run DIR]

DIR: the out folder of `mrmap replay LOG --relations R --split K` (its report.json says the
log, the relations and the segments; its trajectory.tum is scored) and of the same log
replayed as one robot (`--single-run`, scored on the split run's two sets). A relation is
*within* when both its stamps fall in one segment, *across* otherwise (issue 12's target:
across <= 1.3x within). An across relation joins two times at least a segment apart, so it
is scored against within relations of the same time gap too: per gap bin the within mean,
weighted by the across relations' share of the bins both sets fill (`gap_matched_ratio`);
`composition_ratio` is the plain ratio the run would score if every across relation were as
good as the within ones of its gap (a bin without within relations takes the nearest shorter
bin's within mean): what the two sets' gaps alone make of it, the floor the target is set
against.
With a single-robot run, `excess` compares the two relation by relation: how much worse the
split run is on each set, and what share of the across excess the worst tenth of the across
relations carries (near 1 or above: a few places, not the whole map).
The last line is one JSON object; `meets_1_3` says whether the plain ratio is within 1.3.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

GAP_BINS_S = (0.0, 1.0, 10.0, 100.0, 300.0, 1000.0, np.inf)  # [s] relation |t_j - t_i|
TARGET = 1.3


def relation_errors(stamps, poses, relations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(translational error [m] per relation, covered mask) of a trajectory (stamps [n] [s],
    poses [n, 3]) on relations [k, 5] (t_i, t_j, dx, dy, dyaw)."""
    from mrmap.mapping.kummerle import poses_at, relative_errors

    pi, ok_i = poses_at(stamps, poses, relations[:, 0])
    pj, ok_j = poses_at(stamps, poses, relations[:, 1])
    eps_t, _ = relative_errors(pi, pj, relations[:, 2:5])
    return eps_t, ok_i & ok_j


def by_gap(errors: np.ndarray, gaps: np.ndarray, across: np.ndarray) -> dict:
    """Within / across mean error [m] and counts per time-gap bin, the plain ratio, the
    gap-matched one (across mean over the bins both sets fill / the within means weighted
    by the across counts of those bins) and the composition ratio (see the module
    docstring)."""
    bins = []
    expected = total = n_matched = 0.0
    as_within = 0.0  # across relations scored at their bin's within mean, summed [m]
    within_below = None  # the within mean of the longest bin so far that has within ones
    for lo, hi in zip(GAP_BINS_S[:-1], GAP_BINS_S[1:], strict=True):
        inside = (gaps >= lo) & (gaps < hi)
        w, a = inside & ~across, inside & across
        bins.append({"gap_s": [lo, None if np.isinf(hi) else hi],
                     "within_n": int(w.sum()), "across_n": int(a.sum()),
                     "within_m": float(errors[w].mean()) if w.any() else None,
                     "across_m": float(errors[a].mean()) if a.any() else None})
        if w.any():
            within_below = float(errors[w].mean())
        if a.any() and within_below is not None:
            as_within += a.sum() * within_below
        if w.any() and a.any():
            expected += a.sum() * errors[w].mean()
            total += errors[a].sum()
            n_matched += a.sum()
    within = float(errors[~across].mean()) if (~across).any() else float("nan")
    across_m = float(errors[across].mean()) if across.any() else float("nan")
    return {"within_m": within, "across_m": across_m, "ratio": across_m / within,
            "gap_matched_ratio": float(total / expected) if expected > 0 else None,
            "composition_ratio": float(as_within / across.sum() / within)
            if across.any() and within > 0 else None,
            "across_in_matched_bins": int(n_matched), "across_n": int(across.sum()),
            "bins": bins}


def excess(split_errors: np.ndarray, single_errors: np.ndarray, across: np.ndarray,
           worst_share: float = 0.1) -> dict:
    """The split run's error [m] minus the single run's, relation by relation (the same
    relations, both covered): its mean on each set, and the share of the across excess's sum
    that the worst `worst_share` of the across relations (by their excess) carry."""
    d = split_errors - single_errors
    a = np.sort(d[across])[::-1]
    k = max(1, int(round(worst_share * a.size)))
    total = float(a.sum())
    return {"within_excess_m": float(d[~across].mean()) if (~across).any() else None,
            "across_excess_m": float(a.mean()) if a.size else None,
            "worst_share": worst_share,
            "worst_share_of_across_excess": float(a[:k].sum() / total) if total > 0 else None}


def run_errors(run: Path, relations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(translational error [m] per relation, covered mask) of a run's trajectory.tum."""
    from mrmap.protocol.tum import read_tum

    stamps, poses = read_tum(run / "trajectory.tum")
    return relation_errors(stamps, poses, relations)


def score_run(run: Path, relations: np.ndarray, starts: np.ndarray) -> dict:
    from mrmap.deploy.replay import segment_of

    errors, ok = run_errors(run, relations)
    rel = relations[ok]
    across = segment_of(rel[:, 0], starts) != segment_of(rel[:, 1], starts)
    return by_gap(errors[ok], np.abs(rel[:, 1] - rel[:, 0]), across)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split-run", type=Path, required=True)
    ap.add_argument("--single-run", type=Path, default=None)
    args = ap.parse_args(argv)
    from mrmap.deploy.replay import span_relations
    from mrmap.protocol.carmen import read_relations
    from mrmap.protocol.log_files import read_log

    report = json.loads((args.split_run / "report.json").read_text())
    log = read_log(Path(report["log"]))  # the replay's scans: segments index the kept ones
    relations = read_relations(Path(report["options"]["relations"]))
    first, stop = report["span"]
    relations = span_relations(relations, log.scan_stamps[first:stop])
    starts = log.scan_stamps[sorted(a for a, _b in report["segments"].values())]
    out = {"split_run": str(args.split_run), "segments": len(starts),
           "split": score_run(args.split_run, relations, starts)}
    if args.single_run is not None:
        out["single_run"] = str(args.single_run)
        out["single"] = score_run(args.single_run, relations, starts)
        from mrmap.deploy.replay import segment_of

        (e_split, ok_split), (e_single, ok_single) = (
            run_errors(args.split_run, relations), run_errors(args.single_run, relations))
        both = ok_split & ok_single
        across = segment_of(relations[:, 0], starts) != segment_of(relations[:, 1], starts)
        out["excess"] = excess(e_split[both], e_single[both], across[both])
    for key in ("split", "single"):
        if key in out:
            r = out[key]
            print(f"{key:6s}: within {r['within_m']:.4f} m, across {r['across_m']:.4f} m, "
                  f"ratio {r['ratio']:.2f}; gap-matched {r['gap_matched_ratio']:.2f} "
                  f"({r['across_in_matched_bins']} of {r['across_n']} across relations "
                  f"have within ones of their gap); from the gaps alone "
                  f"{r['composition_ratio']:.2f}", file=sys.stderr)
    if "excess" in out:
        x = out["excess"]
        print(f"excess: split - single {x['within_excess_m']:+.4f} m within, "
              f"{x['across_excess_m']:+.4f} m across; the worst {x['worst_share']:.0%} of the "
              f"across relations carry {x['worst_share_of_across_excess']:.0%} of it",
              file=sys.stderr)
    out["meets_1_3"] = bool(out["split"]["ratio"] <= TARGET)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
