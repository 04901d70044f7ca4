"""RegisterScan throughput on recorded office_maze scans (all levels, at the true poses).

    python3 -m bench.register [--scans 3000] [--repeats 3] [--synthetic] [--usable-range M]
                              [--compare FILE [--compare-repeats N]]

Registers scans of all robots in time order into one TileStore, on one core:
- `cold`: into a fresh store (includes allocating the tiles the scans reach),
- `warm`: the same scans again into the now-allocated store (the steady state of a map
  server whose map already covers the area), one `register_scan` call per scan,
- `batch`: the same through `register_scans` (one numba call for all),
- `naive`: the baseline, a plain numba Bresenham per beam and per level straight into the
  tiles, no once-per-scan rule and no prob refresh (so it does less than RegisterScan).
- `--compare FILE`: another version of RegisterScan (a copy of the mapping/register/ package,
  e.g. DIR/mapping/register after `git archive REV mapping/register | tar -x -C DIR`, or,
  before the package, a single file from `git show REV:mapping/register.py > FILE`) timed the
  same way in the same run, interleaved
  repeat by repeat with this one, alternating which goes first (the machine is shared and
  noisy: only side-by-side ratios mean much; best vs best and the median of the per-repeat
  ratios are reported, `--compare-repeats N` for more pairs); its maps are checked to be
  identical to this version's, tile by tile. Do not pass the live mapping/register.py
  itself: it would be compiled under another module name into the same numba cache.
Times are CPU time of this process (time.process_time: the machine is shared, so wall time
would count other processes' turns). Prints scans/s, us/scan and cells updated per scan;
the last line is one JSON object.
`--synthetic` ray-casts a simple office of segments instead of the recording.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from numba import njit

from mrmap.mapping.config import RegisterConfig
from mrmap.mapping.grid import TileStore
from mrmap.mapping.register import register_scan, register_scans, scan_raster
from mrmap.protocol.messages import Scan

if not __package__:  # run as `python bench/NAME.py`: `bench` lives in the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def recorded_scans(n_scans: int) -> tuple[list[Scan], np.ndarray, str]:
    from bench.record import load_or_record

    rec = load_or_record("office_maze", 3, 120.0, 0,
                         progress=lambda m: print(m, file=sys.stderr))
    rows = []
    for rid in (str(r) for r in rec["robot_ids"]):
        for stamp, ranges, truth in zip(rec[f"{rid}/stamps"], rec[f"{rid}/ranges"],
                                        rec[f"{rid}/truth"], strict=True):
            rows.append((float(stamp), ranges, truth))
    rows.sort(key=lambda r: r[0])
    step = max(1, len(rows) // n_scans)  # spread over the whole run
    rows = rows[::step][:n_scans]
    a0, da = float(rec["angle_min"]), float(rec["angle_increment"])
    r0, r1 = float(rec["range_min"]), float(rec["range_max"])
    scans = [Scan(s, a0, da, r0, r1, np.ascontiguousarray(r, np.float32)) for s, r, _ in rows]
    return scans, np.array([t for _, _, t in rows], dtype=np.float64), "office_maze"


def synthetic_scans(n_scans: int, seed: int = 0) -> tuple[list[Scan], np.ndarray, str]:
    """A 12 m x 8 m office with walls between rooms, ray-cast in numpy (541 beams / 270 deg)."""
    segs = np.array([[0, 0, 12, 0], [12, 0, 12, 8], [12, 8, 0, 8], [0, 8, 0, 0],
                     [4, 0, 4, 3], [4, 5, 4, 8], [8, 0, 8, 3.5], [8, 5, 8, 8],
                     [0, 4, 2.5, 4], [9.5, 4, 12, 4], [5.5, 6, 6.5, 6]], dtype=np.float64)
    rng = np.random.default_rng(seed)
    n_beams, fov, rmax = 541, math.radians(270.0), 30.0
    a_rel = -fov / 2 + fov / (n_beams - 1) * np.arange(n_beams)
    scans, poses = [], []
    t = np.linspace(0, 1, n_scans)
    path = np.column_stack([1 + 10 * t, 4.5 + 1.5 * np.sin(12 * t), 0.3 * np.cos(9 * t)])
    for k, (x, y, th) in enumerate(path):
        a = th + a_rel
        dx, dy = np.cos(a)[:, None], np.sin(a)[:, None]
        ex, ey = segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1]
        qx, qy = segs[:, 0] - x, segs[:, 1] - y
        den = dx * ey - dy * ex
        with np.errstate(divide="ignore", invalid="ignore"):
            tr = (qx * ey - qy * ex) / den
            us = (qx * dy - qy * dx) / den
        tr = np.where((np.abs(den) > 1e-12) & (tr > 0) & (us >= 0) & (us <= 1), tr, np.inf)
        r = np.minimum(tr.min(axis=1), rmax) + rng.normal(0, 0.005, n_beams)
        scans.append(Scan(float(k) / 40, -fov / 2, fov / (n_beams - 1), 0.1, rmax,
                          r.astype(np.float32)))
        poses.append((x, y, th))
    return scans, np.array(poses), "synthetic_office"


@njit(cache=True, error_model="numpy")
def _naive_register(poses, ranges, angle_min, angle_inc, range_min, range_max, lo_free,
                    lo_occ, lo_min, lo_max, max_clear, usable, res, tile_size, indices,
                    origins, pools):
    """The baseline: every beam traced with Bresenham at every level on its own; each cell
    on the way gets a free update per beam, the end cell of a hit an occupied one."""
    for k in range(poses.shape[0]):
        x, y, th = poses[k, 0], poses[k, 1], poses[k, 2]
        for lv in range(len(pools)):
            c = res * (1 << lv)
            index = indices[lv]
            pool = pools[lv]
            tx0 = origins[lv, 0]
            ty0 = origins[lv, 1]
            i0 = math.floor(x / c)
            j0 = math.floor(y / c)
            for b in range(ranges.shape[1]):
                r = ranges[k, b]
                if not r >= range_min:
                    continue
                hit = r < range_max and r < usable
                length = r if hit else min(min(r, range_max), max_clear)
                a = th + angle_min + angle_inc * b
                i1 = math.floor((x + length * math.cos(a)) / c)
                j1 = math.floor((y + length * math.sin(a)) / c)
                dx = abs(i1 - i0)
                dy = -abs(j1 - j0)
                sx = 1 if i0 < i1 else -1
                sy = 1 if j0 < j1 else -1
                err = dx + dy
                i = i0
                j = j0
                while True:
                    last = i == i1 and j == j1
                    d = (lo_occ if hit else lo_free) if last else lo_free
                    if not last or hit:
                        tx = i // tile_size
                        ty = j // tile_size
                        s = index[ty - ty0, tx - tx0]
                        ci = i - tx * tile_size
                        cj = j - ty * tile_size
                        pool[s, cj, ci] = min(max(pool[s, cj, ci] + d, lo_min), lo_max)
                    if last:
                        break
                    e2 = 2 * err
                    if e2 >= dy:
                        err += dy
                        i += sx
                    if e2 <= dx:
                        err += dx
                        j += sy


def time_naive(store: TileStore, scans, poses, params: RegisterConfig) -> float:
    """Seconds for the baseline over all scans (on copies of the pools of an allocated
    store: the baseline assumes every tile exists)."""
    g = store.geometry
    ranges = np.stack([s.ranges for s in scans]).astype(np.float32)
    indices = tuple(lv.index for lv in store.levels)
    origins = np.array([(lv.tx0, lv.ty0) for lv in store.levels], dtype=np.int64)
    pools = tuple(lv.logodds[: max(lv.n, 1)].copy() for lv in store.levels)
    s0 = scans[0]
    args = (s0.angle_min, s0.angle_increment, s0.range_min, s0.range_max,
            np.float32(params.logodds_free), np.float32(params.logodds_occupied),
            np.float32(params.logodds_min), np.float32(params.logodds_max),
            params.max_range_clear, params.usable_range, g.resolution, g.tile_size, indices,
            origins, pools)
    _naive_register(poses[:1], ranges[:1], *args)  # compile
    t0 = time.process_time()
    _naive_register(poses, ranges, *args)
    return time.process_time() - t0


def load_register_module(path: str):
    """A register module from a file, imported as part of the mapping package (its relative
    imports resolve there)."""
    name = "mrmap.mapping._register_compare"
    import mrmap.mapping.register as live

    if Path(path).resolve() == Path(live.__file__).resolve():
        raise SystemExit("--compare: pass a copy (git show REV:mapping/register.py > FILE), "
                         "not the live mapping/register.py: compiled under another module "
                         "name into the same numba cache, it breaks later imports")
    where = Path(path).resolve()
    if where.is_dir():  # a copy of the mapping/register/ package
        if where == Path(live.__file__).resolve().parent:
            raise SystemExit("--compare: pass a copy of mapping/register/, not the live one")
        spec = importlib.util.spec_from_file_location(
            name, where / "__init__.py", submodule_search_locations=[str(where)])
    else:  # a single-file version (before the package)
        spec = importlib.util.spec_from_file_location(name, where)
    if spec is None or spec.loader is None:
        raise SystemExit(f"--compare: cannot import {path}")
    mod = importlib.util.module_from_spec(spec)
    mod.__package__ = name if where.is_dir() else "mrmap.mapping"
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def same_maps(a: TileStore, b: TileStore) -> bool:
    """Same tiles with the same log-odds, probabilities and versions (slots may differ)."""
    for ga, gb in zip(a.levels, b.levels, strict=True):
        if ga.n != gb.n:
            return False
        for tx, ty, sa in ga.tiles():
            sb = gb.slot(tx, ty)
            if sb < 0 or ga.versions[sa] != gb.versions[sb] or \
                    not np.array_equal(ga.logodds[sa], gb.logodds[sb]) or \
                    not np.array_equal(ga.prob[sa], gb.prob[sb]):
                return False
    return a.pop_dirty() == b.pop_dirty()


def time_module(mod, scans, poses, params, store: TileStore) -> tuple[float, float]:
    """(seconds for register_scan over all scans, seconds for one register_scans call)."""
    t0 = time.process_time()
    for s, p in zip(scans, poses, strict=True):
        mod.register_scan(store, (p[0], p[1], p[2]), s, params)
    single = time.process_time() - t0
    t0 = time.process_time()
    mod.register_scans(store, poses, scans, params)
    return single, time.process_time() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scans", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--synthetic", action="store_true")
    ap.add_argument("--usable-range", type=float, default=RegisterConfig().usable_range,
                    help="RegisterConfig.usable_range [m]: longer hits count as no-hit")
    ap.add_argument("--compare", metavar="FILE",
                    help="another mapping/register.py to time side by side with this one")
    ap.add_argument("--compare-repeats", type=int, default=0,
                    help="side-by-side repeats (default --repeats); on a noisy machine use"
                         " more: the median ratio of the pairs is reported too")
    args = ap.parse_args(argv)
    scans, poses, source = (synthetic_scans(args.scans) if args.synthetic
                            else recorded_scans(args.scans))
    n = len(scans)
    params = RegisterConfig(usable_range=args.usable_range)
    # compile / load the kernels' cache outside the timings
    warm_up = TileStore()
    register_scan(warm_up, tuple(poses[0]), scans[0], params)
    register_scans(warm_up, poses[:2], scans[:2], params)

    store = TileStore()
    t0 = time.process_time()
    for s, p in zip(scans, poses, strict=True):
        register_scan(store, (p[0], p[1], p[2]), s, params)
    cold = time.process_time() - t0
    raster = scan_raster(store)

    warm = math.inf
    touched = np.zeros(store.geometry.levels)
    for _ in range(args.repeats):
        touched[:] = 0
        t0 = time.process_time()
        for s, p in zip(scans, poses, strict=True):
            register_scan(store, (p[0], p[1], p[2]), s, params)
        warm = min(warm, time.process_time() - t0)
    raster.count_cells(True)
    for s, p in zip(scans[:200], poses[:200], strict=True):  # cells changed per scan
        register_scan(store, (p[0], p[1], p[2]), s, params)
        touched += raster.cells_changed()
    raster.count_cells(False)
    touched /= min(200, n)
    batch = math.inf
    for _ in range(args.repeats):
        t0 = time.process_time()
        register_scans(store, poses, scans, params)
        batch = min(batch, time.process_time() - t0)
    naive = min(time_naive(store, scans, poses, params) for _ in range(args.repeats))
    compare = {}
    if args.compare:
        import mrmap.mapping.register as this
        other = load_register_module(args.compare)
        stores = {}
        for key, mod in (("this", this), ("other", other)):  # cold + compile, then warm
            stores[key] = TileStore()
            mod.register_scans(stores[key], poses[:2], scans[:2], params)
            mod.register_scans(stores[key], poses, scans, params)
        best = {key: [math.inf, math.inf] for key in stores}
        pair_ratios = []  # other / this per repeat: (register_scan, register_scans)
        for rep in range(args.compare_repeats or args.repeats):
            times = {}
            pair = (("this", this), ("other", other))
            for key, mod in (pair if rep % 2 == 0 else pair[::-1]):  # alternate who goes first
                times[key] = time_module(mod, scans, poses, params, stores[key])
                best[key] = [min(best[key][0], times[key][0]),
                             min(best[key][1], times[key][1])]
            pair_ratios.append((times["other"][0] / times["this"][0],
                                times["other"][1] / times["this"][1]))
        median_ratio = np.median(np.array(pair_ratios), axis=0)
        compare = {
            "compare_file": str(args.compare),
            "compare_this_scans_per_s": round(n / best["this"][0], 1),
            "compare_this_batch_scans_per_s": round(n / best["this"][1], 1),
            "compare_other_scans_per_s": round(n / best["other"][0], 1),
            "compare_other_batch_scans_per_s": round(n / best["other"][1], 1),
            "compare_speedup": round(best["other"][0] / best["this"][0], 2),
            "compare_batch_speedup": round(best["other"][1] / best["this"][1], 2),
            "compare_speedup_median": round(float(median_ratio[0]), 2),
            "compare_batch_speedup_median": round(float(median_ratio[1]), 2),
            "compare_same_maps": same_maps(stores["this"], stores["other"]),
        }

    beams = int(scans[0].ranges.shape[0])
    fig = {
        "source": source, "scans": n, "beams": beams, "levels": store.geometry.levels,
        "usable_range_m": params.usable_range, "max_range_clear_m": params.max_range_clear,
        "median_range_m": round(float(np.median(np.stack([s.ranges for s in scans]))), 3),
        "scans_per_s": round(n / warm, 1),
        "us_per_scan": round(warm / n * 1e6, 2),
        "batch_scans_per_s": round(n / batch, 1),
        "batch_us_per_scan": round(batch / n * 1e6, 2),
        "cold_scans_per_s": round(n / cold, 1),
        "naive_scans_per_s": round(n / naive, 1),
        "speedup_vs_naive": round(naive / warm, 2),
        "cells_changed_per_scan": [round(float(v), 1) for v in touched],
        "tiles": [lv.n for lv in store.levels],
        **compare,
    }
    print(f"{source}: {n} scans x {beams} beams, {fig['levels']} levels, median range "
          f"{fig['median_range_m']} m")
    print(f"  register_scan   {fig['scans_per_s']:10.0f} scans/s  "
          f"{fig['us_per_scan']:8.2f} us/scan")
    print(f"  register_scans  {fig['batch_scans_per_s']:10.0f} scans/s  "
          f"{fig['batch_us_per_scan']:8.2f} us/scan")
    print(f"  cold store      {fig['cold_scans_per_s']:10.0f} scans/s")
    print(f"  naive baseline  {fig['naive_scans_per_s']:10.0f} scans/s  "
          f"(x{fig['speedup_vs_naive']} slower than register_scan)")
    print(f"  cells changed per scan by level: {fig['cells_changed_per_scan']}")
    if compare:
        print(f"  side by side with {args.compare}: this {compare['compare_this_scans_per_s']:.0f}"
              f" / batch {compare['compare_this_batch_scans_per_s']:.0f} scans/s, other "
              f"{compare['compare_other_scans_per_s']:.0f} / batch "
              f"{compare['compare_other_batch_scans_per_s']:.0f} scans/s (x"
              f"{compare['compare_speedup']} / x{compare['compare_batch_speedup']}; median of "
              f"the pairs x{compare['compare_speedup_median']} / "
              f"x{compare['compare_batch_speedup_median']}); same maps: "
              f"{compare['compare_same_maps']}")
    print(json.dumps(fig))
    return 0


if __name__ == "__main__":
    sys.exit(main())
