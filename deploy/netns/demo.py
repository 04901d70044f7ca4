"""The multi-host demo: the deployment of issue 6 §2 in network namespaces, real processes.

    fleet host:    fleet-router (mrmap router, listens on the wireless link)
                   center       (client of fleet-router over loopback)
    robotN host:   robotN-router (mrmap router; connects to fleet-router over the link)
                   robotN-agent  (mrmap agent --source zenoh; client of robotN-router)
                   robotN-driver (mrmap sim-robot: its body in its own copy of the world)

Process names are the service names of deploy/docker-compose.yml. A partition of a robot
host cuts it from the fleet, never from its own driver. Faults are timed `Step`s (see
deploy.netns.scenarios) run while the drivers drive.
"""

from __future__ import annotations

import json
import logging
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

from mrmap.deploy.netns.errors import NetnsError
from mrmap.deploy.netns.faults import Faults, NoFaults
from mrmap.deploy.netns.ledger import Accounting, MissingLedgerError, account_run, all_applied
from mrmap.deploy.netns.probe import REPO_ROOT, probe_argv
from mrmap.deploy.netns.process import ManagedProcess
from mrmap.deploy.netns.topology import Host, Topology
from mrmap.mapping.matching import MatcherKind

log = logging.getLogger("mrmap.netns")

ROUTER_PORT = 7447
CENTER_PORT = 7448  # the center is a client, but Zenoh still listens: keep off the router's
AGENT_READY_TEXT = "map replica has"  # the agent's log line once its map query is answered


@dataclass(frozen=True)
class MultihostOptions:
    robots: int = 3
    world: str = "office_maze"
    seed: int = 0
    duration_s: float = 40.0  # simulated seconds each driver drives (paced to real time)
    matcher: MatcherKind = MatcherKind.HECTOR
    fleet: str = "default"
    startup_timeout_s: float = 90.0  # per process group (numba compiles on first start)
    settle_timeout_s: float = 60.0  # after driving: wait for every registration to be applied
    # every process with --secure <out>/certs (TLS, mutual TLS, the routers' access control);
    # False (`mrmap faults --insecure`): plain tcp, for a single trusted host
    secure: bool = True

    def __post_init__(self):
        object.__setattr__(self, "matcher", MatcherKind(self.matcher))  # a caller's string too


@dataclass(frozen=True)
class Step:
    """A timed action on the deployment, `at_s` seconds after the drivers start."""

    at_s: float
    label: str
    apply: Callable[[FleetDeployment], None]
    heals: bool = False  # ends a fault: recovery is measured from the last such step


@dataclass
class DemoResult:
    out: Path
    avg_grid_distance_m: float | None
    accounting: Accounting | None
    missing: str | None  # why accounting is None
    heal_times: list[float] = field(default_factory=list)
    steps_done: list[tuple[float, str]] = field(default_factory=list)
    exits: dict[str, int | None] = field(default_factory=dict)
    agents: dict[str, dict] = field(default_factory=dict)

    def as_dict(self) -> dict:
        d = asdict(self)
        d["out"] = str(self.out)
        d["accounting"] = self.accounting.as_dict() if self.accounting else None
        return d


def robot_id(index: int) -> str:
    return f"r{index}"


