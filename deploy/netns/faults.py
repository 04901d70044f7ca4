"""Network faults on one host's link: partition, random loss, a rate cap.

All faults act on the host's veth (`eth0` inside the host namespace, and for the rate cap also
its peer in the switch namespace), never on loopback: a partitioned robot host loses the
fleet but its driver, agent and robot router still talk to each other.

- partition: nftables drop of everything on eth0 in both directions (a black hole, as when a
  robot drives out of wireless range: TCP sees no RST and stalls), or `PartitionMode.LINK_DOWN`
  (the switch-side veth down: the host sees no carrier).
- loss: nftables `numgen random mod 10000 < P*100 drop`, on input and on output, so each
  direction independently loses P %.
- rate cap: `tc qdisc replace ... root tbf` on both ends of the veth, so both directions are
  capped (egress from the host, and egress of the switch port towards it).

This machine's kernel has no netem, so there is no delay/jitter fault. Elsewhere, delay would
be added the same way as the rate cap, on both veth ends:
`tc qdisc add dev eth0 root netem delay 50ms 10ms` (delay with jitter; `loss 30%` works
there too), and to combine it with a cap, netem as root and tbf as its child:
`tc qdisc add dev eth0 root handle 1: netem delay 50ms` then
`tc qdisc add dev eth0 parent 1: handle 2: tbf rate 256kbit burst 3000 latency 100ms`.
"""

from __future__ import annotations

import enum
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING

from mrmap.deploy.netns.errors import NetnsError
from mrmap.deploy.netns.shell import in_netns, run

if TYPE_CHECKING:
    from mrmap.deploy.netns.topology import Host

NFT_TABLE = "mrmap_faults"
TBF_LATENCY_MS = 100  # queue bound of the tbf: packets waiting longer than this are dropped
MTU_BYTES = 1500


class PartitionMode(enum.Enum):
    DROP = "drop"  # nftables black hole on the host's eth0
    LINK_DOWN = "link_down"  # the switch-side veth set down


@dataclass
class LinkState:
    """The faults currently applied to one host's link."""

    partition: PartitionMode | None = None
    loss_percent: float = 0.0
    rate_kbit: int | None = None


