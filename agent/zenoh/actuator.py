"""The Actuator binding of the world service (agent/interfaces.py Actuator): a robot asks to be taken to
a goal pose in its own frame by a put on its own actuator/<id> (the routers' access control lets only
its process put it), naming the world version of the reading it planned on; the world service moves
it there, journaled like any change (sim_world/transport/served.py). Later readings show where it got.
"""

from __future__ import annotations

from collections.abc import Callable

from agent.protocol.keys import Keys
from agent.protocol.messages import pack
from agent.protocol.notice import move_request
from agent.zenoh.hub import Hub
from agent.zenoh.world_sensors import BulkWorldSensors, WorldServiceSensors


class WorldActuator:
    """Robot rid's motion through the world service; `version()` is the world version of its reading."""

    def __init__(self, hub: Hub, keys: Keys, rid: int, version: Callable[[], int | None]) -> None:
        self.hub = hub
        self.key = keys.actuator(rid)
        self.version = version

    def move_to(self, x: float, y: float, heading: float) -> None:
        sv = self.version()
        if sv is not None:  # no reading from the world yet: nothing to move by
            self.hub.session.put(self.key, pack(move_request(x, y, heading, sv)))


def actuator_of(hub: Hub, keys: Keys, sensors: object, rid: int) -> WorldActuator | None:
    """Robot rid's actuator when its sensors are the world service's (a replay, ROS topics: None)."""
    if not isinstance(sensors, WorldServiceSensors):
        return None
    return WorldActuator(hub, keys, rid, lambda: sensors.version)


def actuators_of(hub: Hub, keys: Keys, sensors: object) -> Callable[[int], WorldActuator] | None:
    """The actuators of a packed process's robots when its sensors are the world service's."""
    if not isinstance(sensors, BulkWorldSensors):
        return None
    versions = sensors.versions
    return lambda rid: WorldActuator(hub, keys, rid, lambda: versions.get(rid))
