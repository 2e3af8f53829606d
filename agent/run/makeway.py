"""A robot's part while the carried object comes (docs/transport.md, "Robots make way"), for both
runtimes (agent/run/agent.py, agent/run/packed/loop.py): it plans on its reading without the object's
returns (agent/core/makeway.py plan_reading), and when the object's coming sweep covers its place it
asks its actuator to take it where its own reading says is free (where_to). One request per reading:
the next one comes with the reading from where it got to."""

from __future__ import annotations

from collections.abc import Callable

from agent.core.types import SensorReading
from agent.interfaces import Actuator


class MakingWay:
    """The robots of a process: `actuator(rid)` is robot rid's (None: robots that do not move)."""

    def __init__(self, actuator: Callable[[int], Actuator] | None) -> None:
        self._actuator = actuator
        self._actuators: dict[int, Actuator] = {}
        self.moves = 0  # requests made

    def planned(self, rid: int, reading: SensorReading) -> SensorReading:
        """The reading robot rid plans on; asks to move first if the object's sweep covers it (call once
        per new reading)."""
        if reading.carried is None:
            return reading
        # here, not at the top: numpy comes with it, and the fork server of one-robot processes must
        # not start the threads its import starts (agent/run/forkserver.py)
        from agent.core.makeway import plan_reading, where_to

        if self._actuator is not None:
            goal = where_to(reading)
            if goal is not None:
                act = self._actuators.get(rid)
                if act is None:
                    act = self._actuators[rid] = self._actuator(rid)
                act.move_to(goal[0], goal[1], 0.0)
                self.moves += 1
        return plan_reading(reading)
