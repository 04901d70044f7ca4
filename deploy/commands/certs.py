"""`mrmap certs`: a fleet CA and one key + certificate per identity (thin shell over
deploy.certs)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, help="the fleet directory")
    parser.add_argument("--robots", default=None, metavar="R0,R1,...",
                        help="robot ids of a new fleet (each gets a certificate, CN = id)")
    parser.add_argument("--hosts", default="", metavar="NAME,...",
                        help="the routers' host names or addresses (certificate SANs, checked "
                             "by connecting clients); localhost and 127.0.0.1 always")
    parser.add_argument("--add", default=None, metavar="R3,...",
                        help="add robots to the existing fleet in --out (restart the routers "
                             "afterwards: their rules are fixed when they start)")
    parser.add_argument("--fleet", default="default", help="fleet id (key prefix mrmap/<fleet>/)")
    parser.add_argument("--keep-existing", action="store_true",
                        help="with --robots: a directory that already holds a fleet is left "
                             "as it is (exit 0), e.g. a container started again")


def run(args: argparse.Namespace) -> int:
    from mrmap.deploy.certs import add_robots, create_fleet, load_fleet
    from mrmap.protocol.errors import MrmapError

    if (args.robots is None) == (args.add is None):
        print("mrmap certs: give either --robots R0,R1,... (a new fleet) or --add R3 "
              "(an existing one)", file=sys.stderr)
        return 2
    try:
        if args.keep_existing and args.robots is not None and (args.out / "ca.key").exists():
            fleet = load_fleet(args.out)
            print(f"fleet {fleet.fleet} in {args.out} kept: robots {', '.join(fleet.robots)}",
                  file=sys.stderr)
            return 0
        if args.add is not None:
            fleet = add_robots(args.out, args.add.split(","))
        else:
            fleet = create_fleet(args.out, args.robots.split(","),
                                 [h.strip() for h in args.hosts.split(",") if h.strip()],
                                 args.fleet)
    except (MrmapError, OSError) as e:
        print(f"mrmap certs: {e}", file=sys.stderr)
        return 2
    print(f"fleet {fleet.fleet} in {args.out}: robots {', '.join(fleet.robots)}; router names "
          f"{', '.join(fleet.hosts)}; give each host only its folder {args.out}/hosts/<host>",
          file=sys.stderr)
    return 0
