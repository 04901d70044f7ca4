"""Where the serial replay's compiled time goes, function by function and instruction by
instruction: the replay under `perf record` (cpu-clock sampling, no hardware counters
needed), its samples mapped onto the numba kernels' machine code (issue 19).

    python3 -m bench.kernel_perf [--log intel] [--gate 0.1,0.05] [--repeats 1]
                                 [--frequency 5000] [--top 15] [--annotate FUNCTION]

A child process replays the log serially (`mrmap replay LOG --serial`'s mapping loop, as
bench.replay_speed's child) under perf; it keeps the object code of every kernel numba loads
from its cache and where it was loaded, so that each sampled address maps to a function of
that object (`nm`) and, with --annotate, to an instruction (`objdump`; the hottest ones with
their neighbours). Helpers inlined into a kernel count as that kernel's: the functions listed
are those the machine code still calls. Shares are of the samples inside the kernels;
`in_kernels` is their share of all the child's samples (the rest: log reading, the warm-up,
Python). A kernel compiled in the child (not loaded from the cache) is not seen: run twice.
The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import collections
import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

if not __package__:  # run as `python bench/NAME.py`: `bench` lives in the repository root
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.replay_speed import DATASETS, LOGS

_SYMBOL = re.compile(r"^([0-9a-f]+) ([0-9a-f]+) ([TtWw]) (\S+)$")


def qualified_name(symbol: str) -> str:
    """`mrmap.mapping.hector._gather_corners` from numba's mangled symbol (the Itanium
    length-prefixed names after _ZN, up to the first non-name part); else the symbol."""
    if not symbol.startswith("_ZN"):
        return symbol
    parts, i = [], 3
    while i < len(symbol) and symbol[i].isdigit():
        j = i
        while symbol[j].isdigit():
            j += 1
        n = int(symbol[i:j])
        parts.append(symbol[j:j + n])
        i = j + n
    return ".".join(parts) or symbol


def function_table(object_file: Path) -> list[tuple[int, int, str]]:
    """(offset, size, symbol) of the functions in an object file, by `nm -S`."""
    out = subprocess.run(["nm", "-S", str(object_file)], capture_output=True, text=True,
                         check=True).stdout
    rows = []
    for line in out.splitlines():
        m = _SYMBOL.match(line)
        if m and int(m.group(2), 16) > 0:
            rows.append((int(m.group(1), 16), int(m.group(2), 16), m.group(4)))
    return sorted(rows)


def attribute(addresses: list[int], libraries: list[dict]) -> collections.Counter:
    """Samples per (library, function symbol, offset in the object) for the addresses that
    fall inside a loaded kernel; libraries: {"base", "functions": function_table rows}."""
    hits: collections.Counter = collections.Counter()
    spans = [(lib["base"], lib["base"] + max(o + s for o, s, _ in lib["functions"]), lib)
             for lib in libraries if lib["functions"]]
    for ip in addresses:
        for lo, hi, lib in spans:
            if lo <= ip < hi:
                off = ip - lo
                for o, s, name in lib["functions"]:
                    if o <= off < o + s:
                        hits[(lib["name"], name, off)] += 1
                        break
                break
    return hits


def child(args) -> int:
    """The replay, keeping each cached kernel's object code; writes libs.json into --out."""
    import numba.core.codegen as codegen

    loaded = []
    keep = codegen.CPUCodeLibrary._set_compiled_object

    def keeping(self, value):
        loaded.append((self, bytes(value)))
        return keep(self, value)

    codegen.CPUCodeLibrary._set_compiled_object = keeping
    from mrmap.deploy.replay import (
        ReplayOptions,
        initial_poses_for,
        load_span,
        replay_config,
        run_serial_mapping,
    )

    distance, angle = (float(v) for v in args.gate.split(","))
    out = Path(args.out)
    opts = ReplayOptions(log=DATASETS / LOGS[args.log], serial=True, progress=False,
                         gate_distance=distance, gate_angle=angle, out=out)
    config = replay_config(opts)
    span = load_span(opts)
    initial, _ = initial_poses_for(span, opts, config)
    cpu = []
    for _ in range(args.repeats):
        _mapper, times = run_serial_mapping(span, initial, config, "hector", True, False)
        cpu.append(times.mapping_cpu)
    libs = []
    for k, (lib, code) in enumerate(loaded):
        path = out / f"kernel{k}.o"
        path.write_bytes(code)
        functions = function_table(path)
        base = None
        for off, _size, name in functions:  # a defined function of this object locates it
            if name.startswith("_ZN") and not name.startswith("_ZN7cpython"):
                try:
                    base = lib.get_pointer_to_function(name) - off
                except Exception:  # a symbol the engine resolved elsewhere
                    continue
                break
        if base is not None:
            libs.append({"name": lib.name, "path": str(path), "base": base,
                         "functions": functions})
    (out / "libs.json").write_text(json.dumps({"libraries": libs, "mapping_cpu_s": cpu}))
    return 0


