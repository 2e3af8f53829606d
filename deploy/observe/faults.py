"""Fault injection over Zenoh: scenario events fired by the monitor, and `swarmpath inject` by hand.

World changes (doors, robots removed or added) go through the world service's admin requests; link
faults (message loss, extra delay) and kills go to the agents' control keys, where the process that
hosts the robot handles them (agent/run/agent.py `_on_control`, agent/run/process.py for `kill`).
Each fault `swarmpath inject` offers is one of sim_world/events.py's events, fired by fire_event like
the scenario's own.

    swarmpath inject --connect tcp/127.0.0.1:7447 door upper close
    swarmpath inject --connect ... kill 3 17          # SIGKILL of each robot's process (packed: its task)
    swarmpath inject --connect ... add 0.5 0.4 1.57   # a new robot joins (the world service adds it)
    swarmpath inject --connect ... loss 0.2 [--ids 0-9] [--seed 1]   # without --ids: kept by the world
    swarmpath inject --connect ... delay 50 [--ids ...]
    swarmpath inject --run DIR rogue 17 0.5 [--for 30]   # a liar for robot 17 (deploy/launch/rogue.py)
    swarmpath inject --run DIR rogue_stop 17             # the liar leaves, the world removes robot 17
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import sys
from collections.abc import Awaitable, Callable, Collection, Sequence
from dataclasses import dataclass, replace
from typing import IO, TYPE_CHECKING, Any

import msgpack
import zenoh

from agent.flags import MAX_SECONDS, finite, non_negative_int, real, robot_id_arg, seconds
from agent.protocol.keys import Keys, add_swarm_arg, batch_range, robot_id
from agent.zenoh.hub import Hub
from sim_world.events import (
    AddRobots,
    CloseDoor,
    Event,
    Kill,
    OpenDoor,
    RemoveRobots,
    Rogue,
    RogueStop,
    SetDelay,
    SetLoss,
    snapshot_of,
)
from sim_world.fields import printable
from sim_world.world_client import WorldRefused, admin

if TYPE_CHECKING:
    from pathlib import Path

    from deploy.observe.view import SwarmView

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


def control_payload(**fields: Any) -> bytes:
    payload: bytes = msgpack.packb(fields)
    return payload


async def fire_event(hub: Hub, keys: Keys, event: Event, agents: Collection[int]) -> list[int]:
    """Apply one event to a running swarm; returns the ids of robots it added. `agents`: the robots
    whose agents are live, those a link fault goes to.

    A change of the world goes to the world service as its op records (the world pushes the new
    readings). RemoveRobots kills the live agents first (a crash: SIGKILL of a one-robot process),
    then the world forgets them; an agent that sees its reading vanish stops too, and a launcher's
    process ends once all the robots it hosts are gone. For AddRobots the caller must start agents
    for the returned ids. SetLoss: every agent drops that share of its outgoing state messages
    (seeded per robot). Rogue kills robot N's agent, and the caller starts the liar in its place
    (deploy/launch/rogue.py); RogueStop kills the liar and the world forgets N, as RemoveRobots.
    """
    match event:
        case SetLoss():
            _control(hub, keys, agents, **_loss_control(loss_setting(event)))
            return []
        case SetDelay(ms=ms):
            _control(hub, keys, agents, delay=ms / 1000.0)
            return []
        case Kill(ids=ids):
            _control(hub, keys, ids, kill=True)
            return []
        case RemoveRobots(ids=ids):
            _control(hub, keys, [rid for rid in ids if rid in agents], kill=True)
            return await _world_ops(hub, keys, event.ops(), tolerate_refusal=True)
        case Rogue(id=rid):
            _control(hub, keys, [rid], kill=True)
            return []
        case RogueStop(id=rid):
            return await fire_event(hub, keys, RemoveRobots((rid,)), agents)
    return await _world_ops(hub, keys, event.ops())


def loss_setting(event: SetLoss) -> dict[str, Any]:
    """The swarm's loss setting as the world keeps it (world/admin/loss, world/truth "loss")."""
    return {"probability": event.probability, **({} if event.seed is None else {"seed": event.seed})}


async def keep_loss(hub: Hub, keys: Keys, event: SetLoss) -> dict[str, Any]:
    """Give the world the swarm's loss setting to keep (world/admin/loss: journaled, in world/truth),
    for robots that come later and for restarts: a monitor hands it to every agent that has not had
    it (EventRunner.resend_loss). Returns the setting."""
    setting = loss_setting(event)
    await admin(hub, keys, "loss", setting)
    return setting


def _loss_control(setting: dict[str, Any]) -> dict[str, Any]:
    """The control fields (agent/run/agent.py `_on_control`) that give an agent the loss setting."""
    return {"loss": setting["probability"], **({"seed": setting["seed"]} if "seed" in setting else {})}


def _control(hub: Hub, keys: Keys, rids: Collection[int], **fields: Any) -> None:
    payload = control_payload(**fields)
    for rid in rids:
        hub.session.put(keys.control(rid), payload)