class FleetDeployment:
    """Starts and stops the demo's processes in a Topology; steps reach them by name."""

    def __init__(self, topo: Topology, opts: MultihostOptions, out: Path) -> None:
        self.topo, self.opts, self.out = topo, opts, Path(out)
        self.processes: dict[str, ManagedProcess] = {}
        self._env = {"PYTHONPATH": str(REPO_ROOT), "PYTHONUNBUFFERED": "1"}
        from mrmap.sim2d.world import load_world

        self.world = load_world(opts.world)
        self.specs = self.world.default_robots(opts.robots, opts.seed)

    # -- argv -------------------------------------------------------------------------------

    @property
    def certs_dir(self) -> Path:
        return self.out / "certs"

    def host_certs_dir(self, name: str) -> Path:
        """What process `name`'s host holds of the fleet (deploy/host_certs.py): ca.pem,
        fleet.json and only that host's identities' keys (the fleet host's: center, router)."""
        from mrmap.deploy.host_certs import FLEET_HOST, host_dir

        host = self.host_of(name)
        if host is self.topo.fleet:
            return host_dir(self.certs_dir, FLEET_HOST)
        return host_dir(self.certs_dir, robot_id([h.name for h in self.topo.robots]
                                                 .index(host.name)))

    def _mrmap(self, *args: str) -> list[str]:
        return [sys.executable, "-m", "mrmap.deploy.cli", *args]

    def _client_of_local_router(self) -> list[str]:
        return ["--mode", "client", "--connect", f"tcp/127.0.0.1:{ROUTER_PORT}"]

    def _sim_args(self) -> list[str]:
        o = self.opts
        return ["--fleet", o.fleet, "--world", o.world, "--fleet-size", str(o.robots),
                "--seed", str(o.seed)]

    def argv(self, name: str) -> list[str]:
        """The command of process `name` (fleet-router, center, robotN-router/-agent/-driver);
        secure: with its own host's certificates, a robot host's router as `<robot>-router`."""
        argv = self._command(name)
        if not self.opts.secure:
            return argv
        if name.endswith("-router") and name != "fleet-router":
            from mrmap.deploy.certs import robot_router_identity

            host = self.host_of(name)
            rid = robot_id([h.name for h in self.topo.robots].index(host.name))
            argv += ["--identity", robot_router_identity(rid)]
        return [*argv, "--secure", str(self.host_certs_dir(name))]

    def _command(self, name: str) -> list[str]:
        fleet_ip = self.topo.fleet.address
        if name == "fleet-router":
            return self._mrmap("router", "--listen", f"tcp/0.0.0.0:{ROUTER_PORT}")
        if name == "center":
            return self._mrmap("center", "--config", str(self.out / "center.toml"),
                               "--out", str(self.out / "center"), "--ledger",
                               *self._client_of_local_router(),
                               "--listen", f"tcp/127.0.0.1:{CENTER_PORT}")
        host, _, part = name.rpartition("-")
        robots = [h.name for h in self.topo.robots]
        if host not in robots:
            raise NetnsError(f"no process {name!r} in this deployment")
        k = robots.index(host)
        rid = robot_id(k)
        if part == "router":
            return self._mrmap("router", "--listen", f"tcp/127.0.0.1:{ROUTER_PORT}",
                               "--connect", f"tcp/{fleet_ip}:{ROUTER_PORT}")
        if part == "driver":
            return self._mrmap("sim-robot", "--robot", rid, *self._sim_args(),
                               "--duration", str(self.opts.duration_s),
                               *self._client_of_local_router())
        if part == "agent":
            pose = ",".join(repr(float(v)) for v in self.specs[k].start_pose)
            return self._mrmap("agent", "--robot", rid, "--source", "zenoh", *self._sim_args(),
                               "--initial-pose", pose, "--matcher", self.opts.matcher.value,
                               "--out", str(self.out / host), "--ledger",
                               *self._client_of_local_router())
        raise NetnsError(f"no process {name!r} in this deployment")

    def host_of(self, name: str) -> Host:
        if name in ("fleet-router", "center"):
            return self.topo.fleet
        return self.topo.host(name.rpartition("-")[0])

    # -- lifecycle --------------------------------------------------------------------------

    def process(self, name: str) -> ManagedProcess:
        try:
            return self.processes[name]
        except KeyError:
            raise NetnsError(f"no process {name!r}; have {sorted(self.processes)}") from None

    def _spawn(self, name: str) -> ManagedProcess:
        proc = self.host_of(name).spawn(self.argv(name), env=self._env, name=name,
                                        log=self.out / "logs" / f"{name}.log", cwd=self.out)
        self.processes[name] = proc
        return proc

    def start(self) -> None:
        """Routers, center, agents; returns once every agent has its map (drivers not yet)."""
        from mrmap.center.admission import SECURE_MAX_REGISTRATION_BYTES
        from mrmap.center.config import CenterConfig, RobotEntry

        self.out.mkdir(parents=True, exist_ok=True)
        roster = tuple(RobotEntry(robot_id(k), tuple(s.start_pose))
                       for k, s in enumerate(self.specs))
        config = CenterConfig(robots=roster, fleet=self.opts.fleet, out_dir=self.out / "center",
                              max_registration_bytes=SECURE_MAX_REGISTRATION_BYTES
                              if self.opts.secure else 0)
        (self.out / "center.toml").write_text(config.to_toml())
        if self.opts.secure and not (self.certs_dir / "ca.key").exists():
            from mrmap.deploy.certs import create_fleet

            # the fleet router's address is its name for the robot routers' verification
            create_fleet(self.certs_dir, [r.robot_id for r in roster],
                         hosts=[self.topo.fleet.address], fleet=self.opts.fleet)
        self._spawn("fleet-router")
        self.wait_router(self.topo.fleet)
        self._spawn("center")
        for host in self.topo.robots:
            self._spawn(f"{host.name}-router")
        for host in self.topo.robots:
            self.wait_router(host)
            self._spawn(f"{host.name}-agent")
        for host in self.topo.robots:
            self._wait_log(self.process(f"{host.name}-agent"), AGENT_READY_TEXT)

    def start_drivers(self) -> None:
        for host in self.topo.robots:
            self._spawn(f"{host.name}-driver")

    def wait_router(self, host: Host) -> None:
        timeout = self.opts.startup_timeout_s
        argv = ["env", f"PYTHONPATH={REPO_ROOT}",
                *probe_argv("wait-port", "127.0.0.1", "--port", ROUTER_PORT, "--timeout", timeout)]
        done = host.run(argv, timeout=timeout + 10)
        if done.returncode != 0:
            name = "fleet-router" if host is self.topo.fleet else f"{host.name}-router"
            proc = self.processes.get(name)
            raise NetnsError(f"{name} did not listen on {ROUTER_PORT} within {timeout} s:\n"
                             f"{proc.log_text()[-1500:] if proc else ''}")

    def _wait_log(self, proc: ManagedProcess, text: str) -> None:
        deadline = time.monotonic() + self.opts.startup_timeout_s
        while text not in proc.log_text(current_run=True):
            if not proc.alive:
                raise NetnsError(f"{proc.name} exited ({proc.returncode}) before it was ready:"
                                 f"\n{proc.log_text()[-1500:]}")
            if time.monotonic() > deadline:
                log.warning("%s: no %r in its log after %.0f s; going on", proc.name, text,
                            self.opts.startup_timeout_s)
                return
            time.sleep(0.1)

    def drivers_running(self) -> bool:
        return any(p.alive for n, p in self.processes.items() if n.endswith("-driver"))

    def stop(self) -> dict[str, int | None]:
        """Agents, then the center (it saves the map), then routers; their exit codes."""
        order = [n for n in self.processes if n.endswith(("-driver", "-agent"))]
        order += ["center"] + [n for n in self.processes if n.endswith("-router")]
        exits = {}
        for name in order:
            if name in self.processes:
                exits[name] = self.processes[name].terminate(timeout=30.0)
        return exits

    # -- actions for steps --------------------------------------------------------------------

    def kill9(self, name: str) -> None:
        self.process(name).kill9()

    def restart(self, name: str) -> None:
        proc = self.process(name)
        if proc.alive:
            proc.terminate()
        proc.start()
        if name.endswith("router"):
            self.wait_router(self.host_of(name))


