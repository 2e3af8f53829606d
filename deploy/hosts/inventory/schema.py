"""The inventory's format: parse and validate the TOML file of a deployment into a frozen Inventory.

One TOML file describes a whole deployment (deploy/inventory.example.toml is a commented example):

    swarm = "lab"                      # key prefix swarmpath/<swarm>/...
    robot_count = 100                  # optional: then every id 0..99 must be on exactly one host
    [security]  mode = "tls" | "tcp", cert_dir = "certs"
    [zenoh]     lease_ms, keep_alive, accept_pending, max_sessions, retry_max_ms   (all optional)
    [world]     host = "a", scenario = "fig6_complex"
    [monitor]   host = "a"
    [[hosts]]   name, address, router = true, listen = [...], connect = [...],
                robots = "0-49" | ["0-9", 12] | robot = 17, agents_per_process = 1

parse_inventory() turns the TOML value into an Inventory or raises InventoryError naming the field
(e.g. "inventory.toml: hosts[1].connect[0]: no host named 'x' (hosts: a, b)"), like sim_world.scenario
does for scenarios. What each host runs is derived in topology.py, the Zenoh configs in configs.py.
"""

from __future__ import annotations

import ipaddress
import re
import tomllib
from dataclasses import replace
from pathlib import Path
from typing import Any

from agent.flags import MAX_ROBOTS
from agent.protocol.keys import swarm_name
from agent.zenoh.config import Tuning
from deploy.hosts.inventory.model import (
    DEFAULT_PORT,
    DNS_RE,
    MAX_ENDPOINTS,
    MAX_FILE_BYTES,
    MAX_HOSTS,
    MAX_MS,
    MAX_NESTING,
    PROTOCOLS,
    Endpoint,
    Host,
    Inventory,
    InventoryError,
    Security,
    is_ip,
)
from sim_world import fields
from sim_world.fields import Checks

_NAME_RE = re.compile(r"^[a-z0-9]([a-z0-9-]{0,61}[a-z0-9])?$")  # a DNS label: also a CN part and a file name


# ---------------------------------------------------------------------------------------------------------
# The model.


# ---------------------------------------------------------------------------------------------------------
# Primitive checks: the same as the scenario format's (sim_world/fields.py), with TOML's words.


_CHECKS = Checks(InventoryError, "a table")
_table = _CHECKS.mapping_with
_str = _CHECKS.string
_bool = _CHECKS.boolean
_int = _CHECKS.integer
_list = _CHECKS.list_of


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _name(value: Any, path: str) -> str:
    name = _str(value, path)
    if not _NAME_RE.match(name):
        raise InventoryError(
            path, f"expected a lower-case DNS label (a-z, 0-9, '-', at most 63 characters), got {name!r}"
        )
    return name


def _address(value: Any, path: str) -> str:
    addr = _str(value, path)
    if is_ip(addr):
        if ipaddress.ip_address(addr).is_unspecified:
            raise InventoryError(path, f"expected the address others reach this host at, not {addr!r}")
        return str(ipaddress.ip_address(addr))
    if not DNS_RE.match(addr):
        raise InventoryError(path, f"expected an IP address or a DNS name, got {addr!r}")
    return addr


def _robot_ids(value: Any, path: str) -> list[int]:
    """ "0-49", 17, or a list of those; ranges are inclusive."""
    items = _list(value, path, "robot ids", MAX_ROBOTS) if isinstance(value, list) else [value]
    ids: list[int] = []
    for k, item in enumerate(items):
        where = f"{path}[{k}]" if isinstance(value, list) else path
        if isinstance(item, int) and not isinstance(item, bool):
            ids.append(_int(item, where, 0, MAX_ROBOTS - 1))
        elif isinstance(item, str) and re.fullmatch(r"\s*\d+\s*(-\s*\d+\s*)?", item):
            lo_s, _, hi_s = item.partition("-")
            lo, hi = int(lo_s), int(hi_s) if hi_s else int(lo_s)
            if lo > hi:
                raise InventoryError(where, f"expected a range 'first-last' with first <= last, got {item!r}")
            if hi >= MAX_ROBOTS:  # before the range is made: "0-999999999" must not fill the memory
                raise InventoryError(where, f"expected robot ids < {MAX_ROBOTS}, got {item!r}")
            ids.extend(range(lo, hi + 1))
        else:
            raise InventoryError(
                where,
                f'expected a robot id, a range like "0-49", or a list of those, got {fields.describe(item)}',
            )
    dup = _duplicates(ids)
    if dup:
        raise InventoryError(path, f"robot ids listed twice: {_short(dup)}")
    return sorted(ids)


