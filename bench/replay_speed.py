"""Serial replay throughput, this code against another version side by side (issue 19).

    python3 -m bench.replay_speed [--compare DIR] [--log intel] [--gates 0.1,0.05:0.4,0.9]
                                  [--repeats 3] [--max-scans N]

For each registration gate, the serial replay of the log (`mrmap replay LOG --serial`'s
mapping loop: log reading and the kernels' warm-up excluded) runs in a fresh child process
per repeat, alternating this code and the `--compare` one (another checkout of the
repository, e.g. `git archive REV | tar -x -C DIR`; its numba cache is its own). Figures are
scans per CPU second of the child's mapping loop (time.process_time: the machine is shared);
per version the best and the median over the repeats, and the median of the per-repeat
ratios. The poses of the two versions are compared scan by scan (max translation [m] and
angle [rad] difference). Targets (issue 19): >= 25,000 scans per CPU second at the replay's
gate 0.1 m / 0.05 rad, >= 22,500 at hector_mapping's 0.4 m / 0.9 rad; `meets_target` says
whether this code's median reached it. The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from mrmap.protocol.se2 import wrap_angle

ROOT = Path(__file__).resolve().parents[1]
DATASETS = Path(os.environ.get("MRMAP_DATASETS", ROOT.parent / "shared" / "datasets"))
LOGS = {"intel": "intel/intel.recon.clf.gz", "aces": "aces/aces.recon.clf.gz",
        "mit-csail": "mit-csail/mit-csail.clf.gz"}
# scans per CPU second, serial replay of intel: 2x / 1x the C++ Hector library at that gate
TARGETS = {"0.1,0.05": 25_000, "0.4,0.9": 22_500}
CPP_HECTOR = {"0.1,0.05": 12_585, "0.4,0.9": 22_555}  # issue 19's side-by-side figures
CHILD = Path(__file__).resolve().parent / "replay_speed_child.py"
CHILD_TIMEOUT_S = 900.0


def run_child(code_dir: Path, log: Path, gate: str, max_scans, poses: Path) -> dict:
    """One timed replay with the code under code_dir; its JSON line as a dict. A checkout
    from after the mrmap.* rename (a root __init__.py) is imported as `mrmap` through a
    symlink beside the poses file; an older one from its top-level packages."""
    flat = not (code_dir / "__init__.py").exists()
    if flat:
        path = code_dir
    else:
        path = poses.parent / f"{poses.stem}_import"
        link = path / "mrmap"
        if not link.exists():
            path.mkdir(parents=True, exist_ok=True)
            link.symlink_to(code_dir.resolve(), target_is_directory=True)
    env = dict(os.environ, PYTHONPATH=str(path))
    argv = [sys.executable, str(CHILD), str(log), "--gate", gate, "--poses", str(poses)]
    if max_scans:
        argv += ["--max-scans", str(max_scans)]
    if flat:
        argv.append("--flat")
    done = subprocess.run(argv, env=env, capture_output=True, text=True,
                          timeout=CHILD_TIMEOUT_S, check=False)
    if done.returncode != 0:
        raise SystemExit(f"bench.replay_speed: child with {code_dir} failed:\n{done.stderr}")
    out = json.loads(done.stdout.strip().splitlines()[-1])
    if Path(out["code"]).resolve() != code_dir.resolve():
        raise SystemExit(f"bench.replay_speed: child imported {out['code']}, not {code_dir}")
    return out


def pose_difference(a: np.ndarray, b: np.ndarray) -> dict:
    """Max translation [m] and angle [rad] difference of two pose lists (same length)."""
    if a.shape != b.shape:
        return {"same_length": False}
    return {"same_length": True, "identical": bool(np.array_equal(a, b)),
            "max_translation_m": float(np.max(np.hypot(a[:, 0] - b[:, 0], a[:, 1] - b[:, 1]))),
            "max_angle_rad": float(np.max(np.abs(wrap_angle(a[:, 2] - b[:, 2]))))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--compare", type=Path, default=None, metavar="DIR",
                    help="another checkout of the repository to time side by side")
    ap.add_argument("--log", choices=sorted(LOGS), default="intel")
    ap.add_argument("--gates", default="0.1,0.05:0.4,0.9",
                    help="registration gates M,RAD separated by ':'")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--max-scans", type=int, default=None)
    args = ap.parse_args(argv)
    log = DATASETS / LOGS[args.log]
    if not log.exists():
        raise SystemExit(f"bench.replay_speed: {log} is missing (set MRMAP_DATASETS)")
    if args.compare is not None and not (args.compare / "deploy" / "replay.py").exists():
        raise SystemExit(f"bench.replay_speed: {args.compare} is not a checkout of mrmap")
    versions = {"this": ROOT} | ({"other": args.compare} if args.compare else {})
    figures = {"bench": "replay_speed", "log": args.log, "repeats": args.repeats,
               "compare": str(args.compare) if args.compare else None, "gates": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for gate in args.gates.split(":"):
            for key, code in versions.items():  # untimed: compiles / loads each numba cache
                run_child(code, log, gate, 50, Path(tmp) / f"{key}.npy")
            rates = {key: [] for key in versions}
            poses = {}
            for rep in range(args.repeats):
                order = list(versions) if rep % 2 == 0 else list(versions)[::-1]
                for key in order:
                    out = run_child(versions[key], log, gate, args.max_scans,
                                    Path(tmp) / f"{key}.npy")
                    rates[key].append(out["scans"] / out["mapping_cpu_s"])
                    poses[key] = np.load(Path(tmp) / f"{key}.npy")
                    registered = out["registered"]
            row = {"registered": registered}
            for key, r in rates.items():
                row[key] = {"scans_per_cpu_s": [round(v) for v in r], "best": round(max(r)),
                            "median": round(statistics.median(r))}
            med = row["this"]["median"]
            target = TARGETS.get(gate)
            row.update({"target": target, "meets_target": None if target is None
                        else bool(med >= target),
                        "vs_cpp_hector": (round(med / CPP_HECTOR[gate], 2)
                                          if gate in CPP_HECTOR else None)})
            if "other" in rates:
                row["ratio_median"] = round(statistics.median(
                    a / b for a, b in zip(rates["this"], rates["other"], strict=True)), 3)
                row["poses_vs_other"] = pose_difference(poses["this"], poses["other"])
            figures["gates"][gate] = row
            line = f"gate {gate}: this {row['this']['median']} (best {row['this']['best']})"
            if "other" in rates:
                line += (f", other {row['other']['median']} (best {row['other']['best']}), "
                         f"ratio {row['ratio_median']}, poses {row['poses_vs_other']}")
            print(line + f" scans/CPU-s; target {target}", flush=True)
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
