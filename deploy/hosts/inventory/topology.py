"""What an inventory means: who holds a certificate, which host runs what, and who dials whom.

Topology: a host with `router = true` (the default) runs one Zenoh router listening on `listen` and
linking to the routers of the hosts in `connect`; its agents, world and monitor are clients of that
router. A host with `router = false` (a robot's own computer, "this machine is robot 17") runs only
clients, which use the routers of the hosts in `connect` as a fail-over list. Others reach a router at
its first listen endpoint, a wildcard address (0.0.0.0, [::]) replaced by the host's address.

Identity: every agent process, the world and the monitor is a client with a certificate of its own
(its common name is what the routers' access control knows it by, see deploy/hosts/security.py):
robot-<id> for a process that is one robot, agents-<host>-<k> for a host's k-th process when
agents_per_process > 1, "world", "monitor"; routers are router-<host>.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from deploy.hosts.inventory.model import Host, Inventory, is_ip


@dataclass(frozen=True)
class Identity:
    """One certificate holder; `cn` is its certificate's common name and the access-control subject."""

    cn: str
    role: str  # "router", "agents", "world" or "monitor"
    host: str
    robots: tuple[int, ...] = ()


@dataclass(frozen=True)
class Process:
    """One thing `swarmpath host` starts on a host, in plan order."""

    kind: str  # "router", "world", "agents" or "monitor"
    name: str  # unique on the host: "router", "world", "agents-0", ..., "monitor"; also its log/cfg name
    identity: Identity
    robots: tuple[int, ...] = ()
    config: dict[str, Any] = field(default_factory=dict, compare=False)  # its session's Zenoh config


def router_identity(host: Host) -> Identity:
    return Identity(f"router-{host.name}", "router", host.name)


def agent_identity(host: Host, k: int, robots: tuple[int, ...]) -> Identity:
    """The k-th agent process of a host: robot-<id> when it is one robot."""
    cn = f"robot-{robots[0]}" if len(robots) == 1 else f"agents-{host.name}-{k}"
    return Identity(cn, "agents", host.name, robots)


def identities(inv: Inventory) -> list[Identity]:
    """Every certificate holder of the deployment, routers first."""
    out = [router_identity(h) for h in inv.hosts if h.router]
    for h in inv.hosts:
        out += [agent_identity(h, k, g) for k, g in enumerate(h.agent_groups())]
    if inv.world_host:
        out.append(Identity("world", "world", inv.world_host))
    if inv.monitor_host:
        out.append(Identity("monitor", "monitor", inv.monitor_host))
    return out


def processes(inv: Inventory, name: str) -> list[Process]:
    """What host `name` starts, in order: router, world, agent processes, monitor (configs not yet set).

    Each later process depends only on the router before it (the world must also be ready before the
    agents ask it for sensing); `swarmpath host` waits for each child's "ready" before the next kind.
    """
    host = inv.host(name)
    procs: list[Process] = []
    if host.router:
        procs.append(Process("router", "router", router_identity(host)))
    if inv.world_host == name:
        procs.append(Process("world", "world", Identity("world", "world", name)))
    for k, group in enumerate(host.agent_groups()):
        procs.append(Process("agents", f"agents-{k}", agent_identity(host, k, group), group))
    if inv.monitor_host == name:
        procs.append(Process("monitor", "monitor", Identity("monitor", "monitor", name)))
    return procs


def router_names(inv: Inventory, host: Host) -> tuple[list[str], list[str]]:
    """DNS names and IP addresses a host's router certificate must carry (what clients may dial)."""
    dns, ips = [host.name, "localhost"], ["127.0.0.1"]
    for a in [host.address] + [ep.host for ep in host.listen if not ep.wildcard]:
        bucket = ips if is_ip(a) else dns
        if a not in bucket:
            bucket.append(a)
    return dns, ips


def router_links(inv: Inventory, host: Host) -> list[str]:
    """The endpoints a host's router dials: the routers of its `connect` hosts."""
    return [str(inv.host(c).endpoint) for c in host.connect]


def client_endpoints(inv: Inventory, host: Host) -> list[str]:
    """Where a host's clients connect: its own router, or (router = false) the `connect` routers."""
    if host.router:
        return [str(host.endpoint)]
    return router_links(inv, host)


def router_clients(inv: Inventory, name: str) -> int:
    """How many agent processes are clients of host `name`'s router: its own and its robots' computers'."""
    return sum(
        len(h.agent_groups()) for h in inv.hosts if h.name == name or (name in h.connect and not h.router)
    )
