"""Fault injection over Zenoh: the scenario's events fired by the monitor (EventRunner), by the firing
that `swarmpath inject` (deploy/observe/inject.py) shares.

World changes (doors, robots removed or added) go through the world service's admin requests; link
faults (message loss, extra delay) and kills go to the agents' control keys, where the process that
hosts the robot handles them (agent/run/agent.py `_on_control`, agent/run/process.py for `kill`).
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import msgpack

from agent.protocol.keys import Keys
from agent.zenoh.hub import Hub
from sim_world.events import (
    Event,
    Kill,
    RemoveRobots,
    Rogue,
    RogueStop,
    SetDelay,
    SetLoss,
    snapshot_of,
)
from sim_world.world_client import WorldRefused, admin

if TYPE_CHECKING:
    from pathlib import Path

    from deploy.observe.view import SwarmView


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
                # the round the judge counted its quiet rounds from: after the last change, and after
                # the agents it ended were seen gone (a look can see them gone a round or two after
                # their neighbours did, and after the last change their leaving brought)
                reconverged_round=max(view.last_change(), fired, self.floor),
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
    from sim_world.json_text import dumps_indented
    from sim_world.modes import private_dir
    from sim_world.result import write_atomically

    data = dumps_indented(view.result(converged=converged, wall_s=0.0))
    write_atomically(private_dir(out / "events") / f"{name}.json", lambda f: f.write(data))
