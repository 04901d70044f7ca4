"""Warm start: process start to the first scan processed, with a warm numba cache (issue 19).

    python3 -m bench.warm_start [--log intel] [--repeats 5] [--compare DIR]

Each repeat starts a fresh interpreter that imports the serial pipeline, streams the log's
first laser record (protocol.carmen.iter_carmen), builds the map and one tracker and runs
that scan through SerialMapper.process, then reports its CPU time (time.process_time counts
from process start) at each step: `imports` (interpreter and our modules, numba included),
`first_record`, `first_scan` (the first call into the kernels: numba's own start-up and the
cached kernels' loading). A second scan is timed too (the steady state, for scale), and the
CPU of reading the whole log (what `mrmap replay`, which loads the log first, adds before its
first scan). One untimed run first, so the cache is warm. Wall times are reported but mean
little on a shared machine. Target (issue 19): <= 1 s from process start to the first scan
processed; `meets_target` compares the median CPU figure. `--compare DIR` (another checkout,
e.g. `git archive REV | tar -x -C DIR`, imported as `mrmap` through a symlink) runs the same
child alternately with this code, repeat by repeat, and reports the median of the per-repeat
ratios this / other. The last line is one JSON object.

`--bytecode cached` (the default): every child reads its modules' bytecode from a .pyc
cache the untimed run fills (PYTHONPYCACHEPREFIX, a directory of its own under the system's
temporary one, so neither checkout nor site-packages is written), as a user's second start
of an installed mrmap does; `--bytecode env`: as the environment says (here
PYTHONDONTWRITEBYTECODE=1: our modules compiled from source in every child, the installed
packages' .pyc used), the figure of session 8 and before. The children use the collector
pauses of the code they import (mrmap.protocol.start_up_collector around the imports,
mrmap.mapping.kernel_load_collector around the first scan: what `mrmap replay`'s process
does), and go without where that code has none.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATASETS = Path(os.environ.get("MRMAP_DATASETS", ROOT.parent / "shared" / "datasets"))
LOGS = {"intel": "intel/intel.recon.clf.gz", "aces": "aces/aces.recon.clf.gz",
        "mit-csail": "mit-csail/mit-csail.clf.gz"}
TARGET_S = 1.0
PYC_PREFIX = Path(tempfile.gettempdir()) / "mrmap-warm-start-pycache"
CHILD_TIMEOUT_S = 300.0

# what the child runs: stdlib first, so `imports` counts ours and numpy / numba
CHILD = r"""
import json, sys, time
cpu = time.process_time
marks = {"interpreter": cpu()}
try:  # the collector pauses of this code's processes (mrmap CLI, replay warm-up), if it has them
    from mrmap.protocol.start_up_collector import collector_paused_for_start_up as imports_paused
except ImportError:
    from contextlib import nullcontext as imports_paused
with imports_paused():
    from mrmap.mapping.config import MappingConfig
    from mrmap.mapping.grid import TileStore
    from mrmap.mapping.matching import MatcherKind
    from mrmap.mapping.pipeline import SerialMapper
    from mrmap.protocol.carmen import LaserRecord, iter_carmen
    from mrmap.protocol.geometry import TileGeometry
    try:
        from mrmap.mapping.kernel_load_collector import (
            collector_paused_for_kernel_loads as loads_paused)
    except ImportError:
        from contextlib import nullcontext as loads_paused
marks["imports"] = cpu()
records = (r for r in iter_carmen(sys.argv[1], max_range=30.0) if isinstance(r, LaserRecord))
first, second = next(records), next(records)
marks["first_record"] = cpu()
mapper = SerialMapper(TileStore(TileGeometry(resolution=0.05, levels=3, tile_size=64)),
                      {"r0": first.odom}, MatcherKind.HECTOR, True, MappingConfig())
with loads_paused():
    mapper.process("r0", first.scan, first.odom)
