"""The object as a thing of the world while a transport runs: its pose, round by round, owned by the
world's side (the in-memory runner, deploy/launch/memory/carry.py, holds one beside its World), its
changes kept as records the way the world's journal keeps doors, and result.json's `carried` block.

The world turns the robots' reports into legs (guidance.py) and checks each round's motion on its
ground truth (stepper.py); the robots keep planning as they do, knowing nothing of global coordinates.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np
import shapely

from agent.core.makeway import MARGIN
from sim_world.carried_view import CarriedObject
from sim_world.carry import _DIGITS, CUT_TURN, Floats
from sim_world.reference.truth import truth_of
from sim_world.transport.guidance import guide_of
from sim_world.transport.handed import HandedGuide
from sim_world.transport.motion import Leg
from sim_world.transport.spec import TransportSpec
from sim_world.transport.stepper import Carried, Ground, Halt, Status, ground_of, path_length, step
from sim_world.world import World

AHEAD_ROUNDS = 8  # k: the robots hear of the object's sweep this many rounds ahead, and make way
LEGS_AHEAD = 3  # the robots this many legs ahead answer each round while they are still at their places
# [m] the poses of a notice's sweep at most this far apart: a robot keeps MARGIN from each pose's
# rectangle, and the notches between two rectangles this far apart are shallower than that
SWEEP_STEP = MARGIN


class LiveReports(Mapping[int, Any]):
    """The robots' latest reports, read through `source` each time (a runner's reports change every
    round; the guide keeps this one view of them)."""

    def __init__(self, source: Any) -> None:
        self._source = source

    def _now(self) -> Mapping[int, Any]:
        reports: Mapping[int, Any] = self._source()
        return reports

    def __getitem__(self, rid: int) -> Any:
        return self._now()[rid]

    def __iter__(self) -> Iterator[int]:
        return iter(self._now())

    def __len__(self) -> int:
        return len(self._now())


def planned_poses(world: World, reports: Mapping[int, Any]) -> Floats | None:
    """The carry's poses along the start's path on the robots' tree now (None: no path)."""
    scn = world.scenario
    truth = truth_of(scn.cost)
    robots = []
    for i in world.robot_ids():
        rep, _ = truth.robot(reports.get(i))
        robots.append({"id": i, "next_hop": None if rep is None else rep.next_hop})
    path, states = truth.path(reports, robots, scn.start, scn.goal)
    if not path:
        return None
    return np.asarray(truth.carry(world, path, states, None)["poses"], dtype=float)


