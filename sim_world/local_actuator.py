"""An actuator binding (agent/interfaces.py Actuator) that moves a robot of an in-process World: for the
in-memory runs. The request becomes the world's `move` op record (sim_world/events.py), which a runner
keeps with its other changes, as the world service journals it."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from sim_world.world import World
from sim_world.world_ops import apply_op, op_record


class WorldActuator:
    """Robot rid's motion in `world`; each move's op record goes to `record`."""

    def __init__(self, world: World, rid: int, record: Callable[[dict[str, Any]], None]) -> None:
        self.world = world
        self.rid = rid
        self.record = record

    def move_to(self, x: float, y: float, heading: float) -> None:
        op = op_record("move", {"id": self.rid, "x": x, "y": y, "heading": heading})
        apply_op(self.world, op)
        self.record(op)