def _duplicates(ids: list[int]) -> list[int]:
    seen: set[int] = set()
    dup: set[int] = set()
    for i in ids:
        (dup if i in seen else seen).add(i)
    return sorted(dup)


def _short(ids: list[int], n: int = 8) -> str:
    return ", ".join(map(str, ids[:n])) + (", ..." if len(ids) > n else "")


# ---------------------------------------------------------------------------------------------------------
# Sections.

_TOP_FIELDS = {"swarm", "robot_count", "security", "zenoh", "world", "monitor", "hosts"}
_HOST_FIELDS = {"name", "address", "router", "listen", "connect", "robots", "robot", "agents_per_process"}
_ZENOH_FIELDS = {"lease_ms", "keep_alive", "accept_pending", "max_sessions", "retry_max_ms"}


def _security(value: Any, path: str, base: Path) -> tuple[Security, bool]:
    _table(value, path, {"mode", "cert_dir", "verify_names", "tcp_beyond_loopback"}, {"mode"})
    mode = value["mode"]
    if mode not in PROTOCOLS:
        raise InventoryError(f"{path}.mode", f'expected "tls" or "tcp", got {fields.describe(mode)}')
    cert_dir = None
    if mode == "tls":
        if "cert_dir" not in value:
            raise InventoryError(f"{path}.cert_dir", 'missing required field (mode "tls" needs certificates)')
        cert_dir = (base / _str(value["cert_dir"], f"{path}.cert_dir")).resolve()
    elif "cert_dir" in value:
        _str(value["cert_dir"], f"{path}.cert_dir")  # harmless, but still well-formed
    verify = _bool(value.get("verify_names", True), f"{path}.verify_names")
    beyond = _bool(value.get("tcp_beyond_loopback", False), f"{path}.tcp_beyond_loopback")
    return Security(mode=mode, cert_dir=cert_dir, verify_names=verify), beyond


def _zenoh(value: Any, path: str) -> Tuning:
    _table(value, path, _ZENOH_FIELDS, set())
    lows = {"lease_ms": 100, "keep_alive": 1, "accept_pending": 1, "max_sessions": 1, "retry_max_ms": 10}
    highs = {"lease_ms": MAX_MS, "keep_alive": 100, "accept_pending": 10 * MAX_ROBOTS,
             "max_sessions": 10 * MAX_ROBOTS, "retry_max_ms": MAX_MS}  # fmt: skip
    return Tuning(**{k: _int(v, f"{path}.{k}", lows[k], highs.get(k)) for k, v in value.items()})


def _host(value: Any, path: str, mode: str) -> Host:
    _table(value, path, _HOST_FIELDS, {"name", "address"})
    name = _name(value["name"], f"{path}.name")
    address = _address(value["address"], f"{path}.address")
    router = _bool(value.get("router", True), f"{path}.router")
    if router:
        raw = _list(
            value.get("listen", [f"{mode}/{_bracket(address)}:{DEFAULT_PORT}"]),
            f"{path}.listen",
            "endpoints",
            MAX_ENDPOINTS,
        )
        if not raw:
            raise InventoryError(f"{path}.listen", "expected at least one endpoint for a host with a router")
        listen = []
        for k, item in enumerate(raw):
            where = f"{path}.listen[{k}]"
            try:
                ep = Endpoint.parse(_str(item, where))
            except ValueError as e:
                raise InventoryError(where, str(e)) from None
            if ep.proto != mode:
                raise InventoryError(
                    where, f"security.mode is {mode!r}, so expected a {mode}/ endpoint, got {item!r}"
                )
            listen.append(ep)
    else:
        if "listen" in value:
            raise InventoryError(f"{path}.listen", "a host with router = false listens on nothing; remove it")
        listen = []
    connect = tuple(
        _name(c, f"{path}.connect[{k}]")
        for k, c in enumerate(_list(value.get("connect", []), f"{path}.connect", "host names", MAX_ENDPOINTS))
    )
    if len(set(connect)) != len(connect):
        raise InventoryError(f"{path}.connect", f"a host is listed twice in {list(connect)}")
    if not router and not connect:
        raise InventoryError(
            f"{path}.connect", "a host with router = false needs the routers it uses (host names)"
        )
    if "robot" in value and "robots" in value:
        raise InventoryError(
            f"{path}.robot", "give either robot (this machine is one robot) or robots, not both"
        )
    if "robot" in value:
        robots = [_int(value["robot"], f"{path}.robot", 0, MAX_ROBOTS - 1)]
    elif "robots" in value:
        robots = _robot_ids(value["robots"], f"{path}.robots")
    else:
        robots = []
    per = _int(value.get("agents_per_process", 1), f"{path}.agents_per_process", 1, MAX_ROBOTS)
    return Host(name, address, router, tuple(listen), connect, tuple(robots), per)


