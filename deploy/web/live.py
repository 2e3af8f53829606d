"""The view of a running swarm: an observer like the monitor (deploy/observe/view.py SwarmView), whose
changes go to the page at most ~10 times a second, and whose controls go through the admin path of
`swarmpath inject` (deploy/observe/faults.py fire_event) over this view's own session, so with its
credentials.

    page control                         the same from the command line
    door NAME close|open                 swarmpath inject ... door NAME close|open
    kill (a robot clicked)               swarmpath inject ... kill ID
    add (a point clicked)                swarmpath inject ... add X Y HEADING   (+ swarmpath agent --id N)
    loss P                               swarmpath inject ... loss P

A robot the page adds gets an agent process from this view (one robot, the view's connection flags),
since nobody else would start one; it ends with the view.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
from collections.abc import Awaitable, Callable
from typing import Any

import zenoh

from agent.lifecycle import stop_event
from agent.protocol.keys import Keys
from agent.protocol.messages import MessageError
from agent.zenoh.hub import Hub
from deploy.observe.faults import fire_event, keep_loss
from deploy.observe.timeline import Tracker, status_of
from deploy.observe.view import SwarmView, watch
from deploy.web.scene import Scene
from deploy.web.server import ControlError, open_server
from sim_world import world_client
from sim_world.events import AddRobots, CloseDoor, Event, Kill, OpenDoor, SetLoss
from sim_world.world_client import WorldRefused

PUSH_INTERVAL = 0.1  # [s] between two pushes to the page: ten a second at most
WORK_SHARE = 4.0  # sleep this many times the work of a tick: the view takes at most a fifth of a core


class LiveSwarm:
    """The feed of a running swarm for deploy/web/server.py."""

    mode = "live"

    def __init__(
        self, hub: Hub, keys: Keys, view: SwarmView, spawn: Callable[[list[int]], Awaitable[str]]
    ) -> None:
        self.hub, self.keys, self.view = hub, keys, view
        self.spawn = spawn  # starts agents for robots the page added
        self.scene = Scene(view.world)
        self.scene.shortest()  # now, before the swarm starts
        self.tracker = Tracker()
        self._ops = len(view.truth["ops"])
        self._world_version = view.world.version

    def scene_for(self, client: dict[str, Any]) -> Scene:
        return self.scene

    def opening(self, client: dict[str, Any]) -> list[dict[str, Any]]:
        return [
            {"type": "hello", "mode": self.mode},
            self.scene.world_message(),
            self.scene.update_message([], None, full=True),
        ]

    def on_message(self, client: dict[str, Any], msg: dict[str, Any]) -> list[dict[str, Any]]:
        return []

    def tick(self) -> list[dict[str, Any]]:
        """What changed since the last tick, as messages for every client (none if nothing did)."""
        out: list[dict[str, Any]] = []
        ops = self.view.truth["ops"][self._ops :]
        self._ops = len(self.view.truth["ops"])
        self.scene.world = self.view.world
        if ops:
            self.scene.ops_done(ops)
        if self.view.world.version != self._world_version:
            self._world_version = self.view.world.version
            out.append(self.scene.world_message())
        rows, dead = self.tracker.changes(self.view)
        figures = status_of(self.view)
        moved = self.view.object is not self.scene.object
        self.scene.object = self.view.object
        if rows or dead is not None or ops or moved or figures != self.scene.figures:
            taken = self.scene.take(rows, dead, figures)
            out.append(self.scene.update_message(taken, dead))
        return out

    async def control(self, cmd: dict[str, Any]) -> str:
        event, text = self._event(cmd)
        try:
            if isinstance(event, SetLoss):  # the swarm's setting, as `inject loss P` without --ids
                await keep_loss(self.hub, self.keys, event)
            added = await fire_event(self.hub, self.keys, event, self.view.live())
        except (WorldRefused, TimeoutError, zenoh.ZError) as exc:
            raise ControlError(str(exc)) from None
        if added:
            started = await self.spawn(added)
            text += f": robot {', '.join(map(str, added))}, {started}"
        if isinstance(event, Kill | SetLoss):  # a change of the world is noted when the world says it
            self.scene.note(self.scene.figures.get("round", -1), "fired", text)
        return text

    def _event(self, cmd: dict[str, Any]) -> tuple[Event, str]:
        """The event of one control of the page, checked here as the command line's parser checks it."""
        action = cmd.get("action")
        world = self.view.world
        if action == "door":
            name, closed = cmd.get("name"), cmd.get("closed")
            if name not in world.door_names() or not isinstance(closed, bool):
                raise ControlError(f"door: no door {name!r}, or closed is not true/false")
            return (
                CloseDoor(name) if closed else OpenDoor(name)
            ), f"door {name} {'closed' if closed else 'opened'}"
        if action == "kill":
            rid = cmd.get("id")
            if type(rid) is not int or rid not in set(self.view.live()):
                raise ControlError(f"kill: no live robot {rid!r}")
            return Kill((rid,)), f"robot {rid} killed"
        if action == "add":
            x, y, heading = (_number(cmd.get(k, 0.0)) for k in ("x", "y", "heading"))
            xmin, ymin, xmax, ymax = world.bounds
            if x is None or y is None or heading is None or not (xmin <= x <= xmax and ymin <= y <= ymax):
                raise ControlError("add: x, y in the world's bounds [m] and a heading [rad]")
            return AddRobots(((x, y, heading),)), f"robot added at ({x:.2f}, {y:.2f})"
        if action == "loss":
            p = _number(cmd.get("probability"))
            if p is None or not 0.0 <= p <= 1.0:
                raise ControlError("loss: a probability in [0, 1]")
            return SetLoss(p), f"message loss {p:g} on every robot"
        raise ControlError(f"unknown control {action!r} (door, kill, add, loss)")


