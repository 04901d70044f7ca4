"""AgentConfig: one robot's agent, resolved once at the edge."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

from mrmap.mapping.config import MappingConfig
from mrmap.mapping.matching import MatcherKind
from mrmap.protocol.messages import Pose2


@dataclass(frozen=True)
class AgentTuning:
    """The agent loop's tuning (the replica's and the tile channels' own rules, with their
    measurements, stay in robot_agent/replica.py and tile_subscriptions.py)."""

    # every-tile samples held for the matching thread until the robot's first look (then
    # the tiles of its view, one channel each); beyond, the oldest go (a newer version of a
    # tile supersedes them). <= 35 MB
    tile_channel_samples: int = 2048
    # the robot's view (the tiles it subscribes to) is taken every this many scans: it
    # changes with tiles of 3.2 m, and taking it cost ~0.2 ms a scan with 12 agents on 2 cores
    view_every_scans: int = 4
    # paced runs: center tiles installed per scan at most, each tile's channel taken from
    # at most every install_period_s [s] (fast runs: no limit; see replica.INSTALLS_PER_SCAN
    # and tile_subscriptions.INSTALL_PERIOD_S for what was measured)
    installs_per_scan: int = 8
    install_period_s: float = 0.5


class SourceKind(Enum):
    SIM = "sim"  # an in-process sim2d body (its own Simulation with only this robot)
    ZENOH = "zenoh"  # raw scan/odom topics from a driver (`mrmap sim-robot` or hardware)
    LOG = "log"  # a recorded CARMEN log or ROS bag (robot_agent.log_source.LogSource)
    ROS2 = "ros2"  # a ROS 2 robot's LaserScan / Odometry over rmw_zenoh (robot_agent.ros2_source)


@dataclass(frozen=True)
class RosConfig:
    """ROS side of an agent: the ros2 source's domain / namespace / topics, and a bag's
    topics for the log source (None: found from the bag's types); laser mount on the robot
    (x [m], y [m], yaw [rad]; None: the bag's /tf_static, or none on a live robot)."""

    domain: int = 0
    namespace: str = ""
    scan_topic: str | None = None
    odom_topic: str | None = None
    laser_offset: Pose2 | None = None


@dataclass(frozen=True)
class AgentConfig:
    robot_id: str
    fleet: str = "default"
    source: SourceKind = SourceKind.SIM
    world: str = "office_maze"
    fleet_size: int = 3  # robots of the world's default fleet (the spec of robot k needs n > k)
    seed: int = 0
    duration_s: float = 120.0  # sim time to run (sim source); 0 = until stopped
    fast: bool = False  # sim source: as fast as possible instead of paced to real time
    # sim source: simulate the whole default fleet (other robots' bodies in the scans, the
    # serial pipeline's exact world) instead of this robot's body alone
    fleet_bodies: bool = False
    initial_pose: Pose2 | None = None  # None: the sim spec's start pose (known, as in the paper)
    # the start is unknown: (0, 0, 0) in its own frame until the center places it
    # (robot_agent/unplaced.py); the roster entry must have no initial pose
    unknown_start: bool = False
    matcher: MatcherKind = MatcherKind.HECTOR
    use_odometry: bool = True
    mapping: MappingConfig = field(default_factory=MappingConfig)
    out_dir: Path | None = None  # TUM trajectories + agent_<id>.json summary
    # Flow control: at most this many registrations unacknowledged. In fast mode the agent
    # waits for acks beyond it, so it never runs ahead of the shared map by more than this.
    max_unacked: int = 1
    wait_for_acks: bool | None = None  # None: wait in fast mode only (a paced robot can't)
    ack_timeout_s: float = 5.0  # resend the unacknowledged after this long without an ack
    center_wait_s: float = 120.0  # wait this long for the center before the first query
    drain_timeout_s: float = 10.0  # at the end, wait this long for the last acks
    query_timeout_s: float = 10.0
    # log source: scans [log_first, log_stop) of log_path; the usable-range cutoff is
    # mapping.sensor.usable_range; fast replays as fast as acks allow, else real time
    log_path: Path | None = None
    log_first: int = 0
    log_stop: int | None = None
    ros: RosConfig = field(default_factory=RosConfig)
    # paced sim source: drop a scan the agent is later than this for (a real driver's scans
    # do not wait); 0 = never drop, fall behind instead
    drop_late_s: float = 0.0
    # paced sim source: sense from this wall-clock instant [s, Unix time] (every agent of a
    # run on one clock; scans an agent was not ready for count as dropped/late); None: at
    # the first frame
    start_at: float | None = None
    # paced sim source: capture nothing from this instant on [s, Unix time] (a fleet's
    # sources ending together, SimSource); None: when duration_s of sim time is done
    stop_at: float | None = None
    # zenoh source: finish after this long without a frame, once frames came; 0 = never
    idle_exit_s: float = 0.0
    # durable outbox (robot_agent.outbox_store): its folder; None = <out_dir>/state, or an
    # in-memory outbox when there is no out_dir either
    state_dir: Path | None = None
    outbox_max_pending: int = 20_000  # beyond: the oldest pending registration is dropped
    # on start, ask the center for the pose it last registered for this robot and start there
    resume: bool = True
    tuning: AgentTuning = field(default_factory=AgentTuning)

    @property
    def waits_for_acks(self) -> bool:
        return self.fast if self.wait_for_acks is None else self.wait_for_acks
