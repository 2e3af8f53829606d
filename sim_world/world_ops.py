"""The world's operations: the op records ({"op": "door" | "add" | "remove" | "move" | "object_size",
...}, docs/protocol.md) through which the world service changes its world, and apply_op, the one place
a World is changed by them, for the service, for the observers that replay its records and for the
in-memory runners (the events of sim_world/events.py make their changes as these records).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Protocol

from agent.core.types import ObjectSpec
from sim_world.checks import Pose


class WorldOps(Protocol):
    """What apply_op and the events' apply use of a world: sim_world/world.py's World has it (events do
    not import World, as the world's scenario imports the events)."""

    def poses(self) -> Mapping[int, Pose]: ...

    def add_robot(self, x: float, y: float, heading: float) -> int: ...

    def remove_robot(self, rid: int) -> None: ...

    def set_door(self, name: str, closed: bool) -> None: ...

    def move_robot(self, rid: int, x: float, y: float, heading: float) -> None: ...

    def set_object(self, obj: ObjectSpec) -> None: ...


class OpError(ValueError):
    """An op record that is malformed, or that the world refuses (an unknown door or robot, a bad pose)."""


_OP_FIELDS: dict[str, dict[str, type]] = {
    "door": {"name": str, "closed": bool},
    "add": {"x": float, "y": float, "heading": float},
    "remove": {"id": int},
    # a robot taken to a goal pose of its own frame (an Actuator's request: x ahead, heading turned)
    "move": {"id": int, "x": float, "y": float, "heading": float},
    # the object measured anew (sim_world/events.py ObjectChange): the mission's size from then on
    "object_size": {"length": float, "width": float},
}
OPS = tuple(_OP_FIELDS)


def op_record(kind: str, args: Mapping[str, Any]) -> dict[str, Any]:
    """The record of world operation `kind` (one of OPS) from a request's arguments; others are dropped."""
    return {"op": kind, **{k: args[k] for k in _OP_FIELDS[kind] if k in args}}


def apply_op(world: WorldOps, op: Mapping[str, Any]) -> dict[str, Any]:
    """Apply one op record to a world; the answer is {"id": new id} for "add", else empty."""
    kind = op.get("op")
    fields = _OP_FIELDS.get(kind) if isinstance(kind, str) else None
    if fields is None:
        raise OpError(f"unknown operation {kind!r} ({', '.join(OPS)})")
    for name, typ in fields.items():
        value = op.get(name)
        ok = isinstance(value, (int, float)) if typ is float else isinstance(value, typ)
        if not ok or (typ is not bool and isinstance(value, bool)):
            raise OpError(f"{kind}: field {name!r} must be a {typ.__name__}, got {value!r}")
    try:
        if kind == "door":
            world.set_door(op["name"], op["closed"])
            return {}
        if kind == "add":
            return {"id": world.add_robot(op["x"], op["y"], op["heading"])}
        if kind == "move":
            pose = world.poses().get(op["id"])
            if pose is None:
                raise KeyError(f"no live robot with id {op['id']!r}")
            world.move_robot(op["id"], *moved(pose, op["x"], op["y"], op["heading"]))
            return {}
        if kind == "object_size":
            world.set_object(object_size(float(op["length"]), float(op["width"])))
            return {}
        world.remove_robot(op["id"])
        return {}
    except (KeyError, ValueError) as exc:
        raise OpError(str(exc.args[0]) if exc.args else repr(exc)) from None


def object_size(length: float, width: float) -> ObjectSpec:
    """The object of an object_size record; ValueError unless finite, positive and length >= width (the
    scenario's own rule for its object)."""
    if not (math.isfinite(length) and math.isfinite(width) and length > 0 and width > 0):
        raise ValueError(f"object_size: length and width must be positive, got {length:g} x {width:g}")
    if length < width:
        raise ValueError(f"object_size: length must be >= width, got {length:g} x {width:g}")
    return ObjectSpec(length, width)


def moved(pose: Pose, x: float, y: float, heading: float) -> Pose:
    """The global pose a robot at `pose` reaches at (x, y, heading) of its own frame."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return (pose[0] + c * x - s * y, pose[1] + s * x + c * y, pose[2] + heading)