async def _world_ops(
    hub: Hub, keys: Keys, ops: Sequence[dict[str, Any]], *, tolerate_refusal: bool = False
) -> list[int]:
    added = []
    for op in ops:
        args = {k: v for k, v in op.items() if k != "op"}
        try:
            answer = await admin(hub, keys, op["op"], args)
        except WorldRefused:
            if not tolerate_refusal:
                raise
            continue  # already gone: removing twice is not an error of the run
        if "id" in answer:
            added.append(int(answer["id"]))
    return added


# --- swarmpath inject ----------------------------------------------------------------------------------


class InjectError(RuntimeError):
    pass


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
        help="fault injection into a running swarm: doors, kills, new robots, message loss and delay, rogues",
        description="Change a running swarm: close or open a door, kill robots (SIGKILL of the robot's "
        "process; the agent task alone when several robots share a process), add a robot to the "
        "world, set per-agent message loss and extra delay, or replace a robot's agent by a liar "
        "(docs/security.md). Exit status 0 on success, 1 when the swarm refused or did not answer, 2 on "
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
    except (InjectError, WorldRefused, TimeoutError, zenoh.ZError) as exc:
        print(f"inject: {exc}", file=sys.stderr)
        return EXIT_FAILED


@dataclass(frozen=True)
class _Fired:
    index: int  # in the scenario's list
    event: Event
    fired_round: int
    added_ids: list[int]


