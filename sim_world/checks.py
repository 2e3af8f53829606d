"""The scenario format's field checks: ScenarioError, and one check per kind of value.

Each check takes the value and its field path and returns the normalized value, or raises ScenarioError
naming the path and what was expected. sim_world/scenario.py and sim_world/events.py build the format
from them. The limits of the format are here too, in one place.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping
from typing import Any, Literal, TypeVar

import numpy as np

from agent import flags
from agent.core import limits
from agent.core.fields import FieldError, number_field
from sim_world.fields import Checks, FieldPathError, describe

Point = tuple[float, float]
Pose = tuple[float, float, float]
Bounds = tuple[float, float, float, float]  # xmin, ymin, xmax, ymax [m]

_T = TypeVar("_T")

# --- limits -----------------------------------------------------------------------------------------------
# What a scenario may ask for, generous for real use and small enough that nothing downstream overflows,
# hangs or runs out of memory (docs/scenario-format.md, "Limits", lists them).

MAX_FILE_BYTES = 64 * 1024 * 1024  # a scenario file
MAX_NESTING = 16  # lists and objects inside each other; the format itself needs 5
MAX_NAME_LENGTH = 200  # [characters] the scenario's and the doors' names
MAX_ROBOTS = flags.MAX_ROBOTS  # at the start, and every robot id ever used; the agents' --ids share it
MAX_COORDINATE = 1e6  # [m] |x|, |y| of bounds, vertices and robots; |heading| [rad]
MAX_DISTANCE = limits.MAX_DISTANCE  # [m] comm_range, the object's length and width, min_separation
MAX_COST_FACTOR = limits.MAX_COST_FACTOR  # alpha, force, torque: no path then costs more than limits.MAX_COST
MAX_POLYGONS = 10_000  # obstacles; also doors
MAX_VERTICES = 10_000  # per polygon
MAX_EVENTS = 10_000
MAX_LINKS = 5_000_000  # pairs of robots within comm_range: the world keeps a sight line for each
MAX_ROUND = 10_000  # an event's round: the memory runner steps every round up to it, idle or not


class ScenarioError(FieldPathError):
    """A scenario that does not follow the format; the message starts with the field path."""


_CHECKS = Checks(ScenarioError, "an object")
object_with = _CHECKS.mapping_with
boolean = _CHECKS.boolean
integer = _CHECKS.integer


def is_number(value: Any) -> bool:
    # bool is a subclass of int, but true/false in a coordinate is always a mistake
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def number(value: Any, path: str, at_most: float | None = None) -> float:
    """A finite number; with `at_most`, |value| <= at_most."""
    return _number(value, path, "any", at_most)


def positive(value: Any, path: str, at_most: float | None = None) -> float:
    return _number(value, path, "positive", at_most)


def non_negative(value: Any, path: str, at_most: float | None = None) -> float:
    return _number(value, path, "non-negative", at_most)


def _number(
    value: Any, path: str, sign: Literal["any", "positive", "non-negative"], at_most: float | None
) -> float:
    try:
        x = number_field(value, "", sign)
    except FieldError as e:
        raise ScenarioError(path, f"expected {e.expected}, got {describe(value)}") from None
    if at_most is not None and abs(x) > at_most:
        bound = f"|x| <= {at_most:g}" if sign == "any" else f"at most {at_most:g}"
        raise ScenarioError(path, f"expected a number {bound}, got {x:g}")
    return x


def natural(value: Any, path: str, hi: int | None = None) -> int:
    return integer(value, path, 0, hi)


def string(value: Any, path: str) -> str:
    return _CHECKS.string(value, path, MAX_NAME_LENGTH)


def list_of(value: Any, path: str, what: str, max_length: int | None = None) -> list[Any]:
    return _CHECKS.list_of(value, path, what, max_length)


def coordinate(value: Any, path: str) -> float:
    return number(value, path, MAX_COORDINATE)


def point(value: Any, path: str) -> Point:
    if not isinstance(value, list) or len(value) != 2 or not all(is_number(v) for v in value):
        raise ScenarioError(path, f"expected [x, y] of 2 numbers, got {describe(value)}")
    return (coordinate(value[0], f"{path}[0]"), coordinate(value[1], f"{path}[1]"))


def pose(value: Any, path: str) -> Pose:
    if not isinstance(value, list) or len(value) != 3 or not all(is_number(v) for v in value):
        raise ScenarioError(path, f"expected [x, y, heading] of 3 numbers, got {describe(value)}")
    return (
        coordinate(value[0], f"{path}[0]"),
        coordinate(value[1], f"{path}[1]"),
        coordinate(value[2], f"{path}[2]"),
    )


def strictly_inside(p: Pose | Point, bounds: Bounds) -> bool:
    xmin, ymin, xmax, ymax = bounds
    return xmin < p[0] < xmax and ymin < p[1] < ymax


def poses_inside(value: list[Any], path: str, bounds: Bounds | None) -> tuple[Pose, ...]:
    """[x, y, heading] poses, each strictly inside `bounds` (None: not checked)."""
    rows = list_of(value, path, "[x, y, heading]", MAX_ROBOTS)
    plain = plain_poses(rows, bounds)
    return plain if plain is not None else poses_one_by_one(rows, path, bounds)


def plain_poses(rows: list[Any], bounds: Bounds | None) -> tuple[Pose, ...] | None:
    """poses_one_by_one's poses, all at once, where every row is a list of three ints or floats that it
    accepts; None where any row is not (then it says which and why). 100,000 robots are read in a
    fraction of the time, in the launcher and again in the world service."""
    if not all(type(r) is list and len(r) == 3 for r in rows):
        return None
    if not set(map(type, itertools.chain.from_iterable(rows))) <= {int, float}:  # a bool is neither
        return None
    try:
        xyh = np.array(rows, dtype=np.float64).reshape(-1, 3)
    except OverflowError:  # an integer past float's range
        return None
    if not (np.isfinite(xyh).all() and (np.abs(xyh) <= MAX_COORDINATE).all()):
        return None
    if bounds is not None:
        xmin, ymin, xmax, ymax = bounds
        x, y = xyh[:, 0], xyh[:, 1]
        if not ((xmin < x) & (x < xmax) & (ymin < y) & (y < ymax)).all():
            return None
    return tuple((x, y, h) for x, y, h in xyh.tolist())


def poses_one_by_one(rows: list[Any], path: str, bounds: Bounds | None) -> tuple[Pose, ...]:
    """Each row checked as a pose strictly inside `bounds`: the first the format refuses is named."""
    poses = []
    for k, item in enumerate(rows):
        p = pose(item, f"{path}[{k}]")
        if bounds is not None and not strictly_inside(p, bounds):
            raise ScenarioError(
                f"{path}[{k}]",
                f"robot at ({p[0]:g}, {p[1]:g}) is not strictly inside bounds {list(bounds)}",
            )
        poses.append(p)
    return tuple(poses)


def read_map(read: Callable[[Mapping[str, Any]], _T], value: dict[str, Any], path: str) -> _T:
    """A map form of agent/protocol/messages.py (object, cost) read by its own reader, errors as ScenarioError."""
    try:
        return read(value)
    except FieldError as e:
        got = e.got if e.got is not None else describe(e.value)
        raise ScenarioError(
            f"{path}.{e.field}" if e.field else path, f"expected {e.expected}, got {got}"
        ) from None