def _number(v: Any) -> float | None:
    """v as a float if it is a finite JSON number (not a bool), else None."""
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    return float(v) if ok else None


async def run_live(
    conf: zenoh.Config,
    keys: Keys,
    *,
    host: str,
    port: int,
    agent_argv: Callable[[list[int]], list[str]] | None,
    stdin_eof_exit: bool = False,
    world_wait: float = 30.0,
) -> int:
    """Serve the view of the swarm reached through `conf` until SIGINT/SIGTERM (or stdin's EOF).
    `agent_argv(ids)`: the command line of an agent process for robots the page adds (None: there
    is none to start)."""
    from deploy.launch.supervisor import Supervisor

    loop = asyncio.get_running_loop()
    stop = stop_event(stdin_eof_exit=stdin_eof_exit)
    with zenoh.open(conf) as session:
        hub = Hub(session, loop)
        try:
            async with Supervisor(None) as sup:
                await world_client.wait_world(hub, keys, world_wait)
                view = SwarmView(await world_client.truth(hub, keys))
                wake, refresh = asyncio.Event(), asyncio.Event()
                watch(hub, keys, view, wake, refresh)

                async def spawn(ids: list[int]) -> str:
                    if agent_argv is None:
                        return "no agent: this run has no credentials for a robot it did not plan"
                    child = await sup.spawn(f"agents-{ids[0]}", agent_argv(ids))
                    sup.watch_ready(child, world_wait)  # the supervisor owns the wait and the child
                    return "its agent started"

                feed = LiveSwarm(hub, keys, view, spawn)
                async with open_server(feed, host, port) as server:
                    print(f"ready view {server.url}", flush=True)
                    while not stop.is_set():
                        t = loop.time()
                        if refresh.is_set():
                            refresh.clear()
                            with contextlib.suppress(TimeoutError, WorldRefused, MessageError):
                                view.set_truth(await world_client.truth(hub, keys, timeout=5.0))
                        await server.publish(feed.tick())
                        await asyncio.sleep(max(PUSH_INTERVAL, WORK_SHARE * (loop.time() - t)))
                        wake.clear()
                        with contextlib.suppress(TimeoutError):
                            async with asyncio.timeout(0.5):
                                await wake.wait()
            return 0
        finally:
            hub.close()
