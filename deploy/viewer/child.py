"""`--view` / `--record` on `mrmap demo` and `mrmap replay`: the viewer as one more child
process of the run, a client of its center like the agents."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class ViewRequest:
    http: tuple[str, int] | None = ("127.0.0.1", 8080)
    foxglove: tuple[str, int] | None = ("127.0.0.1", 8765)
    record: str | None = None  # an MCAP file
    preset: str | None = None  # the run's mapping preset, into the recording's metadata
    nice: int | None = None  # the viewer's --nice (None: its default)
    outputs_nice: int | None = None  # its --outputs-nice (None: its default)
    sched: str | None = None  # its --sched (None: its default, idle)
    mapping_config: str | None = None  # the run's resolved MappingConfig (JSON), likewise
    level: int | None = None  # its --level (None: its default, the finest)
    poses: str | None = None  # its --poses (None: its default)
    agents_tiles: bool = False  # its --agents-tiles (benchmarks)


VIEWER_START_TIMEOUT_S = 60.0


def add_view_request_arguments(parser: argparse.ArgumentParser) -> None:
    from mrmap.deploy.commands.view import host_port

    parser.add_argument("--view", action="store_true",
                        help="start a viewer (mrmap view): a browser page at --http and a "
                             "Foxglove server at --foxglove; their addresses are printed")
    parser.add_argument("--http", type=host_port, default=("127.0.0.1", 8080),
                        metavar="HOST:PORT", help="--view: the page (default 127.0.0.1:8080)")
    parser.add_argument("--foxglove", type=host_port, default=("127.0.0.1", 8765),
                        metavar="HOST:PORT",
                        help="--view: the Foxglove server (default 127.0.0.1:8765)")
    parser.add_argument("--record", default=None, metavar="FILE.mcap",
                        help="record the run (map, poses, scans, stats) into an MCAP file")


def view_request_from_args(args: argparse.Namespace, preset: str | None = None,
                           mapping_config: dict | None = None) -> ViewRequest | None:
    """The run's --view / --record request (None: neither); preset and mapping_config
    (MappingConfig.to_dict()) go into a recording's metadata."""
    record = getattr(args, "record", None)
    if not getattr(args, "view", False) and record is None:
        return None
    if record is not None and not str(record).endswith(".mcap"):
        raise SystemExit(f"--record {record!r}: the file must end in .mcap")
    view = getattr(args, "view", False)
    return ViewRequest(http=args.http if view else None,
                       foxglove=args.foxglove if view else None,
                       # absolute: the viewer child runs in another folder
                       record=None if record is None else str(Path(record).resolve()),
                       preset=preset,
                       mapping_config=None if mapping_config is None
                       else json.dumps(mapping_config, sort_keys=True))


def viewer_argv(port: int, request: ViewRequest) -> list[str]:
    from mrmap.deploy.distributed import cli_argv

    argv = cli_argv("view", "--connect", f"tcp/127.0.0.1:{port}", "--listen",
                    "tcp/127.0.0.1:0")
    argv += ["--http", f"{request.http[0]}:{request.http[1]}"] if request.http \
        else ["--no-http"]
    argv += ["--foxglove", f"{request.foxglove[0]}:{request.foxglove[1]}"] \
        if request.foxglove else ["--no-foxglove"]
    if request.nice is not None:
        argv += ["--nice", str(request.nice)]
    if request.outputs_nice is not None:
        argv += ["--outputs-nice", str(request.outputs_nice)]
    if request.sched is not None:
        argv += ["--sched", request.sched]
    if request.level is not None:
        argv += ["--level", str(request.level)]
    if request.poses is not None:
        argv += ["--poses", request.poses]
    if request.agents_tiles:
        argv += ["--agents-tiles"]
    if request.record:
        argv += ["--record", str(request.record)]
        if request.preset:
            argv += ["--preset", request.preset]
        if request.mapping_config:
            argv += ["--mapping-config-json", request.mapping_config]
    return argv


def start_viewer(children, port: int, request: ViewRequest) -> None:
    """Start the viewer child (named "viewer"), wait for its servers and print where they
    are."""
    from mrmap.deploy.distributed import wait_for_port

    children.start("viewer", viewer_argv(port, request))
    for label, address, scheme in (("page", request.http, "http"),
                                   ("foxglove", request.foxglove, "ws")):
        if address is not None:
            wait_for_port(address[1], VIEWER_START_TIMEOUT_S, children)
            print(f"[view] {label} at {scheme}://{address[0]}:{address[1]}/",
                  file=sys.stderr, flush=True)
    if request.record:
        print(f"[view] recording into {request.record}", file=sys.stderr, flush=True)
