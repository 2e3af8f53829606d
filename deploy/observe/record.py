"""`swarmpath record --connect ENDPOINT --out FILE`: record every robot's sensing from a running world.

The recorder is an observer of a world service (sim_world/service.py): it asks for the mission and for
every robot's reading (one wildcard query on world/sense/*), then writes down each reading the world
pushes on a change (a door, a robot added or removed), with the time since the recording began, until
--duration seconds have passed or it gets SIGTERM/SIGINT. The file is a sensor log (agent/run/replay.py
describes the format), which `swarmpath agent --sensors-log FILE` and agent.run.replay.ReplaySensors replay
without any world service.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import sys
from pathlib import Path
from typing import Any

import zenoh

from agent.flags import seconds
from agent.protocol.keys import Keys, add_swarm_arg, robot_id
from agent.run.replay import FORMAT, LOG_VERSION
from agent.zenoh.config import add_zenoh_args, config_from_args


async def record(
    conf: zenoh.Config, keys: Keys, out: Path, *, duration: float = 0.0, world_wait: float = 30.0
) -> int:
    """Write the sensor log; returns how many readings it holds."""
    from agent.lifecycle import stop_event
    from agent.protocol.messages import encode_mission
    from agent.zenoh.hub import Hub
    from agent.zenoh.mission import fetch_mission
    from sim_world.world_client import wait_world

    loop = asyncio.get_running_loop()
    stop = stop_event()
    lines: list[dict[str, Any]] = []
    with zenoh.open(conf) as session:
        hub = Hub(session, loop)
        try:
            await wait_world(hub, keys, world_wait)
            mission = await fetch_mission(hub, keys)
            t0 = loop.time()

            def keep(key: str, payload: bytes) -> None:
                try:
                    rid = robot_id(key)
                except ValueError:
                    return
                lines.append(
                    {
                        "t": round(loop.time() - t0, 6),
                        "id": rid,
                        "reading": base64.b64encode(payload).decode(),
                    }
                )

            hub.subscribe_samples(keys.sense_all, lambda item: keep(*item))  # pushes from now on
            for key, ok, payload in await hub.get(keys.sense_all, timeout=10.0):
                if ok:
                    keep(key, payload)
            if duration > 0:
                try:
                    async with asyncio.timeout(duration):
                        await stop.wait()
                except TimeoutError:
                    pass
        finally:
            hub.close()
    head = {"format": FORMAT, "v": LOG_VERSION, "swarm": keys.swarm,
            "mission": base64.b64encode(encode_mission(mission)).decode()}  # fmt: skip
    lines.sort(key=lambda item: (item["t"], item["id"]))
    from sim_world.result import write_atomically  # not at import: every command builds this parser

    data = ("\n".join(json.dumps(x) for x in [head, *lines]) + "\n").encode()
    write_atomically(out, lambda f: f.write(data))
    return len(lines)


def add_record_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True, metavar="FILE", help="the sensor log to write")
    add_swarm_arg(p)
    p.add_argument(
        "--duration", type=seconds, default=0.0, metavar="S",
        help="keep recording pushed changes this long [s] (default 0: the current readings only)",
    )  # fmt: skip
    add_zenoh_args(p)


def record_command(args: argparse.Namespace) -> int:
    try:
        n = asyncio.run(
            record(config_from_args(args, "client"), Keys(args.swarm), args.out, duration=args.duration)
        )
    except TimeoutError as exc:
        print(f"record: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {n} readings to {args.out}")
    return 0
