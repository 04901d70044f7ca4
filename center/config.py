"""CenterConfig: the roster (robots and their known initial poses), output and timing, read
once from a TOML file at the edge.

TOML layout::

    fleet = "default"            # key prefix mrmap/<fleet>/
    out_dir = "center_out"       # map.pgm / map.yaml / map.png and tiles.msgpack go here
    save_period_s = 10.0         # periodic map save; 0 disables (the final save always happens)
    tile_max_rate_hz = 20.0      # a tile is published at most this often (0: no limit)
    coarse_tile_max_rate_hz = 5.0  # the same for a coarse tile (level >= 1)
    stats_period_s = 0.5

    [grid]                       # optional: mapping.config.GridConfig fields
    resolution = 0.05

    [register]                   # optional: mapping.config.RegisterConfig fields

    [limits]                     # optional: center.plausibility.PlausibilityLimits fields
    max_extent_m = 10000.0       # a pose beyond +-this [m] is refused

    [[robots]]
    id = "r0"
    initial_pose = [1.0, 2.0, 0.0]   # x [m], y [m], theta [rad]
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path

from mrmap.mapping.config import GridConfig, RegisterConfig
from mrmap.protocol.messages import Pose2

from .errors import CenterError
from .plausibility import PlausibilityLimits


@dataclass(frozen=True)
class RobotEntry:
    robot_id: str
    initial_pose: Pose2


@dataclass(frozen=True)
class CenterConfig:
    robots: tuple[RobotEntry, ...] = ()
    fleet: str = "default"
    out_dir: Path | None = None
    save_period_s: float = 10.0
    tile_max_rate_hz: float = 20.0
    # coarse tiles change with nearly every registration; agents install them at 5 Hz
    coarse_tile_max_rate_hz: float = 5.0
    stats_period_s: float = 0.5
    queue_capacity: int = 100_000  # registrations waiting for the writer; beyond: refused
    grid: GridConfig = field(default_factory=GridConfig)
    register: RegisterConfig = field(default_factory=RegisterConfig)
    limits: PlausibilityLimits = field(default_factory=PlausibilityLimits)

    @property
    def robot_ids(self) -> frozenset[str]:
        return frozenset(r.robot_id for r in self.robots)

    def to_toml(self) -> str:
        """The config as TOML text that `load_center_config` reads back to an equal config."""
        lines = [f"fleet = {_toml_str(self.fleet)}"]
        if self.out_dir is not None:
            lines.append(f"out_dir = {_toml_str(str(self.out_dir))}")
        lines += [f"save_period_s = {self.save_period_s!r}",
                  f"tile_max_rate_hz = {self.tile_max_rate_hz!r}",
                  f"coarse_tile_max_rate_hz = {self.coarse_tile_max_rate_hz!r}",
                  f"stats_period_s = {self.stats_period_s!r}",
                  f"queue_capacity = {self.queue_capacity!r}", "", "[grid]"]
        lines += [f"{f.name} = {getattr(self.grid, f.name)!r}" for f in fields(self.grid)]
        lines += ["", "[register]"]
        lines += [f"{f.name} = {getattr(self.register, f.name)!r}"
                  for f in fields(self.register)]
        lines += ["", "[limits]"]
        lines += [f"{f.name} = {getattr(self.limits, f.name)!r}" for f in fields(self.limits)]
        for r in self.robots:
            x, y, th = r.initial_pose
            lines += ["", "[[robots]]", f"id = {_toml_str(r.robot_id)}",
                      f"initial_pose = [{x!r}, {y!r}, {th!r}]"]
        return "\n".join(lines) + "\n"


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def load_center_config(path: str | Path) -> CenterConfig:
    """Read and check a center TOML file; CenterError names the file and the field."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise CenterError(f"center config {path}: {e}") from e
    return center_config_from_dict(raw, str(path))


def center_config_from_dict(raw: dict, name: str = "<center config>") -> CenterConfig:
    known = {"fleet", "out_dir", "save_period_s", "tile_max_rate_hz",
             "coarse_tile_max_rate_hz", "stats_period_s",
             "queue_capacity", "grid", "register", "limits", "robots"}
    extra = set(raw) - known
    if extra:
        raise CenterError(f"{name}: unknown keys {sorted(extra)}")
    robots = []
    seen = set()
    for k, entry in enumerate(raw.get("robots", [])):
        where = f"{name}: robots[{k}]"
        if not isinstance(entry, dict) or not isinstance(entry.get("id"), str) \
                or not entry["id"]:
            raise CenterError(f"{where}: needs a non-empty string 'id'")
        pose = entry.get("initial_pose", [0.0, 0.0, 0.0])
        if not (isinstance(pose, list) and len(pose) == 3
                and all(isinstance(v, int | float) and math.isfinite(v) for v in pose)):
            raise CenterError(f"{where}: initial_pose must be [x, y, theta] finite numbers")
        if entry["id"] in seen:
            raise CenterError(f"{where}: duplicate robot id {entry['id']!r}")
        seen.add(entry["id"])
        robots.append(RobotEntry(entry["id"], (float(pose[0]), float(pose[1]), float(pose[2]))))
    out_dir = raw.get("out_dir")
    try:
        return CenterConfig(
            robots=tuple(robots),
            fleet=str(raw.get("fleet", "default")),
            out_dir=Path(out_dir) if out_dir else None,
            save_period_s=float(raw.get("save_period_s", 10.0)),
            tile_max_rate_hz=float(raw.get("tile_max_rate_hz", 20.0)),
            coarse_tile_max_rate_hz=float(raw.get("coarse_tile_max_rate_hz", 5.0)),
            stats_period_s=float(raw.get("stats_period_s", 0.5)),
            queue_capacity=int(raw.get("queue_capacity", 100_000)),
            grid=GridConfig(**raw.get("grid", {})),
            register=RegisterConfig(**raw.get("register", {})),
            limits=PlausibilityLimits(**raw.get("limits", {})),
        )
    except (TypeError, ValueError) as e:
        raise CenterError(f"{name}: {e}") from e
