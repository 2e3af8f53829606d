"""Scenario events applied to the world model (the world-side half of fault injection)."""

from __future__ import annotations

from sim_world.world import World


def apply_to_world(world: World, event: dict) -> list[int]:
    """Change the world as `event` says; returns the ids of robots it added (else empty).

    set_loss is not a change of the world but of the links: the transport applies it.
    """
    action = event["action"]
    if action in ("close_door", "open_door"):
        world.set_door(event["door"], action == "close_door")
    elif action == "remove_robots":
        for rid in event["ids"]:
            if rid in world.poses():
                world.remove_robot(rid)
    elif action == "add_robots":
        return [world.add_robot(x, y, h) for x, y, h in event["robots"]]
    return []


def describe(event: dict) -> str:
    action = event["action"]
    if action in ("close_door", "open_door"):
        return f"{action.replace('_', ' ')} {event['door']}"
    if action == "remove_robots":
        return f"remove {len(event['ids'])} robots"
    if action == "add_robots":
        return f"add {len(event['robots'])} robots"
    return f"message loss {event['probability']:g}"
