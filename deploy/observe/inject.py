"""`swarmpath inject`: fire one event into a running swarm from outside, each one of
sim_world/events.py's events, fired by fire_event (deploy/observe/faults.py) like the scenario's own.

    swarmpath inject --connect tcp/127.0.0.1:7447 door upper close
    swarmpath inject --connect ... kill 3 17          # SIGKILL of each robot's process (packed: its task)
    swarmpath inject --connect ... add 0.5 0.4 1.57   # a new robot joins (the world service adds it)
    swarmpath inject --connect ... loss 0.2 [--ids 0-9] [--seed 1]   # without --ids: kept by the world
    swarmpath inject --connect ... delay 50 [--ids ...]
    swarmpath inject --run DIR rogue 17 0.5 [--for 30]   # a liar for robot 17 (deploy/launch/rogue.py)
    swarmpath inject --run DIR rogue_stop 17             # the liar leaves, the world removes robot 17
    swarmpath inject --run DIR object 0.4 0.25           # the carried object measured anew [m]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import sys
from collections.abc import Awaitable, Callable
from typing import IO

import zenoh

from agent.core.limits import MAX_DISTANCE
from agent.flags import MAX_SECONDS, finite, non_negative_int, real, robot_id_arg, seconds
from agent.protocol.keys import Keys, add_swarm_arg, batch_range, robot_id
from agent.zenoh.hub import Hub
from deploy.observe.faults import fire_event, keep_loss
from sim_world.checks import ScenarioError
from sim_world.events import (
    AddRobots,
    CloseDoor,
    Event,
    Kill,
    ObjectChange,
    OpenDoor,
    RogueStop,
    SetDelay,
    SetLoss,
    event_from_json,
)
from sim_world.fields import printable
from sim_world.world_client import WorldRefused, truth

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


class InjectError(RuntimeError):
    pass


class InjectRefused(InjectError):
    """A request the running swarm cannot take as given (exit status 2, as for bad arguments)."""


CARRYING = ("moving", "waiting")  # the object's states (world/truth "object") while a transport runs


async def object_event(hub: Hub, keys: Keys, length: float, width: float) -> ObjectChange:
    """The object event for a running transport, checked as a scenario's own (a size that fits the
    arena, length >= width); InjectRefused when no transport runs."""
    world = await truth(hub, keys)
    carried = world.get("object") or {}
    if carried.get("status") not in CARRYING:
        state = f"the object has {carried['status']}" if carried else "no object has set off"
        raise InjectRefused(f"object: no transport is running ({state}; one runs with run --carry)")
    bounds = tuple(world["scenario"]["bounds"])
    try:
        event = event_from_json(
            {"action": "object", "length": length, "width": width}, "object", bounds=bounds
        )
    except ScenarioError as exc:
        raise InjectRefused(str(exc)) from None
    assert isinstance(event, ObjectChange)
    return event


async def alive_ids(hub: Hub, keys: Keys, timeout: float = 3.0) -> tuple[set[int], set[int]]:
    """(robots alone whose agents hold their liveliness tokens, robots of packed processes that hold
    their batch tokens and have not declared them gone) now."""

    def tokens(key: str) -> list[str]:  # a blocking get, iterated off the event loop
        return [
            str(r.ok.key_expr) for r in hub.session.liveliness().get(key, timeout=timeout) if r.ok is not None
        ]

    def ask() -> tuple[set[int], set[int]]:
        alone: set[int] = set()
        packed: set[int] = set()
        gone: set[int] = set()
        for key in tokens(keys.alive_all):
            with contextlib.suppress(ValueError):
                alone.add(robot_id(key))
        for key in tokens(keys.batch_all):
            with contextlib.suppress(ValueError):
                lo, hi = batch_range(key)
                packed.update(range(lo, hi + 1))
        for key in tokens(keys.gone_all):
            with contextlib.suppress(ValueError):
                gone.add(robot_id(key))
        return alone, packed - gone

    return await asyncio.to_thread(ask)


async def _kill(hub: Hub, keys: Keys, ids: list[int], wait: float) -> None:
    """Kill the agents of `ids` and wait until each one is gone (at most `wait` [s]): a robot alone
    withdraws its liveliness token, a packed process declares the robot gone."""
    left = set(ids)
    all_gone = asyncio.Event()

    def on_token(ev: tuple[str, bool], gone_when: bool) -> None:
        key, present = ev
        if present == gone_when:
            try:
                left.discard(robot_id(key))
            except ValueError:
                return
            if not left:
                all_gone.set()

    def on_alive(ev: tuple[str, bool]) -> None:
        on_token(ev, False)

    def on_gone(ev: tuple[str, bool]) -> None:
        on_token(ev, True)

    alone, packed = await alive_ids(hub, keys)
    missing = [i for i in ids if i not in alone and i not in packed]
    if missing:
        raise InjectError(f"no live agent for robot(s) {missing}")
    # After the get: a liveliness subscriber declared just before it made the get miss tokens at times.
    # Before the kill, so that no disappearance goes unseen.
    watched = [(keys.alive_all, on_alive), (keys.gone_all, on_gone)]
    for key, h in watched:
        hub.subscribe_alive(key, h)
    try:
        await fire_event(hub, keys, Kill(tuple(ids)), alone | packed)
        try:
            async with asyncio.timeout(wait):
                await all_gone.wait()
        except TimeoutError:
            raise InjectError(f"robot(s) {sorted(left)} still alive after {wait:g} s") from None
    finally:
        for key, h in watched:
            hub.unsubscribe_alive(key, h)


async def _inject(hub: Hub, keys: Keys, args: argparse.Namespace, out: IO[str]) -> int:
    what = args.what
    if what == "rogue_stop":
        await fire_event(hub, keys, RogueStop(args.id), {args.id})
        print(f"robot {args.id}'s liar stopped, and the world removed the robot", file=out)
        return EXIT_OK
    if what == "door":
        closing = args.state == "close"
        await fire_event(hub, keys, CloseDoor(args.name) if closing else OpenDoor(args.name), ())
        print(f"door {printable(args.name)} {'closed' if closing else 'open'}", file=out)
        return EXIT_OK
    if what == "add":
        (rid,) = await fire_event(hub, keys, AddRobots(((args.x, args.y, args.heading),)), ())
        print(f"added robot {rid} (start an agent for it: swarmpath agent --id {rid})", file=out)
        return EXIT_OK
    if what == "object":
        measured = await object_event(hub, keys, args.length, args.width)
        await fire_event(hub, keys, measured, ())
        print(measured.describe(), file=out)
        return EXIT_OK
    if what == "kill":
        await _kill(hub, keys, args.ids, args.wait)
        print(f"killed {len(args.ids)} robot(s): {' '.join(map(str, args.ids))}", file=out)
        return EXIT_OK
    ids = sorted(set().union(*await alive_ids(hub, keys))) if args.ids is None else args.ids
    if not ids:
        raise InjectError("no live agents to apply it to")
    event: Event = SetLoss(args.probability, args.seed) if what == "loss" else SetDelay(args.ms)
    if isinstance(event, SetLoss) and args.ids is None:  # the swarm's setting, like a scenario's set_loss
        await keep_loss(hub, keys, event)
    await fire_event(hub, keys, event, ids)
    # Nothing acknowledges a control message (agents do not answer it, and zenoh-python 1.x has no
    # flush), and a put still queued when the session closes may be dropped: give it a bounded moment.
    await asyncio.sleep(0.2)
    print(f"{event.describe()} on {len(ids)} robot(s)", file=out)
    return EXIT_OK


Injector = Callable[[Hub, Keys, argparse.Namespace, IO[str]], Awaitable[int]]


async def inject(
    conf: zenoh.Config,
    keys: Keys,
    args: argparse.Namespace,
    out: IO[str] = sys.stdout,
    how: Injector = _inject,
) -> int:
    with zenoh.open(conf) as session:
        hub = Hub(session, asyncio.get_running_loop())
        try:
            return await how(hub, keys, args, out)
        finally:
            hub.close()


def add_inject_parser(
    sub: argparse._SubParsersAction[argparse.ArgumentParser],
) -> argparse._SubParsersAction[argparse.ArgumentParser]:
    """The inject command; returns its faults' subparsers (deploy/launch/rogue.py adds `rogue`, which
    starts a process)."""
    from agent.run.process import parse_ids
    from agent.zenoh.config import add_zenoh_args

    p = sub.add_parser(
        "inject",
        help="fault injection into a running swarm: doors, kills, new robots, message loss and delay, rogues, "
        "the object measured anew",
        description="Change a running swarm: close or open a door, kill robots (SIGKILL of the robot's "
        "process; the agent task alone when several robots share a process), add a robot to the "
        "world, set per-agent message loss and extra delay, replace a robot's agent by a liar "
        "(docs/security.md), or give the carried object a new size. Exit status 0 on success, 1 when the swarm refused or did not answer, 2 on "
        "bad arguments.",
    )
    add_swarm_arg(p)
    add_zenoh_args(p)
    what = p.add_subparsers(dest="what", required=True, metavar="FAULT")
    d = what.add_parser("door", help="close or open a door: door NAME close|open")
    d.add_argument("name")
    d.add_argument("state", choices=["close", "open"])
    k = what.add_parser("kill", help="SIGKILL robots: kill ID...")
    k.add_argument("ids", type=robot_id_arg, nargs="+", metavar="ID")
    k.add_argument("--wait", type=seconds, default=5.0, metavar="S", help="wait for their tokens to vanish")
    a = what.add_parser("add", help="a new robot joins: add X Y HEADING ([m], [m], [rad])")
    a.add_argument("x", type=finite)
    a.add_argument("y", type=finite)
    a.add_argument("heading", type=finite)
    lo = what.add_parser(
        "loss",
        help="per-agent probability of dropping an outgoing message: loss P (without --ids the world "
        "keeps it, and a running monitor hands it to robots that come later)",
    )
    lo.add_argument("probability", type=real(0.0, 1.0), metavar="P")
    lo.add_argument(
        "--seed", type=non_negative_int, default=None, help="re-seed each agent's loss draws (seed, id)"
    )
    lo.add_argument("--ids", type=parse_ids, default=None, metavar="LIST", help="only these robots")
    rs = what.add_parser("rogue_stop", help="robot N's liar leaves, and the world removes N: rogue_stop N")
    rs.add_argument("id", type=robot_id_arg, metavar="N")
    ob = what.add_parser(
        "object",
        help="the carried object measured anew, while a transport runs: object LENGTH WIDTH ([m]); the "
        "robots reclassify with it and the object goes on along the new tree (docs/transport.md)",
    )
    ob.add_argument("length", type=real(0.0, MAX_DISTANCE, above=True), metavar="LENGTH")
    ob.add_argument("width", type=real(0.0, MAX_DISTANCE, above=True), metavar="WIDTH")
    de = what.add_parser("delay", help="extra delay before each round's message: delay MS")
    de.add_argument("ms", type=real(0.0, 1000 * MAX_SECONDS), metavar="MS")
    de.add_argument("--ids", type=parse_ids, default=None, metavar="LIST", help="only these robots")
    p.set_defaults(func=inject_command)
    return what


def inject_command(args: argparse.Namespace, how: Injector = _inject) -> int:
    from agent.zenoh.config import config_from_args

    try:
        keys = Keys(args.swarm)
    except ValueError as exc:
        print(f"inject: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if not getattr(args, "connect", None):
        print("inject: --connect ENDPOINT is required", file=sys.stderr)
        return EXIT_USAGE
    try:
        return asyncio.run(inject(config_from_args(args, "client"), keys, args, how=how))
    except InjectRefused as exc:
        print(f"inject: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (InjectError, WorldRefused, TimeoutError, zenoh.ZError) as exc:
        print(f"inject: {exc}", file=sys.stderr)
        return EXIT_FAILED
