"""deploy.agent_starts: with a lead, the other agents start only once the lead is alive (or
a registration is in, or the lead exited); without one, all at once. Real child processes
(a sleeping Python each) stand for the agents."""

import sys

from mrmap.deploy.agent_starts import AgentStarts
from mrmap.deploy.distributed import ChildProcesses, supervised


class SeenFleet:
    """What AgentStarts reads of a FleetWatch: robot ids alive, registrations in."""

    def __init__(self):
        self.alive: set[str] = set()
        self.count = 0

    def registered(self) -> int:
        return self.count


def _argvs(ids):
    return {rid: (lambda _port: [sys.executable, "-c", "import time; time.sleep(30)"])
            for rid in ids}


def test_the_others_start_once_the_lead_is_alive(tmp_path):
    with supervised(ChildProcesses(tmp_path / "logs")) as children:
        starts = AgentStarts(children, _argvs(["r0", "r1", "r2"]), 7447, (), lead_first=True)
        seen = SeenFleet()
        starts.start_first()
        starts.poll(seen)
        assert starts.names == {"agent_r0"} and not starts.all_started
        seen.alive.add("r1")  # another robot's token is not the lead's
        starts.poll(seen)
        assert starts.names == {"agent_r0"}
        seen.alive.add("r0")
        starts.poll(seen)
        assert starts.names == {"agent_r0", "agent_r1", "agent_r2"} and starts.all_started
        assert set(children.procs) == starts.names


def test_a_registration_or_a_dead_lead_starts_the_others(tmp_path):
    with supervised(ChildProcesses(tmp_path / "logs")) as children:
        starts = AgentStarts(children, _argvs(["a", "b"]), 7447, (), lead_first=True)
        seen = SeenFleet()
        starts.start_first()
        seen.count = 1
        starts.poll(seen)
        assert starts.names == {"agent_a", "agent_b"}
    with supervised(ChildProcesses(tmp_path / "logs2")) as children:
        starts = AgentStarts(children, _argvs(["a", "b"]), 7447, (), lead_first=True)
        starts.start_first()
        children.procs["agent_a"].kill()
        children.procs["agent_a"].wait(30)
        starts.poll(SeenFleet())
        assert "agent_b" in starts.names


def test_without_a_lead_every_agent_starts_at_once(tmp_path):
    with supervised(ChildProcesses(tmp_path / "logs")) as children:
        starts = AgentStarts(children, _argvs(["r0", "r1"]), 7447, (), lead_first=False)
        starts.start_first()
        assert starts.names == {"agent_r0", "agent_r1"} and starts.all_started
