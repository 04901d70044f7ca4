"""Hosts as network namespaces: a fleet host and K robot hosts on one bridged /24.

    switch namespace:  br0 ── v0 ─┐  v1 ─┐  v2 ─┐ ...
                                  │      │      │        (veth pairs)
    host namespaces:         fleet:eth0  robot0:eth0  robot1:eth0 ...

The bridge lives in its own "switch" namespace and every veth is created there with its peer
created directly inside the host namespace, so the root namespace never gets an address, a
route or a link. Namespace names are `mrm<pid>-<tag>-<host>`; `cleanup_stale` removes those
of runs whose pid is gone.
"""

from __future__ import annotations

import ipaddress
import os
import re
import secrets
import shutil
import signal
import subprocess
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from mrmap.deploy.netns.errors import NetnsError
from mrmap.deploy.netns.faults import Faults, LinkState, NoFaults, PartitionMode
from mrmap.deploy.netns.process import ManagedProcess
from mrmap.deploy.netns.shell import in_netns, run

NAME_PREFIX = "mrm"
_STALE_NAME = re.compile(rf"^{NAME_PREFIX}(\d+)-[0-9a-f]+-")
HOST_IFACE = "eth0"
BRIDGE = "br0"
DEFAULT_SUBNET = "10.77.0.0/24"
FLEET_HOST = "fleet"
TERMINATE_TIMEOUT_S = 5.0


def missing_tools() -> list[str]:
    """Why netns deployments cannot run here (empty when they can): root, ip, tc, nft."""
    missing = []
    if os.geteuid() != 0:
        missing.append("root (network namespaces need CAP_SYS_ADMIN)")
    missing += [f"`{tool}` on PATH" for tool in ("ip", "tc", "nft") if shutil.which(tool) is None]
    return missing


@dataclass
class Host:
    """One host: a namespace with loopback and one veth (`iface`) onto the switch."""

    name: str
    namespace: str
    address: str
    switch_namespace: str
    switch_iface: str
    log_dir: Path
    iface: str = HOST_IFACE
    processes: list[ManagedProcess] = field(default_factory=list)

    def spawn(
        self,
        argv: Sequence[str],
        *,
        env: Mapping[str, str] | None = None,
        log: Path | None = None,
        name: str | None = None,
        cwd: Path | None = None,
    ) -> ManagedProcess:
        """Start `argv` in this host (own process group); stdout+stderr append to `log`.

        `env` is added to the current environment. `log` defaults to
        `<log_dir>/<host>.<name>.log` (`.2`, `.3`... for later processes of the same
        name). The topology stops the process at teardown.
        """
        name = name or Path(argv[0]).name
        if log is None:
            taken = sum(p.name == name for p in self.processes)
            log = self.log_dir / f"{self.name}.{name}{f'.{taken + 1}' if taken else ''}.log"
        proc = ManagedProcess(self.namespace, argv, log_path=log, env=env, cwd=cwd, name=name)
        self.processes.append(proc)
        return proc.start()

    def run(self, argv: Sequence[str], timeout: float = 10.0) -> subprocess.CompletedProcess:
        """Run a short command in this host and wait for it (text output captured)."""
        return subprocess.run(
            in_netns(self.namespace, list(argv)), capture_output=True, text=True, timeout=timeout
        )

    def link_ends(self) -> list[tuple[str, str]]:
        """(namespace, interface) of both ends of this host's veth."""
        return [(self.namespace, self.iface), (self.switch_namespace, self.switch_iface)]


