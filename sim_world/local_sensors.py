"""A sensors binding that reads an in-process World: for tests and in-memory runs of the asyncio agents."""

from __future__ import annotations

from collections.abc import Callable

from agent.core.types import SensorReading
from sim_world.world import World


class _Readings:
    """Every robot's reading of one world version, computed once for all the robots' bindings."""

    def __init__(self, world: World) -> None:
        self.world = world
        self.version = -1
        self.readings: dict[int, SensorReading] = {}

    def get(self, rid: int) -> SensorReading | None:
        if self.version != self.world.version:
            self.readings = self.world.sense_all()
            self.version = self.world.version
        return self.readings.get(rid)


_shared: dict[int, _Readings] = {}


class WorldSensors:
    def __init__(self, world: World, rid: int) -> None:
        self.world = world
        self.rid = rid
        shared = _shared.get(id(world))
        if shared is None or shared.world is not world:
            shared = _shared[id(world)] = _Readings(world)
        self._all = shared
        self.version: int | None = world.version

    async def wait_ready(self) -> None:
        return None

    def reading(self, round_no: int) -> SensorReading | None:
        return self._all.get(self.rid)  # None: removed from the world

    def bind(self, on_change: Callable[[], None]) -> None:
        """Nothing to tell: the in-memory runs of the asyncio agents do not change their world."""

    def close(self) -> None:
        pass
