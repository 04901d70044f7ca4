"""Scan-matcher throughput and accuracy on recorded office_maze scans.

    python3 -m bench.matchers [--scans 2000] [--sigma-xy 0.02] [--sigma-theta 0.02] [--seed 0]

Builds the map with RegisterScan at the true poses (all robots, gated 0.1 m / 0.05 rad), then
matches scans from their true poses perturbed by Gaussian noise (sigma_xy [m] per axis,
sigma_theta [rad]; the defaults are several times the per-scan odometry error at 40 Hz) and
times match_hector and match_gmapping on one core (hector's iterations are Gauss-Newton
steps, gmapping's are score evaluations; gmapping_border is gmapping with thick_wall_border
on). scans/s = 1 / median per-scan time (best of 3 passes per scan); the wall rate over a
whole pass is printed beside it. Also the mean pose error before/after matching; the last
line is one JSON object of the figures.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from mrmap.mapping.config import GMappingConfig, HectorConfig, RegisterConfig
from mrmap.mapping.gating import RegistrationGate
from mrmap.mapping.gmapping import match_gmapping
from mrmap.mapping.grid import TileStore
from mrmap.mapping.hector import match_hector
from mrmap.mapping.register import register_scan
from mrmap.protocol.messages import Scan

if not __package__:  # run as `python bench/NAME.py`: `bench` lives in the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def build_map(rec: dict) -> tuple[TileStore, list[tuple[Scan, tuple]]]:
    """The map from every robot's scans at its true poses, and all (scan, true pose)."""
    store = TileStore()
    samples = []
    for rid in (str(r) for r in rec["robot_ids"]):
        gate = RegistrationGate(0.1, 0.05)
        for ranges, truth, stamp in zip(rec[f"{rid}/ranges"], rec[f"{rid}/truth"],
                                        rec[f"{rid}/stamps"], strict=True):
            scan = Scan(float(stamp), float(rec["angle_min"]), float(rec["angle_increment"]),
                        float(rec["range_min"]), float(rec["range_max"]), ranges)
            pose = tuple(float(v) for v in truth)
            if gate.should_register(pose):
                register_scan(store, pose, scan, RegisterConfig())
            samples.append((scan, pose))
    return store, samples


def _errors(poses, truths) -> tuple[float, float]:
    p, t = np.asarray(poses), np.asarray(truths)
    dxy = np.hypot(p[:, 0] - t[:, 0], p[:, 1] - t[:, 1])
    dth = np.abs((p[:, 2] - t[:, 2] + math.pi) % (2 * math.pi) - math.pi)
    return float(dxy.mean()), float(np.degrees(dth).mean())


def time_matcher(match, store, scans, guesses, params, repeats: int = 3) -> dict:
    """Time match over all scans, `repeats` passes. Per scan the fastest pass counts; the
    rate is 1 / median of those per-scan times (robust to other processes taking the core
    for a while, which the plain wall rate is not -- it is reported beside)."""
    match(store, scans[0], guesses[0], params)  # compile / load the cache
    per_scan = np.full(len(scans), np.inf)
    wall = math.inf
    poses = []
    iterations = []
    for _ in range(repeats):
        poses, iterations = [], []
        t_pass = time.perf_counter()
        for k, (s, g) in enumerate(zip(scans, guesses, strict=True)):
            t0 = time.perf_counter()
            r = match(store, s, g, params)
            per_scan[k] = min(per_scan[k], time.perf_counter() - t0)
            poses.append(r.pose)
            iterations.append(r.iterations)
        wall = min(wall, time.perf_counter() - t_pass)
    return {"rate": 1.0 / float(np.median(per_scan)), "wall_rate": len(scans) / wall,
            "poses": poses, "iterations": float(np.mean(iterations))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scans", type=int, default=2000)
    ap.add_argument("--sigma-xy", type=float, default=0.02)
    ap.add_argument("--sigma-theta", type=float, default=0.02)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    from bench.record import load_or_record

    rec = load_or_record("office_maze", 3, 120.0, 0, progress=lambda m: print(m, file=sys.stderr))
    t0 = time.perf_counter()
    store, samples = build_map(rec)
    print(f"map: {sum(g.n for g in store.levels)} tiles from {len(samples)} scans "
          f"in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    rng = np.random.default_rng(args.seed)
    pick = rng.choice(len(samples), size=min(args.scans, len(samples)), replace=False)
    scans = [samples[k][0] for k in pick]
    truths = [samples[k][1] for k in pick]
    noise = rng.normal(0.0, 1.0, (len(pick), 3)) * [args.sigma_xy, args.sigma_xy,
                                                     args.sigma_theta]
    guesses = [tuple(np.add(t, d)) for t, d in zip(truths, noise, strict=True)]
    beams = int(scans[0].ranges.shape[0])
    before = _errors(guesses, truths)
    print(f"{len(scans)} scans, {beams} beams; guess error {before[0] * 100:.2f} cm, "
          f"{before[1]:.2f} deg")

    figures = {"scans": len(scans), "beams": beams, "sigma_xy_m": args.sigma_xy,
               "sigma_theta_rad": args.sigma_theta,
               "guess_error_m": round(before[0], 5), "guess_error_deg": round(before[1], 4)}
    for name, match, params in (("hector", match_hector, HectorConfig()),
                                ("gmapping", match_gmapping, GMappingConfig()),
                                ("gmapping_border", match_gmapping,
                                 GMappingConfig(thick_wall_border=True))):
        timing = time_matcher(match, store, scans, guesses, params, repeats=3)
        err = _errors(timing["poses"], truths)
        print(f"{name:14s} {timing['rate']:9.0f} scans/s (wall {timing['wall_rate']:.0f}/s, "
              f"{timing['iterations']:.1f} iterations/scan)   error after {err[0] * 100:.2f} cm,"
              f" {err[1]:.3f} deg")
        figures[f"{name}_scans_per_s"] = round(timing["rate"], 1)
        figures[f"{name}_wall_scans_per_s"] = round(timing["wall_rate"], 1)
        figures[f"{name}_iterations_per_scan"] = round(timing["iterations"], 2)
        figures[f"{name}_error_m"] = round(err[0], 5)
        figures[f"{name}_error_deg"] = round(err[1], 4)
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
