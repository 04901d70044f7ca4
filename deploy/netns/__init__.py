"""Each host of a multi-host mrmap deployment as a Linux network namespace.

`Topology` builds a fleet host and K robot hosts joined by veth pairs to a bridge that lives in
its own "switch" namespace, so the root namespace gets no address and no link. `Host.spawn`
starts processes inside a host; `deploy.netns.faults` injects network faults on a host's link.
Needs root, iproute2 (`ip`, `tc`) and nftables (`nft`).
"""

from mrmap.deploy.netns.errors import NetnsError
from mrmap.deploy.netns.faults import Faults, NoFaults, PartitionMode
from mrmap.deploy.netns.process import ManagedProcess
from mrmap.deploy.netns.topology import Host, Topology, cleanup_stale, missing_tools

__all__ = [
    "Faults",
    "Host",
    "ManagedProcess",
    "NetnsError",
    "NoFaults",
    "PartitionMode",
    "Topology",
    "cleanup_stale",
    "missing_tools",
]
