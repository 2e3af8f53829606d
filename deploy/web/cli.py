"""`swarmpath view`: a live web view of a running swarm (--connect, --cfg), or of a recorded run (--replay).

swarmpath view --connect tcp/127.0.0.1:7447         # prints `ready view http://127.0.0.1:PORT/?token=...`
swarmpath view --replay out/fig8                    # a finished run's folder (its timeline.msgpack)
swarmpath run fig8_doors --out out/fig8 --view      # the run starts the view beside its monitor
"""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
from pathlib import Path

from agent.flags import integer
from agent.lifecycle import add_stdin_eof_exit_arg, stop_event
from agent.protocol.keys import Keys, add_swarm_arg

VIEW_NICE = 19


def add_view_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from agent.zenoh.config import add_zenoh_args

    p = sub.add_parser(
        "view",
        help="a live web view of a running swarm, with its controls; or the replay of a finished run",
        description="Serve a page that draws the swarm reached through the connection flags live: the "
        "world, the robots by class, the tree, the start-to-goal path and the events; with controls "
        "(doors, kill, add, loss) that go through the same admin path as `swarmpath inject`. With "
        "--replay DIR it plays the run recorded in DIR instead. Prints the page's URL and serves it until "
        "Ctrl-C.",
    )
    p.add_argument("--replay", type=Path, default=None, metavar="DIR", help="replay the run recorded in DIR")
    p.add_argument("--host", default="127.0.0.1", help="address to serve the page on (default 127.0.0.1)")
    p.add_argument(
        "--port", type=integer(0, 65535), default=0, help="port to serve on (default 0: a free one)"
    )
    p.add_argument(
        "--nice",
        type=integer(0, 19),
        default=VIEW_NICE,
        help=f"live: run this many steps lower in CPU priority (default {VIEW_NICE}: below the agents, "
        "so that on a busy machine the view falls behind rather than the swarm)",
    )
    add_swarm_arg(p)
    add_stdin_eof_exit_arg(p)
    add_zenoh_args(p)
    p.set_defaults(func=view_command)


async def _serve_replay(folder: Path, host: str, port: int, stdin_eof_exit: bool) -> int:
    from deploy.web.replay import Replay
    from deploy.web.server import open_server

    feed = Replay(folder)
    stop = stop_event(stdin_eof_exit=stdin_eof_exit)
    async with open_server(feed, host, port) as server:
        print(f"ready view {server.url} ({len(feed.records)} records)", flush=True)
        await stop.wait()
    return 0


def view_command(args: argparse.Namespace) -> int:
    try:
        if args.replay is not None:
            return asyncio.run(_serve_replay(args.replay, args.host, args.port, args.stdin_eof_exit))
        return _live(args)
    except KeyboardInterrupt:
        return 130
    except (TimeoutError, RuntimeError, ValueError, OSError) as exc:
        print(f"view: {exc}", file=sys.stderr)
        return 1


def _live(args: argparse.Namespace) -> int:
    from agent.zenoh.config import config_from_args, zenoh_argv
    from deploy.launch.supervisor import python_argv
    from deploy.web.live import run_live

    if not args.connect and not args.cfg:
        print("view: --connect ENDPOINT (or --cfg FILE), or --replay DIR, is required", file=sys.stderr)
        return 2
    conn = zenoh_argv(args)
    os.nice(args.nice)  # the agents it starts for robots the page adds inherit it (README: the view)

    def agent_argv(ids: list[int]) -> list[str]:
        ids_arg = ",".join(map(str, ids))
        return python_argv(
            "agent.run.process", "--ids", ids_arg, "--swarm", args.swarm, "--stdin-eof-exit", *conn
        )

    keys = Keys(args.swarm)
    conf = config_from_args(args, "client")
    return asyncio.run(
        run_live(
            conf,
            keys,
            host=args.host,
            port=args.port,
            # An authenticated run (--cfg, or --run of a run with credentials) has no identity for a robot
            # it did not plan: the page may add one to the world, but this view cannot start its agent.
            agent_argv=None if args.cfg else agent_argv,
            stdin_eof_exit=args.stdin_eof_exit,
        )
    )
