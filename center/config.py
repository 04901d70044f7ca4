"""CenterConfig: the roster (robots and their known initial poses), output and timing, read
once from a TOML file at the edge.

TOML layout::

    fleet = "default"            # key prefix mrmap/<fleet>/
    out_dir = "center_out"       # map.pgm / map.yaml / map.png and tiles.msgpack go here
    save_period_s = 10.0         # periodic map save; 0 disables (the final save always happens)
    tile_max_rate_hz = 5.0       # a finest tile is published at most this often (0: no limit)
    coarse_tile_max_rate_hz = 5.0  # the same for a coarse tile (level >= 1)
    stats_period_s = 0.5
    max_registration_bytes = 98304  # optional: a larger payload is refused (0: no limit)
    loop_closure = true          # pose graph + loop closure on its own thread (false: off)
    shutdown_budget_s = 7.0      # SIGTERM -> final save within this (center/shutdown.py)

    [grid]                       # optional: mapping.config.GridConfig fields
    resolution = 0.05

    [register]                   # optional: mapping.config.RegisterConfig fields

    [limits]                     # optional: center.plausibility.PlausibilityLimits fields
    max_extent_m = 10000.0       # a pose beyond +-this [m] is refused

    [[robots]]
    id = "r0"
    initial_pose = [1.0, 2.0, 0.0]   # x [m], y [m], theta [rad]; absent: an unknown start
                                     # (mapped apart until placed: center/joining.py)
    max_rate_hz = 40.0               # optional: registrations/s admitted (center/admission.py)
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

from mrmap.mapping.config import GridConfig, RegisterConfig
from mrmap.mapping.config_check import config_from_dict
from mrmap.mapping.errors import MappingError
from mrmap.protocol import keys
from mrmap.protocol.errors import KeyExprError
from mrmap.protocol.messages import Pose2

from .admission import DEFAULT_MAX_REGISTRATION_BYTES
from .errors import CenterError
from .plausibility import PlausibilityLimits
from .shutdown import SHUTDOWN_BUDGET_S


@dataclass(frozen=True)
class RobotEntry:
    robot_id: str
    initial_pose: Pose2 | None  # None: an unknown start (center/joining.py places it)
    max_rate_hz: float | None = None  # registrations/s the center admits (None: no limit)


@dataclass(frozen=True)
class CenterConfig:
    robots: tuple[RobotEntry, ...] = ()
    fleet: str = "default"
    out_dir: Path | None = None
    save_period_s: float = 10.0
    # a finest tile's publications a second at most: an agent takes a tile from its channel
    # at most every 0.5 s (robot_agent.tile_subscriptions) and an observer gets one batch
    # every 0.2 s (center.observer_tiles), so a faster rate only sends samples nobody reads
    # (docs/decisions/0012-tile-rate-for-readers.md)
    tile_max_rate_hz: float = 5.0
    # coarse tiles change with nearly every registration; agents install them at 5 Hz
    coarse_tile_max_rate_hz: float = 5.0
    stats_period_s: float = 0.5
    queue_capacity: int = 100_000  # registrations waiting for the writer; beyond: refused
    max_registration_bytes: int = DEFAULT_MAX_REGISTRATION_BYTES  # larger: refused
    grid: GridConfig = field(default_factory=GridConfig)
    register: RegisterConfig = field(default_factory=RegisterConfig)
    limits: PlausibilityLimits = field(default_factory=PlausibilityLimits)
    # a pose graph of the registrations, closed and optimized on its own thread
    # (center/loop_closure_thread.py); False: the map is never revisited
    loop_closure: bool = True
    # [s] stop request -> the final save begins; each shutdown step has its share
    # (center/shutdown.py): a supervisor's grace period (docker: 10 s) is not outlived
    shutdown_budget_s: float = SHUTDOWN_BUDGET_S

    @property
    def robot_ids(self) -> frozenset[str]:
        return frozenset(r.robot_id for r in self.robots)

    @property
    def unknown_start_ids(self) -> frozenset[str]:
        """The robots without an initial pose: kept apart until the center places them."""
        return frozenset(r.robot_id for r in self.robots if r.initial_pose is None)

    def to_toml(self) -> str:
        """The config as TOML text that `load_center_config` reads back to an equal config."""
        lines = [f"fleet = {_toml_str(self.fleet)}"]
        if self.out_dir is not None:
            lines.append(f"out_dir = {_toml_str(str(self.out_dir))}")
        lines += [f"save_period_s = {self.save_period_s!r}",
                  f"tile_max_rate_hz = {self.tile_max_rate_hz!r}",
                  f"coarse_tile_max_rate_hz = {self.coarse_tile_max_rate_hz!r}",
                  f"stats_period_s = {self.stats_period_s!r}",
                  f"queue_capacity = {self.queue_capacity!r}",
                  f"max_registration_bytes = {self.max_registration_bytes!r}",
                  f"loop_closure = {'true' if self.loop_closure else 'false'}",
                  f"shutdown_budget_s = {self.shutdown_budget_s!r}", "", "[grid]"]
        lines += [f"{f.name} = {getattr(self.grid, f.name)!r}" for f in fields(self.grid)]
        lines += ["", "[register]"]
        lines += [f"{f.name} = {getattr(self.register, f.name)!r}"
                  for f in fields(self.register)]
        lines += ["", "[limits]"]
        lines += [f"{f.name} = {getattr(self.limits, f.name)!r}" for f in fields(self.limits)]
        for r in self.robots:
            lines += ["", "[[robots]]", f"id = {_toml_str(r.robot_id)}"]
            if r.initial_pose is not None:
                x, y, th = r.initial_pose
                lines.append(f"initial_pose = [{x!r}, {y!r}, {th!r}]")
            if r.max_rate_hz is not None:
                lines.append(f"max_rate_hz = {r.max_rate_hz!r}")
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
    """A CenterConfig from a TOML table: unknown keys, wrong types, out-of-range values and
    bad robot ids refused by the key's name (mapping.config_check); absent keys keep the
    dataclass defaults."""
    if not isinstance(raw, dict):
        raise CenterError(f"{name}: expected a table of keys")
    raw = dict(raw)
    robots_raw = raw.pop("robots", [])
    try:
        config = config_from_dict(CenterConfig, raw, name)
        if not isinstance(robots_raw, list):
            raise CenterError(f"{name}: robots: expected [[robots]] tables")
        robots = tuple(_robot_entry(e, f"{name}: robots[{k}]")
                       for k, e in enumerate(robots_raw))
        keys.check_id(config.fleet, "fleet id")
    except (MappingError, KeyExprError) as e:
        raise CenterError(str(e)) from None
    seen: set[str] = set()
    for k, r in enumerate(robots):
        if r.robot_id in seen:
            raise CenterError(f"{name}: robots[{k}]: duplicate robot id {r.robot_id!r}")
        seen.add(r.robot_id)
    return replace(config, robots=robots)


def _robot_entry(entry, where: str) -> RobotEntry:
    if not isinstance(entry, dict):
        raise CenterError(f"{where}: expected a table with 'id' and 'initial_pose'")
    extra = set(entry) - {"id", "initial_pose", "max_rate_hz"}
    if extra:
        raise CenterError(f"{where}: unknown keys {sorted(extra)} (known: id, initial_pose, "
                          "max_rate_hz)")
    if "id" not in entry:
        raise CenterError(f"{where}: needs an 'id'")
    try:
        robot_id = keys.check_id(entry["id"])
    except KeyExprError as e:
        raise CenterError(f"{where}: id: {e}") from None
    fields_ = {"robot_id": robot_id, "initial_pose": entry.get("initial_pose")}
    if "max_rate_hz" in entry:
        fields_["max_rate_hz"] = entry["max_rate_hz"]
    return config_from_dict(RobotEntry, fields_, where)