def _bracket(address: str) -> str:
    return f"[{address}]" if ":" in address else address


def _role_host(value: Any, path: str, names: list[str], fields: set[str]) -> dict[str, Any]:
    table = _table(value, path, fields, {"host"})
    host = _name(value["host"], f"{path}.host")
    if host not in names:
        raise InventoryError(f"{path}.host", f"no host named {host!r} (hosts: {', '.join(names)})")
    return table


def _check_links(hosts: list[Host]) -> None:
    by_name = {h.name: h for h in hosts}
    names = list(by_name)
    for i, h in enumerate(hosts):
        for k, c in enumerate(h.connect):
            where = f"hosts[{i}].connect[{k}]"
            if c not in by_name:
                raise InventoryError(where, f"no host named {c!r} (hosts: {', '.join(names)})")
            if c == h.name:
                raise InventoryError(where, f"host {c!r} cannot connect to itself")
            if not by_name[c].router:
                raise InventoryError(where, f"host {c!r} has router = false; connect to a host with a router")
    routers = [h for h in hosts if h.router]
    if not routers:
        raise InventoryError("hosts", "expected at least one host with a router")
    # every router must reach every other one (links are two-way once made), or the swarm is split
    adj: dict[str, set[str]] = {h.name: set() for h in routers}
    for h in routers:
        for c in h.connect:
            adj[h.name].add(c)
            adj[c].add(h.name)
    seen, todo = {routers[0].name}, [routers[0].name]
    while todo:
        for nxt in adj[todo.pop()] - seen:
            seen.add(nxt)
            todo.append(nxt)
    apart = [h.name for h in routers if h.name not in seen]
    if apart:
        raise InventoryError(
            "hosts",
            f"the routers of {', '.join(apart)} are not linked to {routers[0].name!r} (add connect = [...])",
        )
    owners: dict[str, str] = {}
    for i, h in enumerate(hosts):
        for k, ep in enumerate(h.listen):
            key = str(ep.at(h.address) if ep.wildcard else ep)
            if key in owners:
                raise InventoryError(
                    f"hosts[{i}].listen[{k}]", f"{key} is already host {owners[key]!r}'s endpoint"
                )
            owners[key] = h.name


def _check_robots(hosts: list[Host], robot_count: int | None) -> None:
    owner: dict[int, str] = {}
    for i, h in enumerate(hosts):
        for r in h.robots:
            if r in owner:
                raise InventoryError(f"hosts[{i}].robots", f"robot {r} is already on host {owner[r]!r}")
            owner[r] = h.name
    if robot_count is not None:
        outside = sorted(r for r in owner if r >= robot_count)
        if outside:
            raise InventoryError("robot_count", f"is {robot_count}, but hosts run robots {_short(outside)}")
        missing = [r for r in range(robot_count) if r not in owner]
        if missing:
            raise InventoryError(
                "robot_count", f"is {robot_count}, but no host runs robots {_short(missing)}"
            )


def _check_tcp(hosts: list[Host], beyond: bool) -> None:
    if beyond:
        return
    for i, h in enumerate(hosts):
        if not _is_loopback(h.address):
            raise InventoryError(
                f"hosts[{i}].address",
                f'security.mode "tcp" (no encryption, no authentication) is for a lab on loopback, '
                f'but {h.address!r} is not; use mode "tls" or set security.tcp_beyond_loopback = true',
            )
        for k, ep in enumerate(h.listen):
            if not _is_loopback(ep.host):
                raise InventoryError(
                    f"hosts[{i}].listen[{k}]",
                    f'security.mode "tcp" listens only on loopback unless security.tcp_beyond_loopback = true, '
                    f"got {ep}",
                )


