"""The scenario format's field checks: ScenarioError, and one check per kind of value.

Each check takes the value and its field path and returns the normalized value, or raises ScenarioError
naming the path and what was expected. sim_world/scenario.py and sim_world/events.py build the format
from them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, Literal, TypeVar

from agent.messages import FieldError, number_field
from sim_world.fields import check_keys, describe

Point = tuple[float, float]
Pose = tuple[float, float, float]
Bounds = tuple[float, float, float, float]  # xmin, ymin, xmax, ymax [m]

_T = TypeVar("_T")


class ScenarioError(ValueError):
    """A scenario that does not follow the format; the message starts with the field path."""

    def __init__(self, path: str, message: str | None = None) -> None:
        if message is None:  # ScenarioError("whole message") also works
            path, message = "", path
        super().__init__(f"{path}: {message}" if path else message)
        self.path = path  # e.g. "robots[3]"; "" when the problem is the whole document
        self.detail = message


def is_number(value: Any) -> bool:
    # bool is a subclass of int, but true/false in a coordinate is always a mistake
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def number(value: Any, path: str) -> float:
    return _number(value, path, "any")


def positive(value: Any, path: str) -> float:
    return _number(value, path, "positive")


def non_negative(value: Any, path: str) -> float:
    return _number(value, path, "non-negative")


def _number(value: Any, path: str, sign: Literal["any", "positive", "non-negative"]) -> float:
    try:
        return number_field(value, "", sign)
    except FieldError as e:
        raise ScenarioError(path, f"expected {e.expected}, got {describe(value)}") from None


def integer(value: Any, path: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ScenarioError(path, f"expected an integer, got {describe(value)}")
    return value


def natural(value: Any, path: str) -> int:
    n = integer(value, path)
    if n < 0:
        raise ScenarioError(path, f"expected an integer >= 0, got {n}")
    return n


def string(value: Any, path: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise ScenarioError(path, f"expected a non-empty string, got {describe(value)}")
    return value


def list_of(value: Any, path: str, what: str) -> list[Any]:
    if not isinstance(value, list):
        raise ScenarioError(path, f"expected a list of {what}, got {describe(value)}")
    return value


def object_with(value: Any, path: str, allowed: set[str], required: set[str]) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ScenarioError(path, f"expected an object, got {describe(value)}")
    check_keys(value, path, allowed, required, ScenarioError)
    return value


def point(value: Any, path: str) -> Point:
    if not isinstance(value, list) or len(value) != 2 or not all(is_number(v) for v in value):
        raise ScenarioError(path, f"expected [x, y] of 2 numbers, got {describe(value)}")
    return (number(value[0], f"{path}[0]"), number(value[1], f"{path}[1]"))


def pose(value: Any, path: str) -> Pose:
    if not isinstance(value, list) or len(value) != 3 or not all(is_number(v) for v in value):
        raise ScenarioError(path, f"expected [x, y, heading] of 3 numbers, got {describe(value)}")
    return (number(value[0], f"{path}[0]"), number(value[1], f"{path}[1]"), number(value[2], f"{path}[2]"))


def strictly_inside(p: Pose | Point, bounds: Bounds) -> bool:
    xmin, ymin, xmax, ymax = bounds
    return xmin < p[0] < xmax and ymin < p[1] < ymax


def poses_inside(value: list[Any], path: str, bounds: Bounds | None) -> tuple[Pose, ...]:
    """[x, y, heading] poses, each strictly inside `bounds` (None: not checked)."""
    poses = []
    for k, item in enumerate(value):
        p = pose(item, f"{path}[{k}]")
        if bounds is not None and not strictly_inside(p, bounds):
            raise ScenarioError(
                f"{path}[{k}]",
                f"robot at ({p[0]:g}, {p[1]:g}) is not strictly inside bounds {list(bounds)}",
            )
        poses.append(p)
    return tuple(poses)


def read_map(read: Callable[[Mapping[str, Any]], _T], value: dict[str, Any], path: str) -> _T:
    """A map form of agent/messages.py (object, cost) read by its own reader, errors as ScenarioError."""
    try:
        return read(value)
    except FieldError as e:
        got = e.got if e.got is not None else describe(e.value)
        raise ScenarioError(
            f"{path}.{e.field}" if e.field else path, f"expected {e.expected}, got {got}"
        ) from None