def annotate(lib: dict, symbol: str, hits: collections.Counter, top: int) -> list[str]:
    """The hottest instructions of one function with their neighbours (samples, offset,
    instruction)."""
    dis = subprocess.run(["objdump", "-d", "--no-show-raw-insn", lib["path"]],
                         capture_output=True, text=True, check=True).stdout
    lines, inside = [], False
    for line in dis.splitlines():
        head = re.match(r"^[0-9a-f]+ <(.*)>:", line)
        if head:
            inside = head.group(1) == symbol
            continue
        m = re.match(r"^\s+([0-9a-f]+):\s+(.*)", line)
        if inside and m:
            lines.append((int(m.group(1), 16), re.sub(r"<_ZN[^>]*>", "", m.group(2))))
    count = {off: n for (ln, sym, off), n in hits.items() if ln == lib["name"] and sym == symbol}
    hot = sorted(range(len(lines)), key=lambda i: -count.get(lines[i][0], 0))[:top]
    show = sorted({j for i in hot for j in range(max(0, i - 4), min(len(lines), i + 2))})
    out, prev = [], -2
    for j in show:
        if j != prev + 1:
            out.append("   ...")
        off, text = lines[j]
        out.append(f"{count.get(off, 0):7d} {off:6x} {text}")
        prev = j
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", choices=sorted(LOGS), default="intel")
    ap.add_argument("--gate", default="0.1,0.05", help="registration gate M,RAD")
    ap.add_argument("--repeats", type=int, default=1, help="replays in the child")
    ap.add_argument("--frequency", type=int, default=5000, help="samples per second")
    ap.add_argument("--top", type=int, default=15, help="functions (and instructions) shown")
    ap.add_argument("--annotate", default=None, metavar="FUNCTION",
                    help="also the hottest instructions of the functions whose name ends so")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--out", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        return child(args)
    for tool in ("perf", "nm", "objdump"):
        if shutil.which(tool) is None:
            raise SystemExit(f"bench.kernel_perf: {tool} not found: install it (linux-perf, "
                             "binutils) to profile the kernels")
    if not (DATASETS / LOGS[args.log]).exists():
        raise SystemExit(f"bench.kernel_perf: {DATASETS / LOGS[args.log]} is missing "
                         "(set MRMAP_DATASETS)")
    if args.repeats < 1 or args.frequency < 1:
        raise SystemExit("bench.kernel_perf: --repeats and --frequency must be >= 1")
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "perf.data"
        argv = ["perf", "record", "-q", "-e", "cpu-clock", "-F", str(args.frequency), "-o",
                str(data), sys.executable, "-m", "bench.kernel_perf", "--child", "--out", tmp,
                "--log", args.log, "--gate", args.gate, "--repeats", str(args.repeats)]
        done = subprocess.run(argv, capture_output=True, text=True, check=False,
                              cwd=Path(__file__).resolve().parents[1])
        if done.returncode != 0 or not (Path(tmp) / "libs.json").exists():
            raise SystemExit(f"bench.kernel_perf: the profiled replay failed "
                             f"(perf_event_paranoid?):\n{done.stderr[-2000:]}")
        info = json.loads((Path(tmp) / "libs.json").read_text())
        libs = info["libraries"]
        if not any(lib["name"] == "_track_and_register" for lib in libs):
            raise SystemExit("bench.kernel_perf: the serial loop's kernels were compiled in "
                             "this run, not loaded from numba's cache: run it again")
        script = subprocess.run(["perf", "script", "-i", str(data), "-F", "ip"],
                                capture_output=True, text=True, check=True).stdout
        addresses = [int(v, 16) for v in script.split()]
        hits = attribute(addresses, libs)
        per_function = collections.Counter()
        for (lname, sym, _off), n in hits.items():
            per_function[(lname, sym)] += n
        inside = sum(per_function.values())
        rows = [{"kernel": lname, "function": qualified_name(sym),
                 "share": round(n / inside, 4), "samples": n}
                for (lname, sym), n in per_function.most_common(args.top)] if inside else []
        for r in rows:
            print(f"{100 * r['share']:5.1f}%  {r['function']}  (in {r['kernel']})")
        if args.annotate and inside:
            for (lname, sym), _n in per_function.most_common():
                if qualified_name(sym).endswith(args.annotate):
                    lib = next(x for x in libs if x["name"] == lname)
                    print(f"-- {qualified_name(sym)} in {lname}")
                    print("\n".join(annotate(lib, sym, hits, args.top)))
    print(json.dumps({"bench": "kernel_perf", "log": args.log, "gate": args.gate,
                      "repeats": args.repeats, "mapping_cpu_s": info["mapping_cpu_s"],
                      "samples": len(addresses),
                      "in_kernels": round(inside / max(len(addresses), 1), 4),
                      "functions": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
