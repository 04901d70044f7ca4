"""Options shared by `mrmap demo` (distributed) and `mrmap demo --serial`."""

from __future__ import annotations

import argparse
from dataclasses import asdict, dataclass, field
from pathlib import Path

from mrmap.deploy.commands._process import positive_float, positive_int
from mrmap.mapping.matching import MatcherKind

MATCHERS = tuple(k.value for k in MatcherKind)


@dataclass
class DemoOptions:
    world: str = "office_maze"
    robots: int = 3
    duration: float = 120.0  # simulated seconds
    seed: int = 0
    matcher: MatcherKind = MatcherKind.HECTOR
    use_odometry: bool = True
    fast: bool = False  # as fast as it can instead of paced to real time
    out: Path = field(default_factory=lambda: Path("out/demo"))
    serial: bool = False
    # odometry noise alpha1..alpha4 (sim2d OdometryNoiseConfig); None = sim2d's (the paper's)
    odom_alphas: tuple[float, float, float, float] | None = None
    odometry_baseline: bool = True  # serial: also build the odometry-only and true-pose maps
    progress: bool = True  # progress lines on stderr
    viewer: object = None  # deploy.viewer.child.ViewRequest: --view / --record
    # a fleet directory (`mrmap certs`): a secure router between the center and the agents,
    # every process with --secure (the distributed demo only)
    secure: Path | None = None
    # None: the mode's default (distributed: the center closes loops; serial: off, opt-in
    # with True: mapping.loop_pipeline, see docs/results.md); False: off everywhere
    loop_closure: bool | None = None
    unknown_start: tuple[str, ...] = ()  # robots mapped in own frames until placed

    def __post_init__(self):
        from mrmap.deploy.user_errors import UsageError

        try:
            self.matcher = MatcherKind(self.matcher)  # a caller's string too
        except ValueError:
            raise UsageError(f"--matcher must be one of {MATCHERS}, got {self.matcher!r}") \
                from None

    def as_dict(self) -> dict:
        d = asdict(self)
        d["out"] = str(self.out)
        if self.secure is not None:
            d["secure"] = str(self.secure)
        d["matcher"] = self.matcher.value
        return d


def add_demo_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--world", default=DemoOptions.world,
                        help="sim2d world name or file (default %(default)s)")
    parser.add_argument("--robots", type=positive_int, default=DemoOptions.robots,
                        help="number of robots (default %(default)s)")
    parser.add_argument("--duration", type=positive_float, default=DemoOptions.duration,
                        help="simulated seconds (default %(default)s)")
    parser.add_argument("--seed", type=int, default=DemoOptions.seed,
                        help="random seed of the simulation noise (default %(default)s)")
    parser.add_argument("--matcher", choices=MATCHERS, default=DemoOptions.matcher.value,
                        help="scan matcher (default %(default)s)")
    parser.add_argument("--no-odom", dest="use_odometry", action="store_false",
                        help="ignore wheel odometry in PositionUpdate (original Hector)")
    parser.add_argument("--fast", action="store_true",
                        help="run as fast as possible instead of in real time")
    parser.add_argument("--serial", action="store_true",
                        help="all robots in one process on one map (the serial baseline)")
    parser.add_argument("--out", type=Path, default=Path("out/demo"),
                        help="output folder (default %(default)s)")
    parser.add_argument("--secure", type=Path, default=None, metavar="DIR",
                        help="fleet directory from `mrmap certs` (robots r0..rN-1): a secure "
                             "router, TLS and access control between the processes")
    parser.add_argument("--odom-noise", dest="odom_alphas", type=float, nargs=4, default=None,
                        metavar=("A1", "A2", "A3", "A4"),
                        help="odometry noise alpha1..alpha4 (default: the paper's values)")
    parser.add_argument("--no-baseline", dest="odometry_baseline", action="store_false",
                        help="serial: skip the reference maps (odometry alone, true poses)")
    parser.add_argument("-q", "--quiet", dest="progress", action="store_false",
                        help="no progress lines on stderr")
    parser.add_argument("--loop-closure", action="store_true", default=None,
                        help="serial: close loops (pose graph; robot_<id>.online.tum = live); "
                             "the distributed demo closes loops in the center by default")
    parser.add_argument("--no-loop-closure", dest="loop_closure", action="store_false",
                        help="no loop closure (distributed: the center's pose graph off)")
    parser.add_argument("--unknown-start", type=_robot_list, default=(), metavar="R1,R2",
                        help="these robots start at an unknown pose and join once the global "
                             "search (serial: in the process; distributed: in the center) "
                             "places them in the shared map")


def _robot_list(text: str) -> tuple[str, ...]:
    """argparse type of --unknown-start (deploy.unknown_start.robot_list), imported only
    when the option is given: that module imports the mapper, numba with it, and the
    distributed demo's own process starts its children without numba."""
    from mrmap.deploy.unknown_start import robot_list

    return robot_list(text)


def options_from_args(args: argparse.Namespace) -> DemoOptions:
    """DemoOptions from parsed arguments; fields a parser lacks keep their defaults."""
    from mrmap.deploy.user_errors import UsageError

    base = DemoOptions()
    values = {k: getattr(args, k) for k in base.as_dict() if hasattr(args, k)}
    opts = DemoOptions(**values)
    if opts.robots < 1:
        raise UsageError(f"--robots must be >= 1, got {opts.robots}")
    if not opts.duration > 0:
        raise UsageError(f"--duration must be > 0, got {opts.duration}")
    opts.out = Path(opts.out)
    if opts.odom_alphas is not None:
        opts.odom_alphas = tuple(float(a) for a in opts.odom_alphas)
        if len(opts.odom_alphas) != 4 or min(opts.odom_alphas) < 0:
            raise UsageError(f"--odom-noise needs 4 values >= 0, got {opts.odom_alphas}")
    return opts
