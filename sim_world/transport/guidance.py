"""What the robot at the object's place tells it, as the next leg in the world's frame: a guide, one
per cost model (its Truth's `guide`: sim_world/transport/paper.py for the models over robots, and a
file beside it per model of its own kind).

A robot knows, in its own frame, its next hop and how the object lies at its place; the world, which
alone knows where each robot is and which way it faces, turns that into a leg (motion.py) in the global
frame. A guide reads the robots' reports and the robots' poses, nothing of the reference planner.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, Protocol

from sim_world.reference.truth import truth_of
from sim_world.transport.motion import Leg, Pose
from sim_world.transport.stepper import Halt

if TYPE_CHECKING:
    from sim_world.world import World


class Guide(Protocol):
    def start_heading(self, rid: int) -> float | None:
        """The object's heading [rad, global] at robot rid when the transport starts there; None: rid
        has no route."""
        ...

    def __call__(self, rid: int, pose: Pose) -> Leg | Halt:
        """The leg from `pose` (at robot rid's place) that rid's report gives, or why there is none."""
        ...


def guide_of(world: World, reports: Mapping[int, Any]) -> Guide:
    """The guide of the world's cost model over the robots' reports (read as they change)."""
    guide: Guide = truth_of(world.scenario.cost).guide(world, reports)
    return guide
