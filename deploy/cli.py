"""`mrmap`: one command, subcommands imported lazily so `mrmap --help` stays fast."""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
import traceback

from mrmap.protocol.start_up_collector import collector_paused_for_start_up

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
    "view": ("view", "watch the fleet live: a browser page and a Foxglove server"),
    "record": ("record", "record a live fleet into an MCAP file (Foxglove schemas)"),
    "certs": ("certs", "a fleet CA and a key + certificate per robot, center, router, viewer"),
}
# commands that open Zenoh sessions (their children inherit RUST_LOG)
ZENOH_COMMANDS = {"demo", "center", "agent", "router", "sim-robot", "replay", "faults"}
# commands that log their progress at info by default (the others show warnings only)
INFO_LOG_COMMANDS = {"center", "agent", "router", "sim-robot"}
LOG_LEVELS = ("debug", "info", "warning", "error")


class OneLineParser(argparse.ArgumentParser):
    """argparse whose refusals are the one line `mrmap <command>: <what>; see --help`."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("mrmap")
    except PackageNotFoundError:
        return "unknown (not installed)"


class _VersionAction(argparse.Action):
    """--version: the installed version, read from the metadata only when asked (reading it
    would slow every command's start)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS,
                 help="show program's version number and exit"):
        super().__init__(option_strings, dest, nargs=0, default=default, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(f"mrmap {_version()}")
        parser.exit()


def _add_common(p: argparse.ArgumentParser) -> None:
    """-v, --log-level and -q on every command (those a command already has stay its own)."""
    taken = p._option_string_actions
    if "-v" not in taken and "--verbose" not in taken:
        p.add_argument("-v", "--verbose", action="store_true",
                       help="debug log, and a traceback with an error")
    p.add_argument("--log-level", choices=LOG_LEVELS, default=None,
                   help="log level (-v: debug, -q: warning)")
    if "-q" not in taken:
        p.add_argument("-q", dest="log_quiet", action="store_true",
                       help="warnings and errors only")


def build_parser(load: str | None = None) -> argparse.ArgumentParser:
    parser = OneLineParser(prog="mrmap", description=__doc__)
    parser.add_argument("--version", action=_VersionAction)
    parser.add_argument("-v", dest="main_verbose", action="store_true",
                        help="a traceback with an error")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, helptext) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=helptext, description=helptext)
        if name == load:
            _module(module).add_arguments(p)
            _add_common(p)
    return parser


def _module(module: str):
    return importlib.import_module(f"mrmap.deploy.commands.{module}")


def log_level(args: argparse.Namespace) -> int:
    """The root log level the arguments ask for: --log-level, else -v, -q, else the
    command's default (info for the servers, warning for the rest)."""
    if getattr(args, "log_level", None):
        return getattr(logging, args.log_level.upper())
    if getattr(args, "verbose", False):
        return logging.DEBUG
    if getattr(args, "log_quiet", False) or getattr(args, "progress", True) is False:
        return logging.WARNING
    return logging.INFO if args.command in INFO_LOG_COMMANDS else logging.WARNING


def _setup_logs(args: argparse.Namespace) -> None:
    # before the command's own setup_logging, whose basicConfig then leaves this one in place
    logging.basicConfig(level=log_level(args),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if args.command in ZENOH_COMMANDS and os.environ.get("RUST_LOG"):
        import zenoh

        zenoh.init_log_from_env_or("error")  # Zenoh's own log, as RUST_LOG asks


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    name = next((a for a in argv if not a.startswith("-")), None)
    load = name if name in SUBCOMMANDS else None
    with collector_paused_for_start_up():  # the command's imports: no garbage to trace
        parser = build_parser(load)
        args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    _setup_logs(args)
    try:
        return int(_module(SUBCOMMANDS[args.command][0]).run(args) or 0)
    except KeyboardInterrupt:
        print(f"mrmap {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # one handler: a user error is one line, a bug its traceback
        from mrmap.deploy.user_errors import user_error_text

        text = user_error_text(exc)
        if text is None:
            raise
        if args.main_verbose or getattr(args, "verbose", False):
            traceback.print_exc()
        print(f"mrmap {args.command}: {text}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
