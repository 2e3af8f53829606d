"""What a deployment is once its inventory parsed (schema.py): the frozen Inventory of its Hosts, their
Endpoints and its Security, with the format's limits and InventoryError."""

from __future__ import annotations

import ipaddress
import re
from dataclasses import dataclass, field
from pathlib import Path

from agent.zenoh.config import Tuning
from sim_world.fields import FieldPathError

DEFAULT_PORT = 7447


PROTOCOLS = ("tls", "tcp")


_WILDCARDS = {"0.0.0.0", "::"}


# limits, so that a typo cannot fill the memory or overflow Zenoh's integers (robot ids as in scenarios)
MAX_FILE_BYTES = 4 * 1024 * 1024


MAX_NESTING = 16


MAX_HOSTS = 1000


MAX_ENDPOINTS = 100  # a host's listen and connect lists


MAX_MS = 3_600_000  # [ms] lease_ms, retry_max_ms

DNS_RE = re.compile(r"^(?=.{1,253}$)([A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*$")  # fmt: skip
_ENDPOINT_RE = re.compile(r"^(?P<proto>[a-z]+)/(?P<host>\[[0-9A-Fa-f:.]+\]|[^/:\[\]]+):(?P<port>\d+)$")


def is_ip(text: str) -> bool:
    try:
        ipaddress.ip_address(text)
    except ValueError:
        return False
    return True


class InventoryError(FieldPathError):
    """An inventory that does not follow the format; the message starts with the field path."""


@dataclass(frozen=True)
class Endpoint:
    proto: str  # "tls" or "tcp"
    host: str  # IP address or DNS name, without brackets
    port: int

    @classmethod
    def parse(cls, text: str) -> Endpoint:
        m = _ENDPOINT_RE.match(text)
        if not m:
            raise ValueError(f"expected '<tls|tcp>/<address>:<port>', got {text!r}")
        proto, host, port = m.group("proto"), m.group("host").strip("[]"), int(m.group("port"))
        if proto not in PROTOCOLS:
            raise ValueError(f"expected protocol tls or tcp, got {proto!r} in {text!r}")
        if not 1 <= port <= 65535:
            raise ValueError(f"expected a port in 1..65535, got {port} in {text!r}")
        if not (is_ip(host) or DNS_RE.match(host)):
            raise ValueError(f"expected an IP address or a DNS name, got {host!r} in {text!r}")
        return cls(proto, host, port)

    @property
    def wildcard(self) -> bool:
        return self.host in _WILDCARDS

    def at(self, host: str) -> Endpoint:
        return Endpoint(self.proto, host, self.port)

    def __str__(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.proto}/{host}:{self.port}"


@dataclass(frozen=True)
class Host:
    name: str
    address: str  # how the other machines reach this one (IP address or DNS name)
    router: bool
    listen: tuple[Endpoint, ...]  # empty when router is False
    connect: tuple[str, ...]  # host names: routers to link to (router) or to use (no router)
    robots: tuple[int, ...]  # sorted
    agents_per_process: int

    @property
    def endpoint(self) -> Endpoint | None:
        """Where the others reach this host's router."""
        if not self.listen:
            return None
        first = self.listen[0]
        return first.at(self.address) if first.wildcard else first

    def agent_groups(self) -> list[tuple[int, ...]]:
        """The robot ids of each agent process, in order: consecutive chunks of agents_per_process."""
        k = self.agents_per_process
        return [self.robots[i : i + k] for i in range(0, len(self.robots), k)]


@dataclass(frozen=True)
class Security:
    mode: str  # "tls": mutual TLS + access control; "tcp": plain, for a lab on loopback
    cert_dir: Path | None  # absolute; None in tcp mode
    verify_names: bool = True  # a client checks that the router's certificate names the address it dialled

    @property
    def tls(self) -> bool:
        return self.mode == "tls"


@dataclass(frozen=True)
class Inventory:
    swarm: str
    hosts: tuple[Host, ...]
    security: Security
    zenoh: Tuning = field(default_factory=Tuning)
    world_host: str | None = None
    scenario: str | None = None  # a shipped scenario name or an absolute path
    monitor_host: str | None = None
    robot_count: int | None = None
    source: Path | None = None  # the file it came from

    def host(self, name: str) -> Host:
        for h in self.hosts:
            if h.name == name:
                return h
        raise InventoryError(
            "--name", f"no host named {name!r} (hosts: {', '.join(h.name for h in self.hosts)})"
        )

    @property
    def robots(self) -> tuple[int, ...]:
        return tuple(sorted(r for h in self.hosts for r in h.robots))