class Carrying:
    """One transport of the world's object, from the scenario's start robot to its goal."""

    def __init__(self, world: World, reports: Mapping[int, Any], spec: TransportSpec) -> None:
        self.world = world
        self.spec = spec
        self.guide = HandedGuide(guide_of(world, reports), world)
        self.state: Carried | None = None
        self.start_round: int | None = None
        self.arrival_round: int | None = None
        self.planned_length: float | None = None  # [m] the carry's path when the object set off
        self.poses: list[tuple[int, float, float, float]] = []  # (round, x, y, theta) after each round
        self.records: list[dict[str, Any]] = []  # the object's changes, as journal records
        self.overlaps = 0  # (round, robot) pairs with a robot's place inside the footprint or O
        self._hit: set[int] = set()  # the robots the object went over in its last round
        self.moved: dict[int, float] = {}  # robot -> how far [m] it moved to make way, in all
        self.moves = 0
        self.longest_move = 0.0  # [m]
        self._ground: Ground | None = None
        self._ground_version = -1
        self._last_status: Status | None = None

    @property
    def done(self) -> bool:
        return self.state is not None and self.state.status in (Status.ARRIVED, Status.STOPPED)

    def ground(self) -> Ground:
        if self._ground is None or self._ground_version != self.world.version:
            w = self.world
            if self._ground is not None and self._ground.obj != w.scenario.obj:
                self.guide.forget()
            self._ground = ground_of(w.scenario.obj, w.obstacle_geometry(), w.bounds, w.poses())
            self._ground_version = w.version
        return self._ground

    def begin(self, round_no: int, planned_poses: Floats | None) -> None:
        """The object set down at the start robot's place, facing as its report says."""
        start = self.world.scenario.start
        self.start_round = round_no
        self.planned_length = None if planned_poses is None else path_length(planned_poses)
        heading = self.guide.start_heading(start)
        x, y, _ = self.world.pose(start)
        if heading is None:
            self.state = Carried(
                (x, y, 0.0), status=Status.STOPPED, reason=f"the start, robot {start}, has no route"
            )
        else:
            self.state = Carried((x, y, heading), at=start)
        self._log(round_no)
        self.look_ahead()

    def step(self, round_no: int, *, settled: bool) -> Carried:
        assert self.state is not None, "begin() first"
        ground = self.ground()
        self.state, taken = step(self.state, self.guide, ground, self.spec.speed, settled=settled)
        if self.state.status is Status.ARRIVED and self.arrival_round is None:
            self.arrival_round = round_no
        self._hit = _under(taken, ground)
        self.overlaps += len(self._hit)
        self._log(round_no)
        if self.done:  # set down: the transport is over, and with it the object's part in the readings
            self.world.set_carried(None)
        else:
            self.look_ahead()
        return self.state

    def look_ahead(self) -> None:
        """Tell the world where the object is and the poses it will take within AHEAD_ROUNDS rounds, as
        far as the robots' answers now say (asking the robots it will reach, before they make way)."""
        s = self.state
        assert s is not None
        if not self.spec.make_way:  # the object is then no obstacle in the readings either
            return
        ground = self.ground()
        poses: list[Floats] = []
        asked: set[int] = set()
        for k in range(AHEAD_ROUNDS + 1):
            if s.status in (Status.ARRIVED, Status.STOPPED):
                break
            self._ask_ahead(s.leg, asked)
            if k == AHEAD_ROUNDS:
                break
            s, taken = step(s, self.guide, ground, self.spec.speed, settled=False)
            poses.append(taken[1:])
        sweep = _thinned(np.concatenate(poses) if poses else np.empty((0, 3)), SWEEP_STEP)
        assert self.state is not None
        self.world.set_carried(CarriedObject(self.world.scenario.obj, self.state.pose, sweep, AHEAD_ROUNDS))

    def coming(self, rounds: int) -> Floats:
        """The poses (sampled as the check samples them) the object will take within `rounds` rounds,
        on the robots' answers now: the stepper on a copy of its state, as look_ahead runs it."""
        s = self.state
        assert s is not None
        ground = self.ground()
        poses: list[Floats] = [np.array([s.pose], dtype=float)]
        for _ in range(rounds):
            if s.status in (Status.ARRIVED, Status.STOPPED):
                break
            s, taken = step(s, self.guide, ground, self.spec.speed, settled=False)
            poses.append(taken[1:])
        return np.concatenate(poses)

    def _ask_ahead(self, leg: Leg | Halt | None, asked: set[int]) -> None:
        """The robots the next LEGS_AHEAD legs end at answer now, before the sweep reaches them and
        they make way (a turn at a robot's place sweeps the robots about it before the leg to them)."""
        for _ in range(LEGS_AHEAD):
            if not isinstance(leg, Leg) or leg.to in asked:
                return
            asked.add(leg.to)
            leg = self.guide(leg.to, leg.end())

    def made_way(self, rid: int, distance: float, op: dict[str, Any]) -> None:
        """Robot rid moved `distance` [m] out of the object's way (op: the world's move record)."""
        self.moved[rid] = self.moved.get(rid, 0.0) + distance
        self.moves += 1
        self.longest_move = max(self.longest_move, distance)

    def check_places(self) -> int:
        """After the robots' moves of a round: the robots inside the object's footprint or an obstacle
        on ground truth that its motion of the round did not count already (added to the overlaps)."""
        s = self.state
        if s is None:
            return 0
        ground = self.ground()
        inside = _under(np.array([s.pose], dtype=float), ground)
        if len(ground.ids) and not ground.obstacle.is_empty:
            walled = shapely.intersects(ground.obstacle, shapely.points(ground.xy))
            inside |= {ground.ids[k] for k in np.flatnonzero(walled).tolist()}
        new = len(inside - self._hit)
        self._hit = set()
        self.overlaps += new
        return new

    def _log(self, round_no: int) -> None:
        s = self.state
        assert s is not None
        x, y, theta = s.pose
        self.poses.append((round_no, x, y, theta))
        if s.status is not self._last_status or (s.status is Status.WAITING and s.reason != self._reason()):
            self.records.append(
                {"op": "object", "round": round_no, "pose": [x, y, theta], "status": s.status.value}
                | ({"reason": s.reason} if s.reason else {})
            )
            self._last_status = s.status

    def _reason(self) -> str:
        return str(self.records[-1].get("reason", "")) if self.records else ""

    def block(self) -> dict[str, Any]:
        """result.json's `carried` (docs/result-format.md)."""
        s = self.state
        if s is None:
            return {"status": "not started", "reason": "the transport never began"}
        shown = [[r, round(x, _DIGITS), round(y, _DIGITS), round(t, _DIGITS)] for r, x, y, t in self.poses]
        status = s.status.value if s.status in (Status.ARRIVED, Status.STOPPED) else "stopped"
        reason = {
            Status.WAITING: f"still waiting when the run ended: {s.reason}",
            Status.MOVING: f"still on its way when the run ended, after round {self.poses[-1][0]}",
        }.get(s.status, s.reason)
        return {
            "status": status,
            "reason": None if status == "arrived" else reason,
            "speed": self.spec.speed,
            "start_round": self.start_round,
            "arrival_round": self.arrival_round,
            "travelled": s.travelled,
            "planned_length": self.planned_length,
            "ratio": None if not self.planned_length else s.travelled / self.planned_length,
            "min_clearance": None if math.isinf(s.min_clearance) else s.min_clearance,
            "overlaps": self.overlaps,
            "robots_moved": len(self.moved),
            "moves": self.moves,
            "moved_distance": sum(self.moved.values()),
            "longest_move": self.longest_move,
            "poses": shown,
            "changes": self.records,
        }