class EventRunner:
    """The monitor's side of scenario events: fire each once the swarm settled after the previous one
    (and its "round", if given, is reached), and record when it fired and when the swarm settled again.

    The world keeps which events fired (world/admin/fired before each fires: journaled; world/truth
    "fired" holds, for each, the round and how many changes the world had then), so a monitor that
    starts again resumes the list where it stands: `fired` is that list. The last event fired is then
    the current one: resume() finishes what of it the previous monitor may not have done, and it is
    waited for to settle. The earlier ones settled under the previous monitor, whose records of them
    went with it."""

    def __init__(
        self, events: list[Event], *, fired: Sequence[dict[str, int]] = (), alive_wait: float = 60.0
    ) -> None:
        n = min(len(fired), len(events))
        self.pending = list(events[n:])
        self.next_index = n  # pending[0]'s index in the scenario's list
        self.records: list[dict[str, Any]] = []  # result.json's "events" (Event.record)
        self.current: _Fired | None = _Fired(n - 1, events[n - 1], fired[n - 1]["round"], []) if n else None
        self.floor = fired[n - 1]["round"] if n else 0  # convergence counts only rounds after the last event
        self._resume_from = fired[n - 1]["ops"] if n else None  # the world's changes when it fired
        self.alive_wait = alive_wait  # [s] for the agents of added robots to come up
        self._need_alive_until: float | None = None
        self._swap: tuple[int, bool] | None = None  # a rogue's id, and whether its agent was seen gone
        self._leaving: set[int] = set()  # the live agents the current event ends, not yet seen gone
        self._leaving_until = 0.0  # [s] loop time after which they are no longer waited for
        self._gone_round: int | None = None  # the round at which the last of them was seen gone
        self._loss: dict[str, Any] | None = None  # the world's loss setting last sent to agents
        self._loss_sent: set[int] = set()  # the robots it was sent to

    async def resume(self, hub: Hub, keys: Keys, view: SwarmView, now: float) -> list[int]:
        """For a monitor started again: finish the world's part of the event in flight, which the
        previous monitor may have died in the middle of (it was recorded before it fired). Its world
        changes since it fired are the truth's ops after the count recorded with it; those still
        missing are made now (a robot removed already is no error). Returns the ids of robots added."""
        at, self._resume_from = self._resume_from, None
        if at is None or self.current is None:
            return []
        event = self.current.event
        if isinstance(event, SetLoss):  # resend_loss gives it to the agents
            if view.truth.get("loss") != loss_setting(event):
                await keep_loss(hub, keys, event)
            return []
        missing = event.ops()[max(0, len(view.truth["ops"]) - at) :]
        added = await _world_ops(hub, keys, missing, tolerate_refusal=isinstance(event, RemoveRobots))
        if added:
            self.current = replace(self.current, added_ids=added)
            self._need_alive_until = now + self.alive_wait
        return added

    @property
    def done(self) -> bool:
        return self.current is None and not self.pending

    def settled_ok(self, view: SwarmView, now: float) -> bool:
        """Extra conditions for "settled" after an event: the agents it ended are seen gone; the added
        robots' agents are alive; a rogue's agent was seen gone, its liar is alive in its place and
        has reported. Each is waited for alive_wait seconds at most."""
        if self._leaving and now <= self._leaving_until:
            return False
        if self._need_alive_until is None:
            return True
        if (
            self._swap is None and len(view.live()) == len(view.world.robot_ids())
        ) or now > self._need_alive_until:
            self._need_alive_until = self._swap = None
            return True
        return False

    def follow(self, view: SwarmView) -> None:
        """Called on every look at the swarm: notes when the agents the current event ends are seen
        gone; follows a rogue's swap, its honest agent's token gone, then the liar's there and its
        first report in."""
        if self._leaving and not self._leaving.intersection(view.live()):
            # A kill takes its time to reach a process and end it; till then the swarm runs rounds
            # with it: how long the swarm took to heal counts from here, and so do quiet rounds.
            # (The swarm's round is its live robots' highest: the one that left may have been ahead.)
            self._leaving = set()
            self._gone_round = self.floor = max(self.floor, view.status()["round"])
        if self._swap is None:
            return
        rid, seen_gone = self._swap
        alive = rid in view.live()
        if not seen_gone and not alive:
            # Its last report stays quiet forever: without it, the swarm is settled only once the
            # liar has reported and its neighbours have had quiet rounds past its lie.
            view.forget(rid)
            self._swap = (rid, True)
        elif seen_gone and alive and rid in view.reports:
            # The liar's first report. Its neighbours stopped waiting for the robot when its agent
            # went, and hear the liar only once its first message reaches them, which on a busy host
            # can be rounds after the round it names (they do not wait for it): so nothing before the
            # swarm's round now counts, as after an event.
            self.floor = max(self.floor, view.status()["round"])
            self._swap = None

    def close_current(self, view: SwarmView, converged: bool, out: Path | None = None) -> None:
        if self.current is None:
            return
        from sim_world.result import follow_path

        scn = view.world.scenario
        live = set(view.live())
        hops = {i: r.node.next_hop for i, r in view.reports.items() if i in live}
        path = follow_path(hops, scn.start, scn.goal) if scn.start in live else []
        cost = view.reports[scn.start].node.cost if path else None
        fired = self.current.fired_round
        reports = view.reports
        routes = {
            i: (reports[i].node.cost, reports[i].node.next_hop)
            if i in live and i in reports
            else (None, None)
            for i in view.world.robot_ids()
        }
        self.records.append(
            self.current.event.record(
                fired_round=fired,
                gone_round=self._gone_round,
                added_ids=self.current.added_ids,
                reconverged_round=max(view.last_change(), fired),
                converged=converged,
                path=path,
                path_cost=cost,
                snapshot=snapshot_of(routes),
            )
        )
        index, self.current = self.current.index, None
        if out is not None:
            snapshot(view, out, f"event-{index}", converged)

    def due(self, view: SwarmView) -> bool:
        """May the next event fire now (the swarm has settled)?"""
        if not self.pending:
            return False
        at = self.pending[0].round
        return at is None or view.status()["round"] + 1 >= at

    async def fire_next(
        self, hub: Hub, keys: Keys, view: SwarmView, now: float, out: Path | None = None
    ) -> list[int]:
        if out is not None and self.next_index == 0:
            snapshot(view, out, "before", True)
        index, fired = self.next_index, view.status()["round"] + 1
        # Recorded before it fires: a monitor that dies in between and starts again does not fire it
        # twice (adding robots twice); at worst an event it cut short is not finished.
        await admin(hub, keys, "fired", {"index": index, "round": fired})
        event = self.pending.pop(0)
        self.next_index += 1
        if isinstance(event, SetLoss):
            self._loss, self._loss_sent = await keep_loss(hub, keys, event), set(view.live())
        added = await fire_event(hub, keys, event, view.live())
        if isinstance(event, Rogue):
            self._swap = (event.id, False)
        if added or isinstance(event, Rogue):
            self._need_alive_until = now + self.alive_wait
        self.current = _Fired(index, event, fired, added)
        self.floor = fired
        self._leaving = set(event.ends_agents()).intersection(view.live())
        self._leaving_until = now + self.alive_wait
        self._gone_round = None if self._leaving or not event.ends_agents() else fired
        return added

    def fired_event(self) -> Event:
        """The event fire_next fired last."""
        assert self.current is not None
        return self.current.event

    def resend_loss(self, hub: Hub, keys: Keys, view: SwarmView) -> None:
        """The world's loss setting (world/truth "loss") to every live agent that has not had it: a
        robot added or restarted after a set_loss event, or every robot once for a monitor that
        started after it."""
        setting = view.truth.get("loss")
        if setting is None:
            return
        if setting != self._loss:
            self._loss, self._loss_sent = setting, set()
        live = view.live()
        self._loss_sent.intersection_update(live)  # an agent that went and came back needs it again
        new = [rid for rid in live if rid not in self._loss_sent]
        if new:
            _control(hub, keys, new, **_loss_control(setting))
            self._loss_sent.update(new)


def snapshot(view: SwarmView, out: Path, name: str, converged: bool) -> None:
    """OUT/events/NAME.json: the whole result at this moment (before the first event, after each)."""
    import json

    from sim_world.result import write_atomically

    data = json.dumps(view.result(converged=converged, wall_s=0.0), indent=1).encode()
    write_atomically(out / "events" / f"{name}.json", lambda f: f.write(data))
