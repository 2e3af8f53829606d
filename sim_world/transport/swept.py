"""The swept model's guide: what the robot at the object's place tells it, as the next leg in the
world's frame (sim_world/transport/guidance.py says what a guide is).

The object is in one of the robot's heading bins (the one its heading lies on); the robot's report
gives that bin's next state (neighbour, bin), and the move between the two states goes as the model
admits it (option, signed turn), worked out from the two robots' scans as the robots sensed them with
the agents' own functions (agent/core/swept/moves.py), as result.json's carry does.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from agent.core.makeway import plan_reading
from agent.core.swept.moves import Move, moves
from agent.core.swept.node import SweptReport
from agent.core.swept.place import BINS, Box, Place, moved_points, place, reading_box, scan_points, wire_scan
from sim_world.carry import turn
from sim_world.transport.motion import Leg, Pose
from sim_world.transport.stepper import Halt, no_route
from sim_world.world import World

BIN_MATCH = 1e-6  # [rad] the object's heading lies on a bin when this near its heading


class SweptGuide:
    """Legs from the swept model's reports (SweptReport: per own heading bin, the next state)."""

    def __init__(self, world: World, reports: Mapping[int, Any]) -> None:
        scan = world.scan
        if scan is None:
            raise ValueError("the swept model plans from range scans: the world has none")
        self.world = world
        self.reports = reports
        self.goal = world.scenario.goal
        self.box = self._box()
        self._version = -1
        self._points: dict[int, Any] = {}
        self._places: dict[int, Place] = {}

    def _box(self) -> Box:
        """The box the robots plan with (every robot's scan has the scenario's beams, range and noise)."""
        self._box_of = self.world.scenario.obj
        return reading_box(self.world.sense(self.world.robot_ids()[0]), self._box_of)

    def _fresh(self) -> None:
        if self._version != self.world.version:
            if self._box_of != self.world.scenario.obj:  # the object measured anew
                self.box = self._box()
            self._points = {}
            self._places = {}
            self._version = self.world.version

    def points(self, rid: int) -> Any:
        """Robot rid's beams as it sensed and sent them, as points in its frame: the bins are those of
        its place as it plans on it, the carried object's returns told apart (makeway.py). Worked out
        for the robots asked only (a few a round; the world senses one robot alone)."""
        self._fresh()
        if rid not in self._points:
            scan = self.world.scan
            assert scan is not None
            beams = plan_reading(self.world.sense(rid)).scan
            if not beams:
                raise KeyError(rid)
            self._points[rid] = scan_points(wire_scan(beams), scan.max_range)
        return self._points[rid]

    def place(self, rid: int) -> Place:
        self._fresh()
        if rid not in self._places:
            self._places[rid] = place(self.points(rid), self.box)
        return self._places[rid]

    def heading(self, rid: int, k: int) -> float:
        """[rad, global] bin k of robot rid."""
        return self.place(rid).headings[k] + self.world.pose(rid)[2]

    def move(self, u: int, h: int, v: int, h2: int) -> Move | None:
        xu, yu, th = self.world.pose(u)
        xv, yv, tv = self.world.pose(v)
        c, s = math.cos(th), math.sin(th)
        dx, dy = c * (xv - xu) + s * (yv - yu), -s * (xv - xu) + c * (yv - yu)  # v in u's frame
        self._fresh()
        pv = self.place(v)
        table = moves(
            self.place(u),
            pv,
            moved_points(self.points(v), dx, dy, tv - th),
            dx,
            dy,
            tv - th,
            self.box,
            self.world.scenario.cost,
        )
        return table[h][h2]

    def bin_of(self, rid: int, heading: float) -> int | None:
        """The bin of rid's place that the heading lies on, if any."""
        for k in range(BINS):
            if abs(turn(heading, self.heading(rid, k))) <= BIN_MATCH:
                return k
        return None

    def start_heading(self, rid: int) -> float | None:
        rep = self.reports.get(rid)
        if not isinstance(rep, SweptReport):
            return None
        routed = [(c, rep.hops[k] or 0, k) for k, c in enumerate(rep.costs) if c is not None]
        return self.heading(rid, min(routed)[2]) if routed else None

    def __call__(self, rid: int, pose: Pose) -> Leg | Halt:
        rep = self.reports.get(rid)
        if not isinstance(rep, SweptReport):
            return no_route(rid)
        k = self.bin_of(rid, pose[2])
        if k is None or rep.costs[k] is None:
            at = f"{math.degrees(pose[2]) % 180:.1f} deg"
            return Halt(f"robot {rid} has no route to the goal at the object's heading ({at})")
        if rid == self.goal:
            return Halt(f"at the goal, robot {rid}", arrived=True)
        nxt = rep.next[k]
        if nxt is None:
            return no_route(rid)
        m = self.move(rid, k, nxt[0], nxt[1])
        if m is None:
            return Halt(f"robot {rid}'s next state {nxt} is no admissible move on what the robots sensed")
        xn, yn, _ = self.world.pose(nxt[0])
        return Leg(pose, nxt[0], xn, yn, m.turn, m.option)
