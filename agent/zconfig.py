"""Every Zenoh configuration swarmpath opens is built here, from the same command-line flags.

    --connect ENDPOINT   (repeatable) e.g. tcp/127.0.0.1:7447; a client's list is a fail-over list
    --listen ENDPOINT    (repeatable)
    --cfg FILE           a JSON5 Zenoh configuration file, applied first (e.g. TLS, user/password, ACL)
    --cfg-set KEY:VALUE  (repeatable) one JSON5 value at a config path, applied last

Multicast scouting is always disabled: every endpoint is explicit. Our tuning defaults below only
replace values the --cfg file left at Zenoh's defaults.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterable, Mapping, Sequence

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
    conf.insert_json5("mode", json.dumps(mode))
    connect, listen = list(connect), list(listen)
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    elif mode != "router" and not cfg_file:
        conf.insert_json5("listen/endpoints", json.dumps([]))  # clients and peers listen on nothing
    conf.insert_json5("scouting/multicast/enabled", "false")
    for key, value in (ROUTER_DEFAULTS if mode == "router" else CLIENT_DEFAULTS).items():
        if conf.get_json(key) == pristine.get_json(key):
            conf.insert_json5(key, json.dumps(value))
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
