"""What a mapping run leaves in its output folder, the same for the serial and the distributed
demo: map.pgm + map.yaml (ROS map_server trinary), map.png (the map with every robot's
trajectory), robot_<id>.tum + robot_<id>.truth.tum, report.json.

The map files hold exactly the trinary grid the metrics score (``metrics.trinary_from_logodds``
with map_server's thresholds), so ``mrmap eval --map map.yaml`` and nav2 see the same map.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from mrmap.mapping.grid import TileStore
from mrmap.mapping.metrics import (
    TRI_FREE,
    TRI_OCCUPIED,
    ate_report,
    map_accuracy,
    trinary_from_logodds,
)
from mrmap.protocol.mapserver import save_map

# One colour per robot (RGB), then cycling; truth is drawn in the same hue, thin and dashed.
PALETTE = [(230, 25, 75), (0, 130, 200), (60, 180, 75), (245, 130, 48), (145, 30, 180),
           (70, 240, 240), (240, 50, 230), (128, 128, 0), (0, 128, 128), (170, 110, 40),
           (128, 0, 0), (0, 0, 128)]
PNG_MIN_SIDE = 800  # px: small maps are scaled up by a whole factor so lines stay readable
PNG_MAX_SCALE = 4


def map_trinary(store: TileStore) -> tuple[np.ndarray, tuple[float, float]]:
    """The finest level as an int8 trinary grid (row 0 = lowest y) and its origin (x, y) [m]."""
    logodds, origin = store.dense(0)
    return trinary_from_logodds(logodds), origin


def _robot_colour(k: int) -> tuple[int, int, int]:
    return PALETTE[k % len(PALETTE)]


def render_png(path: Path, trinary: np.ndarray, origin, resolution: float,
               trajectories: dict | None = None, truths: dict | None = None) -> Path:
    """Draw the map (white free, black occupied, grey unknown) with each robot's estimated
    trajectory in its own colour and, if given, its true trajectory thin and dashed."""
    from PIL import Image, ImageDraw  # lazily: only output writing needs pillow

    rows, cols = trinary.shape
    pixels = np.full(trinary.shape, 205, dtype=np.uint8)
    pixels[trinary == TRI_FREE] = 254
    pixels[trinary == TRI_OCCUPIED] = 0
    scale = int(min(PNG_MAX_SCALE, max(1, math.ceil(PNG_MIN_SIDE / max(rows, cols, 1)))))
    img = Image.fromarray(np.ascontiguousarray(pixels[::-1])).convert("RGB")
    if scale > 1:
        img = img.resize((cols * scale, rows * scale), Image.NEAREST)
    draw = ImageDraw.Draw(img)

    def to_px(poses):
        p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        u = (p[:, 0] - origin[0]) / resolution * scale
        v = (rows - (p[:, 1] - origin[1]) / resolution) * scale
        return list(zip(u.tolist(), v.tolist(), strict=True))

    ids = sorted(set(trajectories or {}) | set(truths or {}))
    for k, rid in enumerate(ids):
        colour = _robot_colour(k)
        if truths and rid in truths:
            pts = to_px(truths[rid][1])
            dash = 6  # poses per dash
            for a in range(0, len(pts) - 1, 2 * dash):
                seg = pts[a:a + dash + 1]
                if len(seg) > 1:
                    draw.line(seg, fill=colour, width=1)
        if trajectories and rid in trajectories:
            pts = to_px(trajectories[rid][1])
            if len(pts) > 1:
                draw.line(pts, fill=colour, width=max(2, scale))
            if pts:
                x, y = pts[0]
                r = 2 * max(2, scale)
                draw.ellipse((x - r, y - r, x + r, y + r), outline=colour, width=2)
    img.save(path)
    return path


def write_map(out_dir, store: TileStore, trajectories: dict | None = None,
              truths: dict | None = None, *, name: str = "map") -> dict[str, Path]:
    """Write <name>.pgm + <name>.yaml (map_server trinary) and <name>.png (with trajectories).

    trajectories / truths: robot_id -> (stamps [n], poses [n, 3]). Returns the paths by
    kind ("pgm", "yaml", "png")."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    trinary, origin = map_trinary(store)
    res = store.geometry.resolution
    if trinary.size == 0:  # nothing registered yet: a single unknown cell keeps files valid
        trinary = np.full((1, 1), -1, dtype=np.int8)
    pgm, yaml = save_map(out_dir / name, trinary, res, (origin[0], origin[1], 0.0))
    png = render_png(out_dir / f"{name}.png", trinary, origin, res, trajectories, truths)
    return {"pgm": pgm, "yaml": yaml, "png": png}


