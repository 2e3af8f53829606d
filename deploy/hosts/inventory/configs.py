"""The Zenoh config of every process of a host, asked of agent/zenoh/config.py with what the inventory says.

Configs are JSON-able dicts (zenoh.Config.from_json5(json.dumps(cfg)), or a --cfg file): a router
listens on its endpoints, keeps dialling the routers of its `connect` hosts, and (mode "tls") carries
the TLS identity and the deployment's access control; a client dials its router(s) with its identity.
Multicast scouting and gossip are off: every link is in the inventory.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

from agent.protocol.keys import Keys
from agent.zenoh.config import Tuning, config_dict
from deploy.hosts import security
from deploy.hosts.inventory.model import Inventory, InventoryError
from deploy.hosts.inventory.topology import (
    Identity,
    Process,
    client_endpoints,
    identities,
    processes,
    router_clients,
    router_links,
)

ZENOH_MAX_SESSIONS = 1000  # Zenoh's default transport/unicast/max_sessions
SESSION_MARGIN = 100


def _router_tuning(inv: Inventory, name: str) -> Tuning:
    """The inventory's tuning, with room for every session should Zenoh's default be too small."""
    t = inv.zenoh
    # its agent processes, the world and the monitor, and at most one link per other router
    sessions = router_clients(inv, name) + 2 + len(inv.hosts)
    if t.max_sessions is None and sessions > ZENOH_MAX_SESSIONS - SESSION_MARGIN:
        return replace(t, max_sessions=sessions + SESSION_MARGIN)
    return t


def router_config(inv: Inventory, name: str) -> dict[str, Any]:
    """The Zenoh config of a host's router: listen, links to the `connect` routers, TLS and access control."""
    host = inv.host(name)
    if not host.router:
        raise InventoryError("--name", f"host {name!r} has router = false")
    tls = acl = None
    if inv.security.tls:
        assert inv.security.cert_dir is not None
        tls = security.router_tls(
            inv.security.cert_dir, f"router-{name}", verify_names=inv.security.verify_names
        )
        acl = security.access_control(identities(inv), Keys(inv.swarm))
    agents = [i.robots for i in identities(inv) if i.role == "agents"]
    return config_dict(
        "router",
        listen=[str(ep) for ep in host.listen],
        connect=router_links(inv, host),
        persistent_links=True,
        gossip=False,
        tuning=_router_tuning(inv, name),
        tls=tls,
        access_control=acl,
        downsampling=security.key_rate_limits(agents, Keys(inv.swarm)),
    )


def client_config(inv: Inventory, name: str, identity: Identity | str) -> dict[str, Any]:
    """The Zenoh config of one client session on host `name` (an agent process, the world, the monitor)."""
    host = inv.host(name)
    cn = identity.cn if isinstance(identity, Identity) else identity
    tls = None
    if inv.security.tls:
        assert inv.security.cert_dir is not None
        tls = security.client_tls(inv.security.cert_dir, cn, verify_names=inv.security.verify_names)
    # accept_pending and max_sessions are a router's: a client's config leaves them out
    tuning = replace(inv.zenoh, accept_pending=None, max_sessions=None)
    return config_dict("client", connect=client_endpoints(inv, host), gossip=False, tuning=tuning, tls=tls)


def plan_host(inv: Inventory, name: str) -> list[Process]:
    """What `swarmpath host --name NAME` starts (topology.processes), each with its Zenoh config."""
    return [
        replace(
            p, config=router_config(inv, name) if p.kind == "router" else client_config(inv, name, p.identity)
        )
        for p in processes(inv, name)
    ]


def write_config(p: Process, out_dir: Path) -> Path:
    """Write out_dir/<process name>.json5, the process's Zenoh config (JSON is JSON5); a router's is
    out_dir/<name>.yaml, one line of JSON (JSON is YAML too): its access control names every robot's
    keys, and Zenoh reads a .json5 file with its JSON5 parser, several times slower on that than its
    YAML parser on the same text (deploy/launch/credentials.py ROUTER_CFG, docs/performance.md)."""
    if p.kind == "router":
        path = Path(out_dir) / f"{p.name}.yaml"
        path.write_text(json.dumps(p.config) + "\n", encoding="utf-8")
        return path
    path = Path(out_dir) / f"{p.name}.json5"
    path.write_text(json.dumps(p.config, indent=2) + "\n", encoding="utf-8")
    return path


def write_configs(inv: Inventory, name: str, out_dir: Path) -> dict[str, Path]:
    """Write the config of every process of a host; returns process name -> path."""
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    return {p.name: write_config(p, out_dir) for p in plan_host(inv, name)}
