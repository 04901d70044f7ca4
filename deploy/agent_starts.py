"""When a fleet run starts its agents: all at once, or the first one (the lead) before the
others.

A demo's first registration needs the center and one agent. On 2 cores, starting every agent
at once shared the cores four ways while each process imported and loaded its kernels
(~1.6 CPU s each), so the first registration waited for all of them. With a lead, the center
and the lead agent have the cores to themselves; the other agents start once the lead is up
(its liveliness token, declared after its kernels are loaded), a registration is in, the
lead has exited, or LEAD_WAIT_S has passed, whichever comes first. The fleet is complete
about as soon as before (the same CPU in all), its first registration comes sooner.
"""

from __future__ import annotations

import time
from collections.abc import Callable

LEAD_WAIT_S = 10.0  # [s] the other agents start at the latest this long after the lead


class AgentStarts:
    """Starts the agents of `agent_argvs` (robot id -> command line of the port) as children
    `agent_<id>`; lead_first: the first robot's first (see the module docstring)."""

    def __init__(self, children, agent_argvs: dict[str, Callable[[int], list[str]]],
                 port: int, secure_args, lead_first: bool):
        self._children, self._argvs, self._port = children, agent_argvs, port
        self._secure = tuple(secure_args)
        ids = list(agent_argvs)
        self._waiting = ids[1:] if lead_first and len(ids) > 1 else []
        self._first = [rid for rid in ids if rid not in self._waiting]
        self._lead_started_at: float | None = None
        self.names: set[str] = set()

    @property
    def started(self) -> bool:
        """Whether the first agents were started."""
        return bool(self.names)

    @property
    def all_started(self) -> bool:
        return self.started and not self._waiting

    def start_first(self) -> None:
        """The lead (or, without one, every agent)."""
        for rid in self._first:
            self._start(rid)
        self._lead_started_at = time.monotonic()

    def poll(self, watch) -> None:
        """Start the waiting agents when due (watch: a FleetWatch, its `alive` robot ids and
        `registered()`)."""
        if not self._waiting or self._lead_started_at is None:
            return
        lead = self._first[0]
        proc = self._children.procs.get(f"agent_{lead}")
        if lead in watch.alive or watch.registered() > 0 or \
                (proc is not None and proc.poll() is not None) or \
                time.monotonic() - self._lead_started_at >= LEAD_WAIT_S:
            waiting, self._waiting = self._waiting, []
            for rid in waiting:
                self._start(rid)

    def _start(self, rid: str) -> None:
        self._children.start(f"agent_{rid}", [*self._argvs[rid](self._port), *self._secure])
        self.names.add(f"agent_{rid}")
