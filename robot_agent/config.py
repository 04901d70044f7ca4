"""AgentConfig: one robot's agent, resolved once at the edge."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

from mrmap.mapping.config import MappingConfig
from mrmap.mapping.matching import MatcherKind
from mrmap.protocol.messages import Pose2


class SourceKind(Enum):
    SIM = "sim"  # an in-process sim2d body (its own Simulation with only this robot)
    ZENOH = "zenoh"  # raw scan/odom topics from a driver (`mrmap sim-robot` or hardware)
    LOG = "log"  # a recorded CARMEN log (robot_agent.log_source.LogSource)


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
    # mapping.register.usable_range; fast replays as fast as acks allow, else real time
    log_path: Path | None = None
    log_first: int = 0
    log_stop: int | None = None
    # paced sim source: drop a scan the agent is later than this for (a real driver's scans
    # do not wait); 0 = never drop, fall behind instead
    drop_late_s: float = 0.0
    # paced sim source: sense from this wall-clock instant [s, Unix time] (every agent of a
    # run on one clock; scans an agent was not ready for count as dropped/late); None: at
    # the first frame
    start_at: float | None = None
    # zenoh source: finish after this long without a frame, once frames came; 0 = never
    idle_exit_s: float = 0.0
    # durable outbox (robot_agent.outbox_store): its folder; None = <out_dir>/state, or an
    # in-memory outbox when there is no out_dir either
    state_dir: Path | None = None
    outbox_max_pending: int = 20_000  # beyond: the oldest pending registration is dropped
    # on start, ask the center for the pose it last registered for this robot and start there
    resume: bool = True

    @property
    def waits_for_acks(self) -> bool:
        return self.fast if self.wait_for_acks is None else self.wait_for_acks