# ---------------------------------------------------------------------------------------------------------
# Public entry points: parsing.


def parse_inventory(data: Any, *, where: str = "inventory", base: Path | None = None) -> Inventory:
    """Validate an inventory's TOML value; `where` prefixes every message, `base` anchors relative paths."""
    try:
        return _parse(data, Path(base) if base is not None else Path.cwd())
    except InventoryError as e:
        raise InventoryError(f"{where}: {e.path}" if e.path else where, e.detail) from None


def _parse(data: Any, base: Path) -> Inventory:
    _table(data, "", _TOP_FIELDS, {"swarm", "security", "hosts"})
    if fields.nesting_depth(data, MAX_NESTING) > MAX_NESTING:
        raise InventoryError("", f"expected arrays and tables nested at most {MAX_NESTING} deep")
    swarm = _str(data["swarm"], "swarm")
    try:
        swarm_name(swarm)  # the runtime's own rule (agent/protocol/keys.py): Keys(swarm) must accept it
    except ValueError:
        raise InventoryError(
            "swarm", f"expected letters, digits, '_' or '-' (one key chunk), got {swarm!r}"
        ) from None
    robot_count = _int(data["robot_count"], "robot_count", 1, MAX_ROBOTS) if "robot_count" in data else None
    sec, beyond = _security(data["security"], "security", base)
    tuning = _zenoh(data.get("zenoh", {}), "zenoh")
    raw_hosts = _list(data["hosts"], "hosts", "[[hosts]] tables", MAX_HOSTS)
    if not raw_hosts:
        raise InventoryError("hosts", "expected at least one [[hosts]] table")
    hosts = [_host(h, f"hosts[{i}]", sec.mode) for i, h in enumerate(raw_hosts)]
    names = [h.name for h in hosts]
    for i, n in enumerate(names):
        if n in names[:i]:
            raise InventoryError(f"hosts[{i}].name", f"duplicate host name {n!r}")
    _check_links(hosts)
    _check_robots(hosts, robot_count)
    if sec.mode == "tcp":
        _check_tcp(hosts, beyond)
    world_host = scenario = monitor_host = None
    if "world" in data:
        w = _role_host(data["world"], "world", names, {"host", "scenario"})
        world_host = w["host"]
        if "scenario" in w:
            scenario = _scenario_ref(_str(w["scenario"], "world.scenario"), base)
    if "monitor" in data:
        monitor_host = _role_host(data["monitor"], "monitor", names, {"host"})["host"]
    return Inventory(
        swarm=swarm,
        hosts=tuple(hosts),
        security=sec,
        zenoh=tuning,
        world_host=world_host,
        scenario=scenario,
        monitor_host=monitor_host,
        robot_count=robot_count,
    )


def _scenario_ref(text: str, base: Path) -> str:
    """A shipped name stays a name; anything that looks like a path is anchored at the inventory."""
    if "/" in text or text.endswith(".json"):
        return str((base / text).resolve())
    from sim_world.scenario import shipped_scenarios  # only here: it brings shapely and numpy

    shipped = shipped_scenarios()
    if text not in shipped:
        raise InventoryError(
            "world.scenario",
            f"no shipped scenario {text!r} (shipped: {', '.join(shipped)}; a file needs a path like ./{text}.json)",
        )
    return text


def load_inventory(path: str | Path) -> Inventory:
    """Read and validate an inventory TOML file; relative paths in it are relative to the file."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise InventoryError(str(path), f"expected a file of at most {MAX_FILE_BYTES} bytes, got {size}")
        raw = path.read_bytes()
    except OSError as e:
        raise InventoryError(str(path), f"cannot read file: {e.strerror or e}") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise InventoryError(str(path), f"not UTF-8 text: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise InventoryError(str(path), f"invalid TOML: {e}") from None
    except RecursionError:  # the parser recurses once per level: a deep document exhausts the stack
        raise InventoryError(
            str(path), f"invalid TOML: arrays and tables nested deeper than {MAX_NESTING}"
        ) from None
    inv = parse_inventory(data, where=path.name, base=path.resolve().parent)
    return replace(inv, source=path.resolve())
