"""``run_sim``: drive a world's robots and write ground truth, trajectories, the paper's
Figure 1 (a map from scans at the noisy odometry poses) and a report. The `mrmap sim`
subcommand is a thin shell over it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

import numpy as np

from mrmap.protocol import mapserver

from .clock import Pacing, SimClock
from .config import SimConfig
from .refmap import ReferenceMap
from .simulation import Simulation
from .world import World, load_world

# a scan goes into the reference maps when the robot moved this far since the last one
MAP_UPDATE_DISTANCE = 0.1  # [m]
MAP_UPDATE_ANGLE = 0.1  # [rad]
PROGRESS_EVERY = 10.0  # sim seconds between progress lines
COLOURS = [(220, 30, 30), (20, 140, 20), (30, 60, 230), (200, 0, 200), (0, 170, 190),
           (230, 130, 0), (120, 70, 20), (90, 90, 90)]


@dataclass(frozen=True)
class SimRunResult:
    out_dir: Path
    files: dict
    report: dict


@dataclass
class _Track:
    stamps: list
    truth: list
    odom: list
    last_registered: tuple | None = None


def run_sim(world: str | Path | World, n_robots: int, duration: float, seed: int,
            out_dir: str | Path, *, pacing: Pacing = Pacing.FAST,
            config: SimConfig = SimConfig(),  # noqa: B008 (frozen, immutable)
            resolution: float = 0.05, progress=None) -> SimRunResult:
    """Simulate ``n_robots`` for ``duration`` [s] and write into out_dir: truth.png,
    truth.pgm/.yaml, odometry_map.png/.pgm/.yaml, <id>_truth.tum and <id>_odom.tum per robot,
    and report.json. ``progress(str)`` receives a line every few sim seconds."""
    w = world if isinstance(world, World) else load_world(world)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    specs = w.default_robots(n_robots, seed)
    sim = Simulation(w, specs, seed, config)
    clock = SimClock(pacing)
    tracks = {r: _Track([], [], []) for r in sim.robot_ids}
    odom_map = ReferenceMap.covering(w.bounds, resolution, margin=3.0)
    truth_map = ReferenceMap.covering(w.bounds, resolution, margin=3.0)
    wall0 = time.perf_counter()
    next_progress = PROGRESS_EVERY
    end_tick = int(round(duration / sim.dt))
    for _ in range(end_tick):
        frames = sim.step()
        if not frames:
            continue
        for f in frames:
            tr = tracks[f.robot_id]
            tr.stamps.append(f.stamp)
            tr.truth.append(f.true_pose)
            tr.odom.append(f.odom_pose)
            if _moved(tr.last_registered, f.odom_pose):
                tr.last_registered = f.odom_pose
                s = f.scan
                args = (s.ranges, s.angle_min, s.angle_increment, s.range_min, s.range_max)
                odom_map.add_scan(f.odom_pose, *args)
                truth_map.add_scan(f.true_pose, *args)
        clock.wait(sim.time)
        if progress and sim.time >= next_progress - 1e-9:
            wall = time.perf_counter() - wall0
            progress(f"sim {w.name}: {sim.time:.0f} / {duration:g} s "
                     f"({sim.time / max(wall, 1e-9):.1f}x real time)")
            next_progress += PROGRESS_EVERY
    wall = time.perf_counter() - wall0
    return _write_outputs(w, sim, tracks, odom_map, truth_map, out, resolution, duration, seed,
                          wall, pacing, config)


def _moved(last, pose) -> bool:
    if last is None:
        return True
    turn = abs((pose[2] - last[2] + math.pi) % (2 * math.pi) - math.pi)
    return (math.hypot(pose[0] - last[0], pose[1] - last[1]) >= MAP_UPDATE_DISTANCE
            or turn >= MAP_UPDATE_ANGLE)


def _write_outputs(w, sim, tracks, odom_map, truth_map, out, res, duration, seed, wall,
                   pacing, config) -> SimRunResult:
    from mrmap.protocol.tum import write_tum

    files = {}
    truth_tri, truth_origin = w.truth_trinary(res)
    files["truth.pgm"], files["truth.yaml"] = mapserver.save_map(
        out / "truth", truth_tri, res, (*truth_origin, 0.0))
    odom_tri = odom_map.trinary()
    files["odometry_map.pgm"], files["odometry_map.yaml"] = mapserver.save_map(
        out / "odometry_map", odom_tri, res, (*odom_map.origin, 0.0))
    paths = {r: (np.array(t.truth).reshape(-1, 3), np.array(t.odom).reshape(-1, 3))
             for r, t in tracks.items()}
    files["truth.png"] = _draw(out / "truth.png", truth_tri, truth_origin, res, paths,
                               "ground truth: solid = true path, thin = odometry")
    files["odometry_map.png"] = _draw(out / "odometry_map.png", odom_tri, odom_map.origin, res,
                                      {r: (None, p[1]) for r, p in paths.items()},
                                      "map from scans at the noisy odometry poses")
    odometry = {}
    for r, t in tracks.items():
        stamps = np.array(t.stamps)
        truth, odom = paths[r]
        files[f"{r}_truth.tum"] = write_tum(out / f"{r}_truth.tum", stamps, truth,
                                            header=f"{w.name} {r} ground truth, seed {seed}")
        files[f"{r}_odom.tum"] = write_tum(out / f"{r}_odom.tum", stamps, odom,
                                           header=f"{w.name} {r} odometry, seed {seed}")
        odometry[r] = _drift(truth, odom)
    report = {
        "world": w.name,
        "world_source": w.source,
        "robots": list(tracks),
        "seed": seed,
        "duration_s": duration,
        "wall_seconds": round(wall, 3),
        "real_time_factor": round(duration / max(wall, 1e-9), 2),
        "pacing": pacing.value,
        "scans": {r: len(t.stamps) for r, t in tracks.items()},
        "odometry": odometry,
        "coverage_of_free_space": _coverage(w, truth_map, res),
        "resolution_m": res,
        "config": _plain(dataclasses.asdict(config)),
    }
    files["report.json"] = out / "report.json"
    files["report.json"].write_text(json.dumps(report, indent=2) + "\n")
    return SimRunResult(out, {k: Path(v) for k, v in files.items()}, report)


def _drift(truth: np.ndarray, odom: np.ndarray) -> dict:
    if len(truth) == 0:
        return {}
    err = np.hypot(*(odom[:, :2] - truth[:, :2]).T)
    dth = (odom[:, 2] - truth[:, 2] + np.pi) % (2 * np.pi) - np.pi
    dist = float(np.hypot(*np.diff(truth[:, :2], axis=0).T).sum()) if len(truth) > 1 else 0.0
    return {
        "distance_travelled_m": round(dist, 3),
        "final_position_error_m": round(float(err[-1]), 4),
        "final_heading_error_rad": round(float(dth[-1]), 5),
        "max_position_error_m": round(float(err.max()), 4),
        "rmse_position_m": round(float(np.sqrt(np.mean(err**2))), 4),
        "drift_percent_of_distance": round(100.0 * float(err[-1]) / dist, 4) if dist else 0.0,
    }


def _coverage(w, truth_map: ReferenceMap, res: float) -> float:
    """Fraction of the ground truth's free cells the robots' scans (at true poses) saw free."""
    tri, origin = w.truth_trinary(res, origin=truth_map.origin, shape=truth_map.logodds.shape)
    free = tri == mapserver.FREE
    if not free.any():
        return 0.0
    return round(float((free & (truth_map.trinary() == mapserver.FREE)).sum() / free.sum()), 4)


def _plain(obj):
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, Enum):
        return obj.value
    return obj


def _draw(path, trinary, origin, res, paths, title) -> Path:
    from PIL import Image, ImageDraw

    grey = np.full(trinary.shape, 205, dtype=np.uint8)
    grey[trinary == mapserver.FREE] = 255
    grey[trinary == mapserver.OCCUPIED] = 0
    band = 16  # title band above the map [px]
    img = Image.new("RGB", (trinary.shape[1], trinary.shape[0] + band), (255, 255, 255))
    img.paste(Image.fromarray(np.ascontiguousarray(grey[::-1])).convert("RGB"), (0, band))
    draw = ImageDraw.Draw(img)
    rows = trinary.shape[0] + band

    def px(p):
        return [((x - origin[0]) / res, rows - (y - origin[1]) / res) for x, y in p[:, :2]]

    for k, (rid, (truth, odom)) in enumerate(paths.items()):
        colour = COLOURS[k % len(COLOURS)]
        light = tuple((c + 255) // 2 for c in colour)
        if truth is not None and len(truth) > 1:
            draw.line(px(truth), fill=colour, width=2)
        if odom is not None and len(odom) > 1:
            draw.line(px(odom), fill=light if truth is not None else colour, width=1)
        start = truth if truth is not None else odom
        if start is not None and len(start):
            (sx, sy), = px(start[:1])
            draw.ellipse([sx - 4, sy - 4, sx + 4, sy + 4], outline=colour, width=2)
            draw.text((sx + 6, sy - 6), rid, fill=colour)
    draw.text((4, 2), title, fill=(0, 0, 0))
    img.save(path)
    return Path(path)
