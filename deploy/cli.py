"""`mrmap`: one command, subcommands imported lazily so `mrmap --help` stays fast."""

from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module under deploy.commands, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "sim": ("sim", "drive simulated robots; write ground truth, odometry-only map, trajectories"),
    "demo": ("demo", "center + agents as separate processes (or --serial in one); map + accuracy"),
    "eval": ("eval", "score a map / trajectory against ground truth"),
    "center": ("center", "run the central map server"),
    "agent": ("agent", "run one robot's agent (PositionUpdate + Optimization)"),
    "router": ("router", "run a Zenoh router for multi-host deployments"),
    "sim-robot": ("sim_robot", "a simulated robot driver publishing raw scan/odom over Zenoh"),
    "replay": ("replay", "map a real CARMEN laser log (optionally split into K robots)"),
    "faults": ("faults", "run network fault scenarios in network namespaces"),
}


def build_parser(load: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mrmap", description=__doc__)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, helptext) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=helptext, description=helptext)
        if name == load:
            _module(module).add_arguments(p)
    return parser


def _module(module: str):
    return importlib.import_module(f"mrmap.deploy.commands.{module}")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    name = next((a for a in argv if not a.startswith("-")), None)
    load = name if name in SUBCOMMANDS else None
    parser = build_parser(load)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    return int(_module(SUBCOMMANDS[args.command][0]).run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