def write_truth(out_dir, truth_grid: np.ndarray, truth_origin, resolution: float,
                name: str = "truth") -> Path:
    """The ground-truth grid as map_server <name>.pgm + <name>.yaml, so that
    `mrmap eval --map map.yaml --truth truth.yaml` re-scores a run; returns the YAML path."""
    grid = np.asarray(truth_grid)
    if grid.dtype == np.bool_:
        grid = np.where(grid, TRI_OCCUPIED, -1).astype(np.int8)
    _, yaml = save_map(Path(out_dir) / name, grid, resolution,
                       (truth_origin[0], truth_origin[1], 0.0))
    return yaml


def _write_tum(path: Path, stamps, poses) -> Path:
    from mrmap.protocol import tum  # helper module for the TUM format

    tum.write_tum(path, stamps, poses)
    return path


def write_trajectories(out_dir, robot_id: str, stamps, est_poses, true_poses=None,
                       true_stamps=None) -> dict[str, Path]:
    """robot_<id>.tum (estimated) and, given true poses, robot_<id>.truth.tum. True poses
    default to the estimated stamps (one truth per scan, as the simulator gives)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"tum": _write_tum(out_dir / f"robot_{robot_id}.tum", stamps, est_poses)}
    if true_poses is not None:
        ts = stamps if true_stamps is None else true_stamps
        paths["truth_tum"] = _write_tum(out_dir / f"robot_{robot_id}.truth.tum", ts, true_poses)
    return paths


def evaluate_run(store: TileStore, truth_grid: np.ndarray | None, truth_origin,
                 trajectories: dict, truths: dict | None, counters: dict,
                 config=None, *, reach_cells: float | None = None) -> dict:
    """The report of a run.

    truth_grid: ground-truth trinary (or bool occupancy) at the store's resolution, row 0 =
        lowest y, lower-left corner at truth_origin (x, y) [m]; None skips map accuracy.
    trajectories / truths: robot_id -> (stamps, poses [n, 3]); counters: robot_id ->
        RobotCounters or dict with captured / optimized / registered; config: MappingConfig
        (saved as ``config``).
    Keys: avg_grid_distance_m / _cells (truth -> map, observed walls), *_map_to_truth_*,
    *_all_truth_*, coverage, ate_rmse_m, ate_rmse_m_per_robot, robots{id: counters + ATE},
    config. NaN values become null in report.json.
    """
    report: dict = {"resolution": store.geometry.resolution}
    if truth_grid is not None:
        trinary, origin = map_trinary(store)
        kwargs = {} if reach_cells is None else {"reach_cells": reach_cells}
        if trinary.size:
            report.update(map_accuracy(truth_grid, truth_origin, trinary, origin,
                                       store.geometry.resolution, **kwargs).as_dict())
        else:
            report.update({"avg_grid_distance_m": float("nan"),
                           "avg_grid_distance_cells": float("nan"), "coverage": 0.0})
    robots: dict = {}
    for rid in sorted(set(counters) | set(trajectories)):
        c = counters.get(rid)
        robots[rid] = dict(c if isinstance(c, dict) else (c.as_dict() if c else {}))
    if truths:
        ate = ate_report(trajectories, truths)
        report["ate_rmse_m"] = ate["ate_rmse_m"]
        report["ate_max_m"] = ate["ate_max_m"]
        report["ate_rmse_m_per_robot"] = {r: v["ate_rmse_m"] for r, v in ate["per_robot"].items()}
        for rid, v in ate["per_robot"].items():
            robots.setdefault(rid, {}).update({"ate_rmse_m": v["ate_rmse_m"],
                                               "ate_max_m": v["ate_max_m"],
                                               "poses": v["n"]})
    report["robots"] = robots
    for key in ("captured", "optimized", "registered"):
        report[f"{key}_total"] = int(sum(r.get(key, 0) for r in robots.values()))
    if config is not None:
        report["config"] = config.to_dict() if hasattr(config, "to_dict") else dict(config)
    return report


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if hasattr(value, "value") and not isinstance(value, int | float | str | bool):
        return value.value  # enums
    return value


def write_report(out_dir, report: dict, name: str = "report.json") -> Path:
    """report.json (NaN/inf written as null, enums as their values)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / name
    path.write_text(json.dumps(_jsonable(report), indent=2, sort_keys=False) + "\n")
    return path