class Faults:
    """Applies faults to hosts of a Topology; thread-safe (timed partitions heal on a timer)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._state: dict[str, LinkState] = {}
        self._timers: dict[str, threading.Timer] = {}

    def state(self, host: Host) -> LinkState:
        with self._lock:
            s = self._state.get(host.name, LinkState())
            return LinkState(s.partition, s.loss_percent, s.rate_kbit)

    def partition(
        self, host: Host, seconds: float | None = None, mode: PartitionMode = PartitionMode.DROP
    ) -> None:
        """Cut `host` off the switch; heal by itself after `seconds` (None: until `heal`).

        Returns at once; a timed partition heals on a background timer.
        """
        with self._lock:
            self._cancel_timer(host.name)
            state = self._state.setdefault(host.name, LinkState())
            if state.partition is not None and state.partition is not mode:
                self._unpartition(host, state)
            state.partition = mode
            if mode is PartitionMode.DROP:
                self._apply_nft(host, state)
            else:
                run(["ip", "-n", host.switch_namespace, "link", "set", host.switch_iface, "down"])
            if seconds is not None:
                timer = threading.Timer(seconds, self._timed_heal, args=(host,))
                timer.daemon = True
                self._timers[host.name] = timer
                timer.start()

    def heal(self, host: Host) -> None:
        """End a partition of `host` (loss and rate cap stay)."""
        with self._lock:
            self._cancel_timer(host.name)
            state = self._state.setdefault(host.name, LinkState())
            self._unpartition(host, state)

    def loss(self, host: Host, percent: float) -> None:
        """Drop `percent` % (0..100, 0.01 steps) of packets at random, in each direction."""
        if not 0.0 <= percent <= 100.0:
            raise NetnsError(f"loss on {host.name}: percent must be in 0..100, got {percent}")
        with self._lock:
            state = self._state.setdefault(host.name, LinkState())
            state.loss_percent = float(percent)
            self._apply_nft(host, state)

    def rate_cap(self, host: Host, kbit: int) -> None:
        """Cap the link at `kbit` kbit/s in both directions (tc tbf on both veth ends)."""
        if kbit <= 0:
            raise NetnsError(f"rate_cap on {host.name}: kbit must be > 0, got {kbit}")
        # burst: ~20 ms worth of traffic but at least two full frames, or tbf stalls
        burst_bytes = max(2 * MTU_BYTES, kbit * 1000 // 8 // 50)
        tbf = ["root", "tbf", "rate", f"{kbit}kbit", "burst", str(burst_bytes),
               "latency", f"{TBF_LATENCY_MS}ms"]
        with self._lock:
            state = self._state.setdefault(host.name, LinkState())
            for ns, iface in host.link_ends():
                run(["ip", "netns", "exec", ns, "tc", "qdisc", "replace", "dev", iface, *tbf])
            state.rate_kbit = int(kbit)

    def clear_faults(self, host: Host) -> None:
        """Remove every fault from `host`'s link."""
        with self._lock:
            self._cancel_timer(host.name)
            state = self._state.setdefault(host.name, LinkState())
            self._unpartition(host, state)
            state.loss_percent = 0.0
            self._apply_nft(host, state)
            if state.rate_kbit is not None:
                for ns, iface in host.link_ends():
                    run(in_netns(ns, ["tc", "qdisc", "del", "dev", iface, "root"]), check=False)
                state.rate_kbit = None

    def close(self) -> None:
        """Cancel pending timed heals (the topology is going away)."""
        with self._lock:
            for name in list(self._timers):
                self._cancel_timer(name)

    # -- private (callers hold the lock) ---------------------------------------------------

    def _timed_heal(self, host: Host) -> None:
        try:
            with self._lock:
                self._timers.pop(host.name, None)
                self._unpartition(host, self._state.setdefault(host.name, LinkState()))
        except NetnsError:
            pass  # the topology was torn down before the timer fired

    def _cancel_timer(self, name: str) -> None:
        timer = self._timers.pop(name, None)
        if timer is not None:
            timer.cancel()

    def _unpartition(self, host: Host, state: LinkState) -> None:
        mode, state.partition = state.partition, None
        if mode is PartitionMode.DROP:
            self._apply_nft(host, state)
        elif mode is PartitionMode.LINK_DOWN:
            run(["ip", "-n", host.switch_namespace, "link", "set", host.switch_iface, "up"])

    def _apply_nft(self, host: Host, state: LinkState) -> None:
        """Replace the host's fault table atomically with one rendering `state`."""
        run(in_netns(host.namespace, ["nft", "-f", "-"]), stdin=nft_script(host.iface, state))


def nft_script(iface: str, state: LinkState) -> str:
    """The nft script that (re)creates the fault table for `state` (empty when no fault)."""
    lines = [f"table inet {NFT_TABLE}", f"delete table inet {NFT_TABLE}"]
    drops: list[str] = []
    if state.partition is PartitionMode.DROP:
        drops.append("drop")
    if state.loss_percent >= 100:
        drops.append("drop")  # numgen's range is 0..9999: "< 10000" is not expressible
    elif state.loss_percent > 0:
        drops.append(f"numgen random mod 10000 < {round(state.loss_percent * 100)} drop")
    if drops:
        lines.append(f"table inet {NFT_TABLE} {{")
        for chain, hook, match in (("input", "input", "iifname"), ("output", "output", "oifname")):
            lines.append(f"  chain {chain} {{")
            lines.append(f"    type filter hook {hook} priority -10; policy accept;")
            lines.extend(f'    {match} "{iface}" {rule}' for rule in drops)
            lines.append("  }")
        lines.append("}")
    return "\n".join(lines) + "\n"


class NoFaults:
    """Stand-in with Faults' methods that does nothing: the fault-free baseline run."""

    def state(self, host: Host) -> LinkState:
        return LinkState()

    def partition(self, host: Host, seconds: float | None = None,
                  mode: PartitionMode = PartitionMode.DROP) -> None:
        pass

    def heal(self, host: Host) -> None:
        pass

    def loss(self, host: Host, percent: float) -> None:
        pass

    def rate_cap(self, host: Host, kbit: int) -> None:
        pass

    def clear_faults(self, host: Host) -> None:
        pass

    def close(self) -> None:
        pass