class Topology:
    """A fleet host plus robot hosts, as namespaces on one bridge; a context manager.

    `with Topology(robots=3) as topo:` creates `topo.fleet` and `topo.robots` (named
    robot0..robot2, or the names given), each with loopback up and one address of `subnet`
    (fleet .1, robots .2, .3, ...). Leaving the block — normally or by an exception — stops
    every process spawned in it and deletes every namespace (which deletes the veths and the
    bridge). Faults: `partition`, `heal`, `loss`, `rate_cap`, `clear_faults` (see
    deploy.netns.faults; pass `faults=NoFaults()` for a fault-free baseline).
    """

    def __init__(
        self,
        robots: int | Sequence[str] = 3,
        *,
        subnet: str = DEFAULT_SUBNET,
        log_dir: Path | None = None,
        faults: Faults | NoFaults | None = None,
    ) -> None:
        robot_names = [f"robot{i}" for i in range(robots)] if isinstance(robots, int) else list(
            robots
        )
        names = [FLEET_HOST, *robot_names]
        if len(set(names)) != len(names) or not all(re.fullmatch(r"[a-z0-9_]+", n) for n in names):
            raise NetnsError(f"host names must be unique [a-z0-9_]+ (fleet is implicit): {names}")
        net = ipaddress.IPv4Network(subnet)
        if not net.is_private or net.num_addresses < len(names) + 2:
            raise NetnsError(f"subnet {subnet}: must be a private range with room for {names}")
        self.subnet = net
        self.prefix = f"{NAME_PREFIX}{os.getpid()}-{secrets.token_hex(2)}"
        self.switch_namespace = f"{self.prefix}-switch"
        self.log_dir = Path(log_dir) if log_dir else Path(tempfile.mkdtemp(prefix="mrmap-netns-"))
        self.faults = faults if faults is not None else Faults()
        hosts = list(net.hosts())
        self.hosts: dict[str, Host] = {
            name: Host(
                name=name,
                namespace=f"{self.prefix}-{name}",
                address=str(hosts[i]),
                switch_namespace=self.switch_namespace,
                switch_iface=f"v{i}",
                log_dir=self.log_dir,
            )
            for i, name in enumerate(names)
        }
        self._created: list[str] = []

    # -- hosts ------------------------------------------------------------------------------

    @property
    def fleet(self) -> Host:
        return self.hosts[FLEET_HOST]

    @property
    def robots(self) -> list[Host]:
        return [h for n, h in self.hosts.items() if n != FLEET_HOST]

    def host(self, host: Host | str) -> Host:
        if isinstance(host, Host):
            return host
        try:
            return self.hosts[host]
        except KeyError:
            raise NetnsError(f"no host {host!r}; hosts are {sorted(self.hosts)}") from None

    @property
    def namespaces(self) -> list[str]:
        """Every namespace this topology has created (and not yet deleted)."""
        return list(self._created)

    # -- lifecycle --------------------------------------------------------------------------

    def __enter__(self) -> Topology:
        cleanup_stale()
        try:
            self._build()
        except BaseException:
            self.teardown()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.teardown()

    def _build(self) -> None:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        sw = self.switch_namespace
        self._add_namespace(sw)
        run(["ip", "-n", sw, "link", "add", BRIDGE, "type", "bridge"])
        run(["ip", "-n", sw, "link", "set", BRIDGE, "up"])
        for host in self.hosts.values():
            self._add_namespace(host.namespace)
            run(["ip", "-n", sw, "link", "add", host.switch_iface, "type", "veth",
                 "peer", "name", host.iface, "netns", host.namespace])
            run(["ip", "-n", sw, "link", "set", host.switch_iface, "master", BRIDGE, "up"])
            run(["ip", "-n", host.namespace, "addr", "add",
                 f"{host.address}/{self.subnet.prefixlen}", "dev", host.iface])
            run(["ip", "-n", host.namespace, "link", "set", host.iface, "up"])

    def _add_namespace(self, name: str) -> None:
        run(["ip", "netns", "add", name])
        self._created.append(name)
        run(["ip", "-n", name, "link", "set", "lo", "up"])

    def teardown(self) -> None:
        """Stop every spawned process, then delete every namespace. Safe to call twice."""
        self.faults.close()
        procs = [p for h in self.hosts.values() for p in h.processes]
        stop_processes(procs, TERMINATE_TIMEOUT_S)
        errors = []
        for ns in reversed(self._created):
            try:
                delete_namespace(ns)
            except NetnsError as exc:
                errors.append(str(exc))
        self._created.clear()
        if errors:
            raise NetnsError("teardown left namespaces behind: " + "; ".join(errors))

    # -- faults (delegated, see deploy.netns.faults) -----------------------------------------

    def partition(self, host: Host | str, seconds: float | None = None,
                  mode: PartitionMode = PartitionMode.DROP) -> None:
        self.faults.partition(self.host(host), seconds, mode)

    def heal(self, host: Host | str) -> None:
        self.faults.heal(self.host(host))

    def loss(self, host: Host | str, percent: float) -> None:
        self.faults.loss(self.host(host), percent)

    def rate_cap(self, host: Host | str, kbit: int) -> None:
        self.faults.rate_cap(self.host(host), kbit)

    def clear_faults(self, host: Host | str) -> None:
        self.faults.clear_faults(self.host(host))

    def link_state(self, host: Host | str) -> LinkState:
        return self.faults.state(self.host(host))


def stop_processes(procs: Sequence[ManagedProcess], timeout: float) -> None:
    """SIGTERM all at once, wait up to `timeout` s in total, SIGKILL whatever is left."""
    for p in procs:
        p._signal(signal.SIGTERM)
    deadline = time.monotonic() + timeout
    for p in procs:
        try:
            p.wait(max(0.0, deadline - time.monotonic()))
        except NetnsError:
            try:
                p.kill9()
            except NetnsError:
                pass  # unkillable for now (D state): deleting its namespace still goes on


def list_namespaces() -> list[str]:
    out = run(["ip", "netns", "list"])
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def delete_namespace(name: str) -> None:
    """SIGKILL any process still inside `name` (only ours live there), then delete it."""
    if name not in list_namespaces():
        return
    for pid in run(["ip", "netns", "pids", name], check=False).split():
        try:
            os.kill(int(pid), signal.SIGKILL)
        except (ProcessLookupError, ValueError):
            pass
    run(["ip", "netns", "delete", name])


def cleanup_stale() -> list[str]:
    """Delete `mrm<pid>-...` namespaces whose creating process is dead; returns their names."""
    removed = []
    for ns in list_namespaces():
        m = _STALE_NAME.match(ns)
        if m is None or _pid_alive(int(m.group(1))):
            continue
        delete_namespace(ns)
        removed.append(ns)
    return removed


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
