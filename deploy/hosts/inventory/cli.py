"""python -m deploy.hosts.inventory check FILE | configs FILE --name HOST --out DIR"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from deploy.hosts.inventory.configs import write_configs
from deploy.hosts.inventory.model import Inventory, InventoryError
from deploy.hosts.inventory.schema import load_inventory
from deploy.hosts.inventory.topology import processes


def describe(inv: Inventory) -> str:
    """What `check` prints: the deployment, then one line per host with what it starts."""
    lines = [
        f"swarm {inv.swarm!r}: {len(inv.hosts)} hosts, {len(inv.robots)} robots, security {inv.security.mode}"
    ]
    for h in inv.hosts:
        kinds = [p.name for p in processes(inv, h.name)]
        where = f"router {h.endpoint}" if h.router else f"clients of {', '.join(h.connect)}"
        links = f", links to {', '.join(h.connect)}" if h.router and h.connect else ""
        robots = f", robots {_ranges(h.robots)}" if h.robots else ""
        lines.append(
            f"  {h.name} ({h.address}): {where}{links}{robots}; starts {', '.join(kinds) or 'nothing'}"
        )
    return "\n".join(lines)


def _ranges(ids: tuple[int, ...]) -> str:
    parts: list[str] = []
    start = prev = None
    for i in ids:
        if prev is not None and i == prev + 1:
            prev = i
            continue
        if start is not None:
            parts.append(f"{start}-{prev}" if start != prev else f"{start}")
        start = prev = i
    if start is not None:
        parts.append(f"{start}-{prev}" if start != prev else f"{start}")
    return ",".join(parts)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m deploy.hosts.inventory",
        description="Check an inventory, or write a host's Zenoh configs.",
    )
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("check", help="validate FILE and print what each host runs")
    c.add_argument("file", type=Path)
    w = sub.add_parser(
        "configs",
        help="write DIR/<process>.json5 (a router's DIR/<name>.yaml) for every process of host NAME",
    )
    w.add_argument("file", type=Path)
    w.add_argument("--name", required=True, help="host name in the inventory")
    w.add_argument("--out", type=Path, required=True, metavar="DIR")
    args = ap.parse_args(argv)
    try:
        inv = load_inventory(args.file)
        if args.cmd == "check":
            print(describe(inv))
        else:
            for proc, path in write_configs(inv, args.name, args.out).items():
                print(f"{proc:12s} {path}")
    except InventoryError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0