marks["first_scan"] = cpu()
wall_first = time.time()
mapper.process("r0", second.scan, second.odom)
marks["second_scan"] = cpu()
print(json.dumps({"marks": marks, "wall_first_scan_epoch": wall_first}))
"""

READ_LOG = r"""
import sys, time
from mrmap.protocol.carmen import read_carmen
t = time.process_time()
read_carmen(sys.argv[1], max_range=30.0)
print(time.process_time() - t)
"""


def import_path_for(code_dir: Path, tmp: Path) -> dict:
    """The environment under which a child imports `mrmap` from code_dir (a checkout)."""
    path = tmp / "import_other"
    link = path / "mrmap"
    if not link.exists():
        path.mkdir(parents=True, exist_ok=True)
        link.symlink_to(code_dir.resolve(), target_is_directory=True)
    return dict(os.environ, PYTHONPATH=str(path))


def bytecode_env(mode: str, env: dict | None) -> dict | None:
    """The child's environment for `--bytecode mode` ("cached" or "env"), from env (None: this
    process's)."""
    if mode == "env":
        return env
    env = dict(os.environ if env is None else env)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env["PYTHONPYCACHEPREFIX"] = str(PYC_PREFIX)
    return env


def run_child(log: Path, env: dict | None = None) -> dict:
    t0 = time.time()
    done = subprocess.run([sys.executable, "-c", CHILD, str(log)], capture_output=True,
                          text=True, timeout=CHILD_TIMEOUT_S, check=False, env=env)
    if done.returncode != 0:
        raise SystemExit(f"bench.warm_start: child failed:\n{done.stderr}")
    out = json.loads(done.stdout.strip().splitlines()[-1])
    m = out["marks"]
    return {"cpu_to_first_scan_s": m["first_scan"],
            "wall_to_first_scan_s": out["wall_first_scan_epoch"] - t0,
            "interpreter_s": m["interpreter"],
            "imports_s": m["imports"] - m["interpreter"],
            "first_record_s": m["first_record"] - m["imports"],
            "first_scan_s": m["first_scan"] - m["first_record"],
            "second_scan_s": m["second_scan"] - m["first_scan"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", choices=sorted(LOGS), default="intel")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--compare", type=Path, default=None, metavar="DIR",
                    help="another checkout of the repository to time side by side")
    ap.add_argument("--bytecode", choices=("cached", "env"), default="cached",
                    help="cached: .pyc written by the untimed run and read by the timed ones; "
                         "env: as the environment says (default %(default)s)")
    args = ap.parse_args(argv)
    log = DATASETS / LOGS[args.log]
    if not log.exists():
        raise SystemExit(f"bench.warm_start: {log} is missing (set MRMAP_DATASETS)")
    if args.compare is not None and not (args.compare / "mapping" / "pipeline.py").exists():
        raise SystemExit(f"bench.warm_start: {args.compare} is not a checkout of mrmap")
    with tempfile.TemporaryDirectory() as tmp:
        envs = {"this": bytecode_env(args.bytecode, None)}
        if args.compare is not None:
            envs["other"] = bytecode_env(args.bytecode, import_path_for(args.compare, Path(tmp)))
        for env in envs.values():
            run_child(log, env)  # warms the numba cache if it is not
        runs = {key: [] for key in envs}
        for rep in range(max(1, args.repeats)):
            for key in (list(envs) if rep % 2 == 0 else list(envs)[::-1]):
                runs[key].append(run_child(log, envs[key]))
    median = {k: round(statistics.median(r[k] for r in runs["this"]), 3)
              for k in runs["this"][0]}
    read = subprocess.run([sys.executable, "-c", READ_LOG, str(log)], capture_output=True,
                          text=True, timeout=CHILD_TIMEOUT_S, check=True, env=envs["this"])
    median["read_whole_log_s"] = round(float(read.stdout.strip()), 3)
    n = len(runs["this"])
    for key, value in median.items():
        print(f"{key:22s} {value:7.3f} s (median of {n})")
    cpu = median["cpu_to_first_scan_s"]
    print(f"process start -> first scan processed: {cpu:.3f} CPU s (target {TARGET_S} s)")
    figures = {"bench": "warm_start", "log": args.log, "repeats": n, "bytecode": args.bytecode,
               "median_s": median,
               "runs": runs["this"], "target_s": TARGET_S, "meets_target": bool(cpu <= TARGET_S)}
    if "other" in runs:
        other = {k: round(statistics.median(r[k] for r in runs["other"]), 3)
                 for k in runs["other"][0]}
        ratio = round(statistics.median(
            a["cpu_to_first_scan_s"] / b["cpu_to_first_scan_s"]
            for a, b in zip(runs["this"], runs["other"], strict=True)), 3)
        print(f"other ({args.compare}): {other['cpu_to_first_scan_s']:.3f} CPU s; "
              f"this / other {ratio}")
        figures.update({"compare": str(args.compare), "other_median_s": other,
                        "ratio_median": ratio})
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
