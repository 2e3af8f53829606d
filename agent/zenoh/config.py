"""Every Zenoh configuration swarmpath opens is built here, from the same command-line flags.

    --connect ENDPOINT   (repeatable) e.g. tcp/127.0.0.1:7447; a client's list is a fail-over list
    --listen ENDPOINT    (repeatable)
    --cfg FILE           a JSON5 Zenoh configuration file, applied first (e.g. TLS, user/password, ACL)
    --cfg-set KEY:VALUE  (repeatable) one JSON5 value at a config path, applied last

Multicast scouting is always disabled: every endpoint is explicit. Our tuning defaults below only
replace values the --cfg file left at Zenoh's defaults.

config_dict() is the one place that knows where each setting lives in a Zenoh config: make_config()
inserts its values into a zenoh.Config, and the inventory (deploy/hosts/inventory) writes it as the
--cfg files of a deployment.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import zenoh

# A router must accept hundreds of clients connecting at once (the default accept_pending of 100 left
# one of 300 clients never ready); large launches also need longer accept/open timeouts [ms].
ROUTER_DEFAULTS: Mapping[str, object] = {
    "transport/unicast/accept_pending": 10_000,
    "transport/unicast/accept_timeout": 60_000,
    "transport/unicast/open_timeout": 60_000,
    "transport/unicast/max_sessions": 20_000,
}
CLIENT_DEFAULTS: Mapping[str, object] = {
    "transport/unicast/open_timeout": 60_000,
}
# A launcher's world service starts beside its router, before it listens: its open dials the router this
# long [ms], a try every few tens of milliseconds, instead of failing at once (a client's default).
DIAL_TIMEOUT_MS = 60_000
DIAL_RETRY: Mapping[str, int] = {"period_init_ms": 20, "period_max_ms": 100, "period_increase_factor": 2}


@dataclass(frozen=True)
class Tuning:
    """Transport knobs a deployment may set; None leaves the setting out of the config."""

    lease_ms: int | None = None  # transport/link/tx/lease: how long a silent link lives (default 10000)
    keep_alive: int | None = None  # transport/link/tx/keep_alive: keep-alives per lease (default 4)
    accept_pending: int | None = None  # routers: transport/unicast/accept_pending (default 100)
    max_sessions: int | None = None  # routers: transport/unicast/max_sessions (default 1000)
    retry_max_ms: int | None = None  # connect/retry/period_max_ms: longest wait between reconnects


def config_dict(
    mode: str,
    *,
    connect: Sequence[str] | None = None,
    listen: Sequence[str] | None = None,
    persistent_links: bool = False,
    gossip: bool | None = None,
    tuning: Tuning = Tuning(),
    tls: Mapping[str, object] | None = None,
    access_control: Mapping[str, object] | None = None,
    downsampling: Sequence[Mapping[str, object]] | None = None,
) -> dict[str, Any]:
    """A Zenoh config as a JSON-able dict (zenoh.Config.from_json5(json.dumps(...)) opens it).

    None leaves a setting out (Zenoh's default, or the --cfg file's); an empty list is written.
    persistent_links: a router keeps dialling its `connect` routers forever instead of giving up;
    tls is the transport/link/tls table, access_control the router's rule table, downsampling its
    rate limits (deploy/hosts/security.py key_rate_limits).
    """
    cfg: dict[str, Any] = {"mode": mode}
    if listen is not None:
        cfg["listen"] = {"endpoints": list(listen)}
    if connect is not None:
        cfg["connect"] = {"endpoints": list(connect)}
        if persistent_links:
            cfg["connect"] |= {"timeout_ms": -1, "exit_on_failure": False}
    scouting: dict[str, Any] = {"multicast": {"enabled": False}}
    if gossip is not None:
        scouting["gossip"] = {"enabled": gossip}
    cfg["scouting"] = scouting
    tx = {k: v for k, v in (("lease", tuning.lease_ms), ("keep_alive", tuning.keep_alive)) if v is not None}
    if tx:
        _merge(cfg, {"transport": {"link": {"tx": tx}}})
    unicast = {
        k: v
        for k, v in (("accept_pending", tuning.accept_pending), ("max_sessions", tuning.max_sessions))
        if v is not None
    }
    if unicast:
        _merge(cfg, {"transport": {"unicast": unicast}})
    if tuning.retry_max_ms is not None:
        retry = {
            "period_init_ms": min(1000, tuning.retry_max_ms),
            "period_max_ms": tuning.retry_max_ms,
            "period_increase_factor": 2,
        }
        _merge(cfg, {"connect": {"retry": retry}})
    if tls is not None:
        _merge(cfg, {"transport": {"link": {"tls": dict(tls)}}})
    if access_control is not None:
        cfg["access_control"] = dict(access_control)
    if downsampling:
        cfg["downsampling"] = [dict(d) for d in downsampling]
    return cfg


def dialling_flags() -> list[str]:
    """--cfg-set KEY:VALUE items for a client whose open waits for its router to listen."""
    return [f"connect/timeout_ms:{DIAL_TIMEOUT_MS}", f"connect/retry:{json.dumps(dict(DIAL_RETRY))}"]


def _merge(into: dict[str, Any], extra: Mapping[str, Any]) -> None:
    """Deep-merge `extra` into `into` (tables merge, anything else replaces)."""
    for k, v in extra.items():
        if isinstance(v, Mapping) and isinstance(into.get(k), dict):
            _merge(into[k], v)
        else:
            into[k] = v


def _leaves(cfg: Mapping[str, Any], prefix: str = "") -> Iterator[tuple[str, object]]:
    """(path, value) of every non-table value, e.g. ("scouting/multicast/enabled", False)."""
    for k, v in cfg.items():
        if isinstance(v, Mapping):
            yield from _leaves(v, f"{prefix}{k}/")
        else:
            yield f"{prefix}{k}", v


def add_zenoh_args(parser: argparse.ArgumentParser, *, listen_default: Sequence[str] = ()) -> None:
    g = parser.add_argument_group("zenoh connection")
    g.add_argument(
        "--connect", "-e", action="append", default=[], metavar="ENDPOINT", help="endpoint to connect to"
    )
    g.add_argument(
        "--listen",
        "-l",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="endpoint to listen on" + (f" (default {', '.join(listen_default)})" if listen_default else ""),
    )
    g.add_argument("--cfg", metavar="FILE", default=None, help="JSON5 Zenoh configuration file")
    g.add_argument(
        "--cfg-set",
        action="append",
        default=[],
        metavar="KEY:VALUE",
        help="set one configuration value (JSON5), e.g. transport/link/tx/lease:2000",
    )
    parser.set_defaults(_listen_default=list(listen_default))


def config_from_args(args: argparse.Namespace, mode: str = "client") -> zenoh.Config:
    listen = args.listen if args.listen is not None else getattr(args, "_listen_default", [])
    return make_config(mode, connect=args.connect, listen=listen, cfg_file=args.cfg, cfg_set=args.cfg_set)


def make_config(
    mode: str = "client",
    *,
    connect: Iterable[str] = (),
    listen: Iterable[str] = (),
    cfg_file: str | None = None,
    cfg_set: Iterable[str] = (),
) -> zenoh.Config:
    """A Zenoh config: the file (if any), then mode/endpoints/scouting, our defaults, then cfg_set."""
    conf = zenoh.Config.from_file(cfg_file) if cfg_file else zenoh.Config()
    pristine = zenoh.Config()
    connect, listen = list(connect), list(listen)
    if not listen and mode != "router" and not cfg_file:
        listen_on: list[str] | None = []  # clients and peers listen on nothing
    else:
        listen_on = listen or None  # nothing given: the file's (or a router's default) stays
    # Value by value, so that the file's other settings in the same tables stay.
    for key, value in _leaves(config_dict(mode, connect=connect or None, listen=listen_on)):
        conf.insert_json5(key, json.dumps(value))
    for key, value in (ROUTER_DEFAULTS if mode == "router" else CLIENT_DEFAULTS).items():
        if conf.get_json(key) == pristine.get_json(key):
            conf.insert_json5(key, json.dumps(value))
    # A router's open sleeps scouting/delay (500 ms) for its links to other routers to come up; one that
    # dials none, with multicast scouting off, has nothing to wait for (and a launch waits for its ready).
    dials = json.loads(conf.get_json("connect/endpoints"))
    if (
        mode == "router"
        and not dials
        and conf.get_json("scouting/delay") == pristine.get_json("scouting/delay")
    ):
        conf.insert_json5("scouting/delay", "0")
    for item in cfg_set:
        key, sep, value = item.partition(":")
        if not sep:
            raise ValueError(f"--cfg-set expects KEY:VALUE, got {item!r}")
        conf.insert_json5(key, value)
    return conf


def zenoh_argv(args: argparse.Namespace) -> list[str]:
    """The connection flags again, to hand the same connection to a child process."""
    out: list[str] = []
    for e in args.connect:
        out += ["--connect", e]
    if args.cfg:
        out += ["--cfg", args.cfg]
    for c in args.cfg_set:
        out += ["--cfg-set", c]
    return out
