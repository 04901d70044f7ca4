"""Loop closure: solver time, matcher and re-render rates, and what it does on a real log.

    python3 -m bench.loops [--log intel.recon.clf.gz --relations intel.relations]
                           [--max-scans N] [--no-replay] [--no-before] [--out out/bench_loops]

1. The pose graph (mapping.posegraph, gtsam iSAM2) on synthetic graphs of 1,000 and 10,000
   nodes (a chain around a spiral, a closure every 25 nodes to a node 200 back, 2 % of the
   closures wrong by metres): the first update of the whole graph (batch) and the median
   update after one more node with one closure (incremental), in ms.
2. The serial replay of the log (default intel) with loop closure as configured now
   (`loops`), with the settings before issue 12's speed work (`before`: a re-render after
   every optimization, see BEFORE) and without loop closure (`none`), side by side in one
   run (`--no-before` leaves out `before`): the loop closure's CPU seconds over the run
   without (`after_vs_before` compares them), the Kümmerle translational / rotational
   means of all (and their ratios), the
   closures searched / accepted / rejected (low score, ambiguous), candidates matched per
   second of matcher time, bounds and leaves scored per second, likelihood grids built per
   second, tiles re-rendered per second of re-render time, scans per CPU second of both runs.
The last line is one JSON object; `meets` says which targets each figure reaches.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from mrmap.mapping.posegraph import PoseGraph
from mrmap.protocol import se2

DATASETS = Path(__file__).resolve().parents[2] / "shared" / "datasets"
TARGETS = {"intel_trans_mean_m": 0.040, "incremental_ms_10000": 50.0,
           "trans_ratio_loops_vs_none": 1.0,
           # issue 12: loop closure's own CPU (replay CPU minus the run without) several
           # times cheaper than before, at no more than 5 % more error
           "loop_cpu_ratio_after_vs_before": 0.33, "trans_ratio_after_vs_before": 1.05}
# the loop closer's settings before the speed work: re-render after every optimization,
# the ambiguity search above min_score
BEFORE = {"rerender_correction_xy": 0.0, "rerender_correction_theta": 0.0,
          "rerender_every_nodes": 0, "ambiguity_floor": False}


def synthetic_graph(n: int, rng: np.random.Generator, wrong_fraction: float = 0.02):
    """(graph with n nodes, truth [n, 3]): a spiral chain with closures as described above."""
    truth = []
    for k in range(n):
        a = 0.05 * k
        r = 5.0 + 0.002 * k
        truth.append((r * math.cos(a), r * math.sin(a), a + math.pi / 2))
    truth = np.asarray(truth)
    graph = PoseGraph()
    for k in range(n):
        guess = truth[k] + rng.normal(0, 0.05, 3)
        graph.add_node(truth[0] if k == 0 else guess, anchored=k == 0)
        if k:
            rel = np.asarray(se2.between(tuple(truth[k - 1]), tuple(truth[k])))
            graph.add_odometry(k - 1, k, rel + rng.normal(0, [0.01, 0.01, 0.003]),
                               (0.02, 0.02, 0.006))
        if k >= 200 and k % 25 == 0:
            _closure(graph, truth, k - 200, k, rng, wrong_fraction)
    return graph, truth


def _closure(graph, truth, j, i, rng, wrong_fraction):
    rel = np.asarray(se2.between(tuple(truth[j]), tuple(truth[i])))
    if rng.random() < wrong_fraction:
        rel = rel + rng.uniform(-2, 2, 3)
    graph.add_closure(j, i, rel + rng.normal(0, [0.01, 0.01, 0.003]), (0.03, 0.03, 0.01))


def time_solver(n: int, seed: int = 0, increments: int = 5) -> dict:
    rng = np.random.default_rng(seed)
    graph, truth = synthetic_graph(n, rng)
    t0 = time.perf_counter()
    poses = graph.optimize()
    batch = time.perf_counter() - t0
    err = float(np.median(np.hypot(*(poses[:, :2] - truth[:, :2]).T)))
    steps = []
    last = truth[-1]
    for _ in range(increments):
        nxt = se2.compose(tuple(last), (0.25, 0.0, 0.05))
        i = graph.add_node(nxt)
        graph.add_odometry(i - 1, i, (0.25, 0.0, 0.05), (0.02, 0.02, 0.006))
        graph.add_closure(i - 200, i, se2.between(graph.pose(i - 200), nxt), (0.03, 0.03, 0.01))
        t0 = time.perf_counter()
        graph.optimize()
        steps.append(time.perf_counter() - t0)
        last = nxt
    return {"nodes": n, "batch_ms": round(1e3 * batch, 1),
            "incremental_ms": round(1e3 * float(np.median(steps)), 2),
            "median_error_m": round(err, 4)}


def replay_pair(log: Path, relations: Path | None, max_scans: int | None, out: Path,
                before: bool = True) -> dict:
    from mrmap.deploy.replay import ReplayOptions, run_replay
    from mrmap.mapping.loop_closure import LoopClosureConfig

    out_fig = {}
    runs = [("loops", True, None), ("none", False, None)]
    if before:
        runs.insert(1, ("before", True, LoopClosureConfig(**BEFORE)))
    for name, loops, config in runs:
        opts = ReplayOptions(log=log, relations=relations, serial=True, max_scans=max_scans,
                             out=out / name, progress=False, loop_closure=loops,
                             loop_config=config)
        t0 = time.process_time()
        report = run_replay(opts)
        cpu = time.process_time() - t0
        k = report.get("kummerle") or {}
        fig = {"trans_mean_m": k.get("trans_mean_m"), "rot_mean_deg": k.get("rot_mean_deg"),
               "scans_per_cpu_s": report.get("scans_per_cpu_s"), "process_cpu_s": round(cpu, 1)}
        lc = report.get("loop_closure")
        if lc:
            fig.update({
                "nodes": lc["nodes"], "searched": lc["searched"],
                "candidates": lc["candidates"], "accepted": lc["accepted"],
                "rejected_score": lc["rejected_score"],
                "rejected_ambiguous": lc["rejected_ambiguous"],
                "optimizations": lc["optimizations"],
                "candidates_per_s": _rate(lc["candidates"], lc["match_s"]),
                "poses_scored_per_s": _rate(lc["poses_scored"], lc["match_s"]),
                "optimize_ms_mean": _rate(1e3 * lc["optimize_s"], lc["optimizations"]),
                "tiles_rerendered": lc["tiles_rerendered"],
                "tiles_rerendered_per_s": _rate(lc["tiles_rerendered"], lc["rerender_s"]),
                "rerenders": lc["rerenders"],
                "rerender_s": round(lc["rerender_s"], 2), "match_s": round(lc["match_s"], 2),
                "submap_s": round(lc["submap_s"], 2)})
            online = report.get("kummerle_online") or {}
            fig["online_trans_mean_m"] = online.get("trans_mean_m")
        out_fig[name] = fig
    a, b = out_fig["loops"]["trans_mean_m"], out_fig["none"]["trans_mean_m"]
    if a is not None and b:
        out_fig["trans_ratio_loops_vs_none"] = round(a / b, 3)
    if before:
        out_fig["after_vs_before"] = compare(out_fig)
    return out_fig


def compare(fig: dict) -> dict:
    """Ratios after / before of the loop closure's own CPU, its parts and the error."""
    none_cpu = fig["none"]["process_cpu_s"]
    a, b = fig["loops"], fig["before"]
    out = {"loop_cpu_s_after": round(a["process_cpu_s"] - none_cpu, 1),
           "loop_cpu_s_before": round(b["process_cpu_s"] - none_cpu, 1)}
    out["loop_cpu_ratio"] = _rate(out["loop_cpu_s_after"], out["loop_cpu_s_before"], 3)
    for k in ("rerender_s", "match_s", "submap_s", "trans_mean_m", "online_trans_mean_m"):
        if a.get(k) is not None and b.get(k):
            out[k.removesuffix("_m").removesuffix("_s") + "_ratio"] = round(a[k] / b[k], 3)
    out["optimize_ms_mean"] = [a.get("optimize_ms_mean"), b.get("optimize_ms_mean")]
    return out


