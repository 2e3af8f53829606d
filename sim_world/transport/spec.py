"""The scenario's `transport` block: {"speed": M_PER_ROUND, "start_round": R} (docs/scenario-format.md).

speed [m per round] is the farthest any point of the object moves in one round (motion.py's effort);
start_round, if given, is the round the object sets off (else once the swarm has settled). The block is
refused for a speed that is not positive or would cross the arena in fewer than MIN_ROUNDS_ACROSS
rounds, and for an object that cannot fit in the arena at all.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from agent.core.types import ObjectSpec
from sim_world.checks import MAX_ROUND, Bounds, ScenarioError, boolean, integer, object_with, positive

MIN_ROUNDS_ACROSS = 10  # a faster object is no transport of a heavy box the sensing could follow
DEFAULT_SPEED_OF_RANGE = 0.1  # `run --carry` without a transport block: speed = this * comm_range


@dataclass(frozen=True)
class TransportSpec:
    speed: float  # [m per round]
    start_round: int | None = None  # None: once the swarm has settled
    make_way: bool = True  # robots the object's coming sweep covers move out of its way (makeway.py)

    def to_json(self) -> dict[str, Any]:
        return (
            {"speed": self.speed}
            | ({} if self.start_round is None else {"start_round": self.start_round})
            | ({} if self.make_way else {"make_way": False})
        )


def max_speed(bounds: Bounds) -> float:
    """[m per round] the arena's diagonal over MIN_ROUNDS_ACROSS."""
    xmin, ymin, xmax, ymax = bounds
    return math.hypot(xmax - xmin, ymax - ymin) / MIN_ROUNDS_ACROSS


def check_fits(obj: ObjectSpec, bounds: Bounds, path: str) -> None:
    """The object must fit in the arena at some heading: its width within the narrower side and its
    length within the diagonal."""
    xmin, ymin, xmax, ymax = bounds
    w, h = xmax - xmin, ymax - ymin
    if obj.width >= min(w, h) or obj.length >= math.hypot(w, h):
        raise ScenarioError(
            path, f"the object ({obj.length:g} x {obj.width:g} m) does not fit in the {w:g} x {h:g} m arena"
        )


def parse_transport(value: Any, path: str, bounds: Bounds, obj: ObjectSpec) -> TransportSpec:
    object_with(value, path, {"speed", "start_round", "make_way"}, {"speed"})
    top = max_speed(bounds)
    speed = positive(value["speed"], f"{path}.speed")
    if speed > top:
        raise ScenarioError(
            f"{path}.speed",
            f"expected at most {top:g} m per round (the arena's diagonal in {MIN_ROUNDS_ACROSS} rounds), "
            f"got {speed:g}",
        )
    start = value.get("start_round")
    start_round = None if start is None else integer(start, f"{path}.start_round", 0, MAX_ROUND)
    check_fits(obj, bounds, path)
    make_way = boolean(value.get("make_way", True), f"{path}.make_way")
    return TransportSpec(speed, start_round, make_way)


def spec_of(scenario: Any) -> TransportSpec:
    """The scenario's (sim_world/scenario.py Scenario) transport block, or a tenth of the communication
    range per round."""
    if isinstance(scenario.transport, TransportSpec):
        return scenario.transport
    return TransportSpec(min(DEFAULT_SPEED_OF_RANGE * scenario.comm_range, max_speed(scenario.bounds)))
