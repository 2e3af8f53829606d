"""The object carried in a Zenoh run (`swarmpath run --carry`, the monitor's --carry): the monitor,
which already reads every robot's report, knows the swarm's rounds and judges when it has settled,
steps the object (sim_world/transport/carried.py Carrying, on the monitor's copy of the world's ground
truth) once per round of the swarm, and tells the world service each new pose and state
(world/admin/object), which owns it from then on: it keeps and journals it and gives it in world/truth.

The swarm's round is its slowest live robot's (the round every robot has reached); the object takes
every round the swarm ran since its last step, one at a time.

Robots make way (the transport's make_way, docs/transport.md): the carrier runs the look-ahead on its
copy of the world and sends the sweep with each pose; the world puts the object into the readings of
the robots near it, and they ask it to move them (actuator/<id>). The object then takes at most
MAKE_WAY_ROUNDS_A_TICK rounds a look, so that every robot it reaches heard of it some looks before;
the robots' moves come back as the world's `move` ops, counted in the result. The object goes over
a robot's place only once the robot had time to hear and leave (deploy/observe/heeding.py).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np

from agent.core.makeway import MARGIN
from agent.protocol.keys import Keys
from agent.zenoh.hub import Hub
from deploy.observe.heeding import Heeding, covered
from deploy.observe.view import SwarmView
from sim_world import world_client
from sim_world.transport.carried import AHEAD_ROUNDS, Carrying, planned_poses
from sim_world.transport.spec import TransportSpec

MAX_ROUNDS_A_TICK = 200  # rounds taken in one look at most: a monitor long away catches up over a few
# ... while robots make way: half the look-ahead, so that a robot the object reaches in a look was told
# of it at the look before, and had the time between the two to move
MAKE_WAY_ROUNDS_A_TICK = AHEAD_ROUNDS // 2


class ViewReports(Mapping[int, Any]):
    """The view's latest report of each robot, as its model's node gave it (SwarmView.plan_reports,
    robot by robot: a guide asks about a few robots a round, not the whole swarm)."""

    def __init__(self, view: SwarmView) -> None:
        self.view = view

    def __getitem__(self, rid: int) -> Any:
        r = self.view.reports[rid]
        return r.node if r.plan is None else r.plan

    def __iter__(self) -> Iterator[int]:
        return iter(list(self.view.reports))

    def __len__(self) -> int:
        return len(self.view.reports)


class Carrier:
    def __init__(self, view: SwarmView, spec: TransportSpec) -> None:
        self.view = view
        self.spec = spec
        self.carrying = Carrying(view.world, ViewReports(view), spec)
        self._round = -1  # the last round the object took
        self._ops_seen = len(view.truth["ops"])  # the world's ops before the transport: no one made way
        self.moved = False  # did the object move (or change its state) in the last tick?
        self.heeding = Heeding()  # the robots told of the coming sweep, and when

    @property
    def done(self) -> bool:
        return self.carrying.done

    def swarm_round(self) -> int:
        view = self.view
        rounds = [view.reports[i].round for i in view.live() if i in view.reports]
        return min(rounds, default=-1)

    def tick(self, settled: bool, clock: float) -> dict[str, Any] | None:
        """Step the object through the rounds the swarm ran since the last tick; the record to tell the
        world (None: nothing moved). clock [s]: the monitor's, for the robots' time to make way."""
        now = self.swarm_round()
        c = self.carrying
        before = None if c.state is None else (c.state.pose, c.state.status)
        self.moved = False
        if c.state is None:
            begin = self.spec.start_round
            if (begin is not None and now >= begin) or (begin is None and settled):
                c.begin(now, planned_poses(self.view.world, ViewReports(self.view)))
                self._round = now
                self.moved = True
                self._told(clock)
                return self.record()
            return None
        if c.done or now <= self._round:
            return None
        self._count_moves()
        most = MAKE_WAY_ROUNDS_A_TICK if self.spec.make_way else MAX_ROUNDS_A_TICK
        if self.spec.make_way:
            places = self.view.world.poses()
            obj = self.view.world.scenario.obj
            ahead = covered(c.coming(min(most, now - self._round)), places, obj, 0.0)
            if self.heeding.holds(ahead, places, clock):  # robots on their way out, or not told yet
                self._told(clock)  # those that moved are told again where they are now
                return None
        for r in range(self._round + 1, min(now, self._round + most) + 1):
            c.step(r, settled=settled)
            self._round = r
            if c.done:
                break
        c.check_places()
        assert c.state is not None
        self.moved = (c.state.pose, c.state.status) != before
        self._told(clock)
        return self.record()

    def _told(self, clock: float) -> None:
        """The robots the coming sweep (told with this record) covers, as they decide to move."""
        carried = self.carrying.world.carried
        if self.spec.make_way and carried is not None:
            poses = np.array([carried.pose, *carried.sweep], dtype=float)
            places = self.view.world.poses()
            self.heeding.tell(covered(poses, places, carried.obj, MARGIN), places, clock)

    def _count_moves(self) -> None:
        """The robots' moves the world made since the last look (its `move` ops), for the result."""
        ops = self.view.truth["ops"]
        for op in ops[self._ops_seen :]:
            if op.get("op") == "move":
                self.carrying.made_way(op["id"], math.hypot(op["x"], op["y"]), op)
        self._ops_seen = len(ops)

    def record(self) -> dict[str, Any]:
        s = self.carrying.state
        assert s is not None
        x, y, theta = s.pose
        out = {"round": self._round, "pose": [x, y, theta], "status": s.status.value}
        carried = self.carrying.world.carried
        if self.spec.make_way:  # the coming sweep, for the readings (none: the object set down)
            sweep = [] if carried is None else [list(p) for p in carried.sweep]
            out |= {"sweep": sweep, "rounds": AHEAD_ROUNDS}
        return out | ({"reason": s.reason} if s.reason else {})


async def tell_world(hub: Hub, keys: Keys, record: dict[str, Any]) -> None:
    await world_client.admin(hub, keys, "object", record)