def _rate(a, b, digits=1):
    return round(a / b, digits) if b else None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--log", type=Path, default=DATASETS / "intel" / "intel.recon.clf.gz")
    p.add_argument("--relations", type=Path, default=DATASETS / "intel" / "intel.relations")
    p.add_argument("--max-scans", type=int, default=None)
    p.add_argument("--no-replay", action="store_true", help="only the solver timings")
    p.add_argument("--no-before", action="store_true",
                   help="leave out the replay with the settings before the speed work")
    p.add_argument("--out", type=Path, default=Path("out/bench_loops"))
    args = p.parse_args(argv)
    figures = {}
    for n in (1000, 10000):
        s = time_solver(n)
        print(f"pose graph {n:6d} nodes: batch {s['batch_ms']:.0f} ms, incremental "
              f"{s['incremental_ms']:.1f} ms, median error {s['median_error_m'] * 100:.1f} cm")
        figures[f"solver_{n}"] = s
    if not args.no_replay:
        rel = args.relations if args.relations and args.relations.exists() else None
        figures["replay"] = replay_pair(args.log, rel, args.max_scans, args.out,
                                        not args.no_before)
        for name in ("loops", "before", "none"):
            if name in figures["replay"]:
                print(f"replay {name}: {figures['replay'][name]}")
    meets = {"incremental_ms_10000": figures["solver_10000"]["incremental_ms"]
             <= TARGETS["incremental_ms_10000"]}
    rp = figures.get("replay")
    if rp and rp["loops"]["trans_mean_m"] is not None:
        meets["intel_trans_mean_m"] = rp["loops"]["trans_mean_m"] <= TARGETS["intel_trans_mean_m"]
        meets["trans_ratio_loops_vs_none"] = (rp.get("trans_ratio_loops_vs_none", 9)
                                              <= TARGETS["trans_ratio_loops_vs_none"])
        cmp = rp.get("after_vs_before")
        if cmp and cmp["loop_cpu_ratio"] is not None and cmp.get("trans_mean_ratio"):
            meets["loop_cpu_ratio_after_vs_before"] = (
                0 < cmp["loop_cpu_ratio"] <= TARGETS["loop_cpu_ratio_after_vs_before"])
            meets["trans_ratio_after_vs_before"] = (
                cmp["trans_mean_ratio"] <= TARGETS["trans_ratio_after_vs_before"])
    figures["targets"] = TARGETS
    figures["meets"] = meets
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
