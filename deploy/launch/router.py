"""`swarmpath router --listen ENDPOINT [--connect ENDPOINT ...]`: a Zenoh router as a Python session.

zenohd is not available here; a session opened in router mode routes between its clients, and two
such routers joined by listen/connect endpoints forward between their clients. Prints `ready` once
it listens.
"""

from __future__ import annotations

import argparse
import asyncio

import zenoh

from agent.lifecycle import add_stdin_eof_exit_arg, stop_event
from agent.zenoh.config import add_zenoh_args, config_from_args

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


async def serve(conf: zenoh.Config, *, stdin_eof_exit: bool = False) -> int:
    stop = stop_event(stdin_eof_exit=stdin_eof_exit)
    with zenoh.open(conf) as session:
        endpoints = conf.get_json("listen/endpoints")
        print(f"ready router {session.info.zid()} listening on {endpoints}", flush=True)
        await stop.wait()
    return 0


def add_router_args(parser: argparse.ArgumentParser) -> None:
    add_stdin_eof_exit_arg(parser)
    add_zenoh_args(parser, listen_default=[DEFAULT_LISTEN])


def run_router(args: argparse.Namespace) -> int:
    try:
        return asyncio.run(serve(config_from_args(args, "router"), stdin_eof_exit=args.stdin_eof_exit))
    except KeyboardInterrupt:
        return 130
