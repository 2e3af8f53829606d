"""Guidance from robots that make way (docs/transport.md, "Robots make way"): a robot on the object's
way answers for its place before it leaves it, and its answer goes with the object.

The object asks the robot at its place for the next leg (guidance.py). A robot whose place the coming
sweep covers moves off before the object gets there, so the object asks it ahead: every round the
carrier looks k rounds ahead (Carrying.look_ahead), asking each robot it will reach. A robot still at
the place it answered from answers afresh, as before; one that has moved since gives the answer it
gave from its old place (the leg to the place its next hop had then): from where it is now it could
not say how the object goes on from there. A re-formed tree reaches the object through the robots
ahead of it, which are still at their places.
"""

from __future__ import annotations

from sim_world.transport.guidance import Guide
from sim_world.transport.motion import Leg, Pose
from sim_world.transport.stepper import Halt
from sim_world.world import World


class HandedGuide:
    """A guide whose robots' answers stay with their old places once they make way."""

    def __init__(self, guide: Guide, world: World) -> None:
        self.guide = guide
        self.world = world
        # rid -> (its pose when it answered, its leg or, at the goal, its arrival)
        self._answers: dict[int, tuple[Pose, Leg | Halt]] = {}

    def start_heading(self, rid: int) -> float | None:
        return self.guide.start_heading(rid)

    def forget(self) -> None:
        """The object was measured anew: what the robots said was for another box."""
        self._answers.clear()

    def __call__(self, rid: int, pose: Pose) -> Leg | Halt:
        try:
            now = self.world.pose(rid)
        except KeyError:
            return self.guide(rid, pose)
        kept = self._answers.get(rid)
        if kept is not None and kept[0] != now:
            leg = kept[1]
            return leg if isinstance(leg, Halt) else Leg(pose, leg.to, leg.x, leg.y, leg.turn, leg.option)
        answer = self.guide(rid, pose)
        if isinstance(answer, Leg) or answer.arrived:
            self._answers[rid] = (now, answer)
        else:
            self._answers.pop(rid, None)
        return answer