def _under(taken: Floats, ground: Ground) -> set[int]:
    """Robots whose place lies strictly inside the object's footprint at any pose of `taken` (the
    poses of the round, sampled as the check samples them)."""
    if len(taken) == 0 or len(ground.ids) == 0:
        return set()
    d = ground.xy[:, None, :] - taken[None, :, :2]
    c, s = np.cos(taken[:, 2])[None, :], np.sin(taken[:, 2])[None, :]
    along, across = d[..., 0] * c + d[..., 1] * s, -d[..., 0] * s + d[..., 1] * c
    inside = (np.abs(along) < ground.obj.length / 2) & (np.abs(across) < ground.obj.width / 2)
    return {ground.ids[k] for k in np.flatnonzero(inside.any(axis=1)).tolist()}


def _thinned(poses: Floats, spacing: float) -> tuple[tuple[float, float, float], ...]:
    """The poses kept at least `spacing` [m] apart (or turned CUT_TURN), the last one always."""
    kept: list[tuple[float, float, float]] = []
    for x, y, t in poses.tolist():
        if (
            kept
            and math.hypot(x - kept[-1][0], y - kept[-1][1]) < spacing
            and abs(t - kept[-1][2]) < CUT_TURN
        ):
            continue
        kept.append((x, y, t))
    if len(poses):
        x, y, t = (float(v) for v in poses[-1])
        if kept[-1] != (x, y, t):
            kept.append((x, y, t))
    return tuple(kept)
