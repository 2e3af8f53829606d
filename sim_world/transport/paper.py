"""The paper model's guide: what the robot at the object's place tells it, as the next leg in the
world's frame (sim_world/transport/guidance.py says what a guide is).

Section 3.3, as sim_world/reference/paper.py paper_keyframes lays the plan out: at an S robot the
object turns in place onto its next link's heading (the bearing toward an S robot, that robot's theta_d
toward an SM one) and translates; out of an SM robot it keeps its heading into an S robot (which turns
it) and turns along the link into an SM one. The robots' reports give next hop, class and theta_d in
each robot's own frame; the world's poses turn theta_d into the global frame.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from agent.core.geometry import mod_pi
from agent.core.types import NodeReport, SafetyClass
from sim_world.carry import turn
from sim_world.transport.motion import Leg, Pose
from sim_world.transport.stepper import Halt, no_route
from sim_world.world import World


class PaperGuide:
    """Legs from the paper model's reports (NodeReport: next hop, class, theta_d in the robot's frame)."""

    def __init__(self, world: World, reports: Mapping[int, Any]) -> None:
        self.world = world
        self.reports = reports
        self.goal = world.scenario.goal

    def _aligned(self, rid: int) -> float | None:
        """theta_d [rad, global] of an SM robot, from its report; None where the object turns freely."""
        rep = self.reports.get(rid)
        if not isinstance(rep, NodeReport) or rep.cls is not SafetyClass.SM or rep.theta_d is None:
            return None
        return mod_pi(rep.theta_d + self.world.pose(rid)[2])

    def start_heading(self, rid: int) -> float | None:
        """The object's heading [rad] at the start robot: along the bearing to its next hop, or at an SM
        start the one of theta_d and theta_d + pi nearer that bearing (paper_keyframes); None: no route."""
        rep = self.reports.get(rid)
        if rid == self.goal:
            return self._aligned(rid) or 0.0
        if not isinstance(rep, NodeReport) or rep.next_hop is None:
            return None
        (x, y, _), (xn, yn, _) = self.world.pose(rid), self.world.pose(rep.next_hop)
        heading = math.atan2(yn - y, xn - x)
        aligned = self._aligned(rid)
        return heading if aligned is None else heading + turn(heading, aligned)

    def __call__(self, rid: int, pose: Pose) -> Leg | Halt:
        if rid == self.goal:
            return Halt(f"at the goal, robot {rid}", arrived=True)
        rep = self.reports.get(rid)
        if not isinstance(rep, NodeReport) or rep.next_hop is None:
            return no_route(rid)
        n = rep.next_hop
        xn, yn, _ = self.world.pose(n)
        here, there = self._aligned(rid), self._aligned(n)
        x, y, heading = pose
        if here is None:  # S: every turn the link needs is made here, in place
            target = math.atan2(yn - y, xn - x) if there is None else there
            return Leg(pose, n, xn, yn, turn(heading, target), "A")
        if there is not None:  # SM -> SM: neither end turns freely
            return Leg(pose, n, xn, yn, turn(heading, there), "C")
        return Leg(pose, n, xn, yn, 0.0, "B")  # SM -> S: the S robot turns it