def run_multihost_demo(
    opts: MultihostOptions,
    out: Path,
    steps: Sequence[Step] = (),
    *,
    faults: Faults | NoFaults | None = None,
    progress: Callable[[str], None] | None = None,
    on_poll: Callable[[FleetDeployment, float], None] | None = None,
) -> DemoResult:
    """Run the deployment in fresh namespaces with timed fault `steps`; tear everything down.

    Writes under `out`: logs/, center/ (the center's map, snapshot and log), robotN/ (each
    agent's outputs) and demo.json. Needs root, ip, tc and nft (see deploy.netns).
    on_poll(deployment, seconds since the drivers started): called while they drive and
    while the center catches up (progress lines).
    """
    say = progress or (lambda text: log.info("%s", text))
    out = Path(out)
    result = DemoResult(out, None, None, None)
    with Topology(robots=opts.robots, log_dir=out / "logs", faults=faults) as topo:
        dep = FleetDeployment(topo, opts, out)
        say(f"starting {len(topo.hosts)} hosts in namespaces {topo.prefix}-*")
        dep.start()
        say("agents have their maps; drivers start")
        dep.start_drivers()
        t0 = time.time()
        pending = sorted(steps, key=lambda s: s.at_s)
        deadline = time.monotonic() + opts.duration_s * 1.5 + opts.startup_timeout_s
        while (dep.drivers_running() or pending) and time.monotonic() < deadline:
            while pending and time.time() - t0 >= pending[0].at_s:
                step = pending.pop(0)
                say(f"t={time.time() - t0:6.1f} s  {step.label}")
                step.apply(dep)
                result.steps_done.append((round(time.time() - t0, 2), step.label))
                if step.heals:
                    result.heal_times.append(time.time())
            if on_poll is not None:
                on_poll(dep, time.time() - t0)
            time.sleep(0.05)
        for host in topo.hosts.values():
            topo.clear_faults(host)
        say(f"t={time.time() - t0:6.1f} s  driving done; waiting for the center to catch up")
        settle = time.monotonic() + opts.settle_timeout_s
        while time.monotonic() < settle and all_applied(out) is False:
            if on_poll is not None:
                on_poll(dep, time.time() - t0)
            time.sleep(0.2)
        if all_applied(out) is None:
            time.sleep(5.0)  # no ledger files to watch: give acks a moment (report says so)
        result.exits = dep.stop()
    result.agents = _agent_summaries(out)
    result.avg_grid_distance_m = _avg_grid_distance(out / "center", dep.world)
    try:
        result.accounting = account_run(out, result.heal_times)
    except MissingLedgerError as exc:
        result.missing = str(exc)
    (out / "demo.json").write_text(json.dumps(result.as_dict(), indent=2) + "\n")
    return result


def _agent_summaries(out: Path) -> dict[str, dict]:
    found = {}
    for path in sorted(out.glob("robot*/agent_*.json")):
        try:
            found[path.stem.removeprefix("agent_")] = json.loads(path.read_text())
        except ValueError:
            continue
    return found


def _avg_grid_distance(center_out: Path, world) -> float | None:
    """The paper's metric of the center's final map (its tile snapshot) against the truth."""
    from mrmap.center.mapfiles import SNAPSHOT_NAME, load_snapshot
    from mrmap.deploy.outputs import evaluate_run
    from mrmap.deploy.serial import truth_on_lattice

    snapshot = center_out / SNAPSHOT_NAME
    if not snapshot.exists():
        return None
    store = load_snapshot(snapshot)
    truth, origin = truth_on_lattice(world, store.geometry.resolution)
    value = evaluate_run(store, truth, origin, {}, None, {}).get("avg_grid_distance_m")
    return None if value is None or not math.isfinite(value) else float(value)
