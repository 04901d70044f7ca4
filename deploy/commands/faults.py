"""`mrmap faults`: run network fault scenarios in network namespaces and report exactly-once
registration, recovery time and map accuracy per scenario (thin shell over
deploy.netns.scenarios.run_scenarios)."""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenarios", nargs="*", metavar="SCENARIO",
                        help="scenarios to run (default: all; see --list)")
    parser.add_argument("--out", type=Path, default=Path("out/faults"),
                        help="output folder: <scenario>/ per run and faults.json "
                             "(default %(default)s)")
    parser.add_argument("--list", action="store_true", help="list the scenarios and exit")
    parser.add_argument("--short", action="store_true",
                        help="only the short set run by the default test suite")
    parser.add_argument("--no-baseline", dest="baseline", action="store_false",
                        help="skip the fault-free reference run (no map comparison then)")
    parser.add_argument("--robots", type=int, default=3, help="robot hosts (default 3)")
    parser.add_argument("--world", default="office_maze")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--matcher", choices=("hector", "gmapping"), default="hector")
    parser.add_argument("--security", action="store_true",
                        help="the attack suite instead (certificates, forged keys, replays, "
                             "oversized payloads, a writing viewer) -> DIR/security.json")
    parser.add_argument("--insecure", action="store_true",
                        help="plain tcp, no certificates or access control (default: every "
                             "process with --secure, certificates made for the run)")


def run(args: argparse.Namespace) -> int:
    from mrmap.deploy.netns import missing_tools
    from mrmap.deploy.netns.demo import MultihostOptions
    from mrmap.deploy.netns.scenarios import (
        BASELINE,
        SCENARIOS,
        SHORT_SET,
        format_table,
        run_scenarios,
    )

    if args.list:
        for s in SCENARIOS.values():
            print(f"{s.name:22s} {s.duration_s:5.0f} s  {s.description}")
        return 0
    names = list(SHORT_SET) if args.short else (
        args.scenarios or [n for n in SCENARIOS if n != BASELINE])
    unknown = [n for n in names if n not in SCENARIOS]
    if unknown:
        print(f"mrmap faults: unknown scenarios {unknown}; known: {', '.join(SCENARIOS)}",
              file=sys.stderr)
        return 2
    missing = missing_tools()
    if missing:
        print(f"mrmap faults: needs {', '.join(missing)}", file=sys.stderr)
        return 2
    opts = MultihostOptions(robots=args.robots, world=args.world, seed=args.seed,
                            matcher=args.matcher, secure=not args.insecure)
    # SIGTERM unwinds like Ctrl-C, so every namespace and process of the run is torn down
    signal.signal(signal.SIGTERM, _interrupt)
    if args.security:
        return _run_security(args, opts)
    rows = _guarded(lambda: run_scenarios(names, args.out, opts, baseline=args.baseline,
                                          progress=_progress))
    if isinstance(rows, int):
        return rows
    print(format_table(rows))
    print(f"written: {args.out / 'faults.json'}")
    errors = [r for r in rows if r.get("error")]
    if errors:
        more = f" (and the same in {len(errors) - 1} more runs)" if len(errors) > 1 else ""
        print(f"mrmap faults: {errors[0]['scenario']}: {errors[0]['error']}{more}",
              file=sys.stderr)
    failed = [r["scenario"] for r in rows
              if r.get("exactly_once") is False or r.get("map_within_10pct") is False]
    if failed:
        print(f"mrmap faults: checks failed in {', '.join(failed)}", file=sys.stderr)
    return 2 if errors else (1 if failed else 0)


def _run_security(args: argparse.Namespace, opts) -> int:
    from mrmap.deploy.netns.security import format_security_table, run_security

    rows = _guarded(lambda: run_security(args.out, opts, progress=_progress))
    if isinstance(rows, int):
        return rows
    print(format_security_table(rows))
    print(f"written: {args.out / 'security.json'}")
    failed = [r["attack"] for r in rows if r["accepted"] != 0
              or r["effect_on_map"]["within_10pct"] is False]
    if failed:
        print(f"mrmap faults: attacks not fully refused: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


def _interrupt(signum, _frame):
    raise KeyboardInterrupt(f"signal {signum}")


def _progress(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def _guarded(run_rows):
    """run_rows()'s rows, or the exit status after a harness error (2) or Ctrl-C / SIGTERM
    (130), each said in one line; the harness has torn its namespaces down either way."""
    from mrmap.deploy.netns import NetnsError

    try:
        return run_rows()
    except NetnsError as exc:
        print(f"mrmap faults: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mrmap faults: interrupted; namespaces and processes torn down", file=sys.stderr)
        return 130
