"""`mrmap eval`: score a saved map and/or trajectories against ground truth.

    mrmap eval --map out/map.yaml --truth truth.yaml
    mrmap eval --traj robot_r0.tum --truth-traj robot_r0.truth.tum [--align]
    mrmap eval --traj est.tum --relations aces.relations
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from mrmap.mapping.metrics import DEFAULT_REACH_CELLS


def add_arguments(parser) -> None:
    parser.add_argument("--map", type=Path, help="the result: a map_server YAML")
    parser.add_argument("--truth", type=Path, help="ground-truth map_server YAML")
    parser.add_argument("--traj", type=Path, action="append", default=[],
                        help="estimated TUM trajectory (repeat for several robots)")
    parser.add_argument("--truth-traj", type=Path, action="append", default=[],
                        help="true TUM trajectory, in the order of --traj")
    parser.add_argument("--relations", type=Path,
                        help="Kümmerle relations file, scored on the (first) --traj")
    parser.add_argument("--align", action="store_true",
                        help="ATE after an SE(2) least-squares alignment")
    parser.add_argument("--max-dt", type=float, default=1e-3,
                        help="stamp association tolerance [s] (default %(default)s)")
    parser.add_argument("--reach", type=float, default=DEFAULT_REACH_CELLS,
                        help="observed-wall reach [cells] (default %(default)s)")
    parser.add_argument("--json", action="store_true", help="print only the JSON")


def evaluate(args) -> dict:
    """The metrics the arguments ask for, as one dict (the library does the work)."""
    from mrmap.mapping.kummerle import kummerle_metric
    from mrmap.mapping.metrics import ate_report, map_accuracy
    from mrmap.protocol.mapserver import load_map

    result: dict = {}
    if args.map or args.truth:
        if not (args.map and args.truth):
            raise SystemExit("eval: --map and --truth go together")
        est, truth = load_map(args.map), load_map(args.truth)
        if not math.isclose(est.resolution, truth.resolution, rel_tol=1e-9):
            raise SystemExit(f"eval: resolutions differ ({est.resolution} vs "
                             f"{truth.resolution} m)")
        if est.origin[2] != 0.0 or truth.origin[2] != 0.0:
            raise SystemExit("eval: maps with a rotated origin (yaw != 0) are not supported")
        acc = map_accuracy(truth.trinary, truth.origin[:2], est.trinary, est.origin[:2],
                           est.resolution, reach_cells=args.reach)
        result["map"] = acc.as_dict()
    if args.truth_traj:
        if len(args.truth_traj) != len(args.traj):
            raise SystemExit("eval: give one --truth-traj per --traj")
        est_trajs = {p.stem: _read_tum(p) for p in args.traj}
        truths = {e.stem: _read_tum(t) for e, t in zip(args.traj, args.truth_traj, strict=True)}
        result["ate"] = ate_report(est_trajs, truths, max_dt=args.max_dt, align=args.align)
    if args.relations:
        if not args.traj:
            raise SystemExit("eval: --relations needs a --traj")
        stamps, poses = _read_tum(args.traj[0])
        result["kummerle"] = kummerle_metric(stamps, poses, _read_relations(args.relations))
    if not result:
        raise SystemExit("eval: nothing to do (give --map/--truth, --traj/--truth-traj or "
                         "--relations)")
    return result


def _read_tum(path: Path):
    from mrmap.protocol import tum

    stamps, poses = tum.read_tum(path)
    return stamps, poses


def _read_relations(path: Path):
    from mrmap.protocol.carmen import read_relations

    return read_relations(path)


def table_lines(result: dict) -> list[str]:
    lines = []
    m = result.get("map")
    if m:
        lines += [
            "map accuracy",
            f"  avg grid distance truth->map  {_num(m['avg_grid_distance_m'])} m"
            f"  ({_num(m['avg_grid_distance_cells'])} cells, "
            f"{m['truth_occupied_cells_counted']} observed wall cells)",
            f"  avg grid distance map->truth  {_num(m['avg_grid_distance_map_to_truth_m'])} m"
            f"  ({_num(m['avg_grid_distance_map_to_truth_cells'])} cells)",
            f"  avg grid distance all truth   {_num(m['avg_grid_distance_all_truth_m'])} m",
            f"  coverage                      {_num(100 * m['coverage'], 1)} %",
        ]
    a = result.get("ate")
    if a:
        lines.append(f"ATE RMSE overall {_num(a['ate_rmse_m'])} m")
        for rid, r in a["per_robot"].items():
            lines.append(f"  {rid:<24} rmse {_num(r['ate_rmse_m'])} m  max "
                         f"{_num(r['ate_max_m'])} m  n {r['n']}  unmatched {r['unmatched']}")
    k = result.get("kummerle")
    if k:
        lines += [
            f"Kümmerle relations: {k['n']} scored, {k['skipped']} skipped",
            f"  trans  {_num(k['trans_mean_m'])} ± {_num(k['trans_std_m'])} m"
            f"  max {_num(k['trans_max_m'])} m   sq {_num(k['trans_sq_mean_m2'])} ± "
            f"{_num(k['trans_sq_std_m2'])} m²",
            f"  rot    {_num(k['rot_mean_deg'], 3)} ± {_num(k['rot_std_deg'], 3)} deg"
            f"  max {_num(k['rot_max_deg'], 2)} deg   sq {_num(k['rot_sq_mean_deg2'], 3)} ± "
            f"{_num(k['rot_sq_std_deg2'], 3)} deg²",
        ]
    return lines


def _num(v, digits=4) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:.{digits}f}"


def run(args) -> int:
    result = evaluate(args)
    if not args.json:
        print("\n".join(table_lines(result)))
    print(json.dumps(_nan_to_none(result)))
    return 0


def _nan_to_none(v):
    if isinstance(v, dict):
        return {k: _nan_to_none(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_nan_to_none(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v
