"""The deployment inventory: which machine runs which router, robots, world and monitor, and how they link.

schema.py     the TOML format: parse and validate it into a frozen Inventory (errors name the field)
topology.py   what it means: identities, which host runs which processes, who dials whom
configs.py    the Zenoh config of each process (built by agent/zenoh/config.py), and writing them out
cli.py        python -m deploy.hosts.inventory check FILE | configs FILE --name HOST --out DIR
"""

from deploy.hosts.inventory.configs import (
    client_config,
    plan_host,
    router_config,
    write_config,
    write_configs,
)
from deploy.hosts.inventory.model import Endpoint, Host, Inventory, InventoryError, Security
from deploy.hosts.inventory.schema import load_inventory, parse_inventory
from deploy.hosts.inventory.topology import Identity, Process, client_endpoints, identities, router_names

__all__ = [
    "Endpoint",
    "Host",
    "Identity",
    "Inventory",
    "InventoryError",
    "Process",
    "Security",
    "client_config",
    "client_endpoints",
    "identities",
    "load_inventory",
    "parse_inventory",
    "plan_host",
    "router_config",
    "router_names",
    "write_config",
    "write_configs",
]
