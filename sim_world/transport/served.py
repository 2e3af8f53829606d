"""The carried object and the robots' motion in the world service (docs/transport.md, "Robots make way"
over Zenoh): the object's record as the readings see it, and the robots' actuator requests.

- carried_of: the monitor's carrier tells the world the object's pose and the sweep of its coming
  rounds (world/admin/object with "sweep" and "rounds"); the world puts it into the readings of the
  robots near it (World.set_carried), and pushes their changed readings as after any change. A record
  without a sweep (a carrier whose robots do not make way), or of an object set down, leaves the
  readings without it.
- Moves: a request on actuator/<id> is robot id's (the routers' access control lets only its own agent
  process put that key) and becomes the world's `move` op, journaled and pushed like any change. The
  goal is in the robot's own frame as it stood when it sensed the reading the request names (its
  `sv`): a request on a reading older than the robot's last move (its frame has moved since), or
  newer than the world, is refused and counted.
"""

from __future__ import annotations

from collections import Counter
from typing import Any

import msgpack

from agent.core.fields import MessageError
from agent.protocol.keys import robot_id
from agent.protocol.notice import decode_move
from sim_world.carried_view import CarriedObject
from sim_world.transport.stepper import Status
from sim_world.world import World

SET_DOWN = (Status.ARRIVED.value, Status.STOPPED.value)


def carried_of(world: World, record: dict[str, Any] | None) -> CarriedObject | None:
    """The object as the robots' readings see it after its record (None: not in the readings)."""
    if record is None or "sweep" not in record or record["status"] in SET_DOWN:
        return None
    x, y, t = record["pose"]
    sweep = tuple((float(p[0]), float(p[1]), float(p[2])) for p in record["sweep"])
    return CarriedObject(world.scenario.obj, (x, y, t), sweep, int(record["rounds"]))


class Moves:
    """The robots' actuator requests, as the world service takes them."""

    def __init__(self) -> None:
        self.moved_at: dict[int, int] = {}  # robot -> the world version its last move made
        self.refused: Counter[str] = Counter()  # by reason: "key", "payload", "stale", "ahead"

    def request(self, key: str, payload: bytes, version: int) -> dict[str, Any] | None:
        """The `move` arguments of a request that came on `key` (version: the world's now), or None."""
        try:
            rid = robot_id(key)
        except ValueError:
            self.refused["key"] += 1
            return None
        try:
            x, y, heading, sv = decode_move(msgpack.unpackb(payload, raw=False))
        except (MessageError, ValueError, TypeError, msgpack.UnpackException):
            self.refused["payload"] += 1
            return None
        if sv < self.moved_at.get(rid, 0):
            self.refused["stale"] += 1
            return None
        if sv > version:
            self.refused["ahead"] += 1
            return None
        return {"id": rid, "x": x, "y": y, "heading": heading}

    def made(self, rid: int, version: int) -> None:
        self.moved_at[rid] = version
