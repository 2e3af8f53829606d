"""The mission of an agent process: asked of the world service once at start, then followed.

The world service answers world/mission with the mission as it is now and puts it there again when it
changes: the object measured anew (an `object` event, docs/transport.md "The object changes"). Every
robot then reclassifies from its own readings with the new size and the tree re-forms; its route
state (sequence numbers, feasibility distances) goes on, so that no robot refuses another.
"""

from __future__ import annotations

import asyncio
import sys
from collections.abc import Callable
from dataclasses import replace

from agent.core.types import Mission
from agent.protocol.keys import Keys
from agent.protocol.messages import MessageError, decode_mission
from agent.zenoh.hub import Hub
from agent.zenoh.world_sensors import ask_world


async def fetch_mission(hub: Hub, keys: Keys, timeout: float = 30.0) -> Mission:
    """The mission, asked of the world service (waiting for it to come up, for `timeout` seconds;
    a world too busy to answer one query in time is asked again, not given up on)."""
    try:
        async with asyncio.timeout(timeout):
            while True:
                for payload in await ask_world(hub, keys, keys.mission, 5.0):
                    try:
                        return decode_mission(payload)
                    except MessageError as exc:
                        print(f"agent: ignoring a bad mission: {exc}", file=sys.stderr)
                # No answer at once although the world's token is up (its queryables' routes are not
                # yet), or a bad mission: pause, or this loop would spin until the deadline.
                await asyncio.sleep(0.2)
    except TimeoutError:
        pass
    raise TimeoutError(f"no world service answered on {keys.mission}")


def follow_mission(hub: Hub, keys: Keys, mission: Mission, take: Callable[[Mission], None]) -> None:
    """Give `take` every mission the world service puts that differs from the one held in the
    object's size only (another goal, cost model or rule would be another swarm's: ignored)."""
    held = [mission]

    def on_mission(payload: bytes) -> None:
        try:
            new = decode_mission(payload)
        except MessageError as exc:
            print(f"agent: ignoring a bad mission: {exc}", file=sys.stderr)
            return
        if new != held[0] and replace(new, obj=held[0].obj) == held[0]:
            held[0] = new
            take(new)

    hub.subscribe(keys.mission, on_mission)
