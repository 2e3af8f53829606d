"""`bench quality`: how long the planned paths are, against a real motion planner on the global map.

For each world: the path the paper model plans (the reference tree on ground truth), the one the
swept model plans (the swept reference), that path smoothed by its own robots from their readings
(agent/core/swept/smoothing.py), the continuous lower bound (sim_world/continuous.py: the shortest path of
the MinDim/2 disk, which every footprint of the box contains, so no box path is shorter), and OMPL's
BIT* or RRT* on SE(2) with the true rectangle against the scenario's obstacles and closed doors, with
a time budget. Lengths are the object centre's translation [m] from the start robot to the goal
robot; every path is also checked on ground truth (sim_world/carry.py clearances).

OMPL (PyPI `ompl`, the optional extra `quality`) is given every start and goal heading at which the
box fits, among BINS evenly spaced over half a turn at the start and 2 * BINS over a full turn at the
goal (the box is symmetric), and minimises the SE(2) path length with rotation
weighted ROTATION_WEIGHT m/rad, so that it optimises translation almost alone, as the swarm's lengths
count it. Its states are checked every CHECK_STEP of that metric, and its path is checked again on
ground truth in carry's small steps (a state between two checks can touch a wall: that shows). The
table gives its path as the planner left it and after OMPL's own simplifier (PathSimplifier
simplifyMax), the ratio against the shorter.
Each solve runs in a forked child: the budget is its own, and the binding's exit-time complaints
about leaked references stay out of this process.
"""

from __future__ import annotations

import importlib.util
import math
import multiprocessing
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from agent.core.swept.place import BINS
from agent.core.swept.smoothing import Smoothed, smooth
from agent.core.types import ObjectSpec
from sim_world.carry import Floats, clearances, keyframes_to_poses
from sim_world.continuous import continuous_shortest_path
from sim_world.reference.paper import paper_keyframes
from sim_world.reference.paper import plan as paper_plan
from sim_world.reference.swept import State, swept_poses, swept_reference_carry
from sim_world.result import follow_path
from sim_world.scenario import Scenario, load_scenario, parse_scenario, shipped_scenarios
from sim_world.world import World

ROTATION_WEIGHT = 0.1  # [m/rad] OMPL's SE(2) metric: distance + this * |rotation|
CHECK_STEP = 0.005  # in that metric: 5 mm of translation or 0.05 rad of rotation
INSTALL = "OMPL is not installed: pip install 'swarmpath[quality]' (or pip install ompl)"
TARGET = 1.10  # smoothed / OMPL, issue 14


@dataclass(frozen=True)
class Problem:
    """What OMPL is given: the arena, the obstacles, the true box, the two ends and the budget."""

    bounds: tuple[float, float, float, float]  # [m]
    obstacle: BaseGeometry  # obstacles and closed doors
    obj: ObjectSpec
    start: tuple[float, float]  # [m]
    goal: tuple[float, float]  # [m]
    seconds: float
    planner: str
    seed: int = 1


class Measured(NamedTuple):
    """One path's length and how close its box comes to an obstacle, on ground truth."""

    length: float  # [m] the centre's translation
    clearance: float | None  # [m] min over the poses; 0: it touches or crosses one; None: no poses


@dataclass(frozen=True)
class Row:
    """One world's lengths; None where that planner found no path."""

    world: str
    paper: Measured | None  # the paper model's tree on ground truth
    swept: Measured | None  # the swept reference
    smoothed: Measured | None  # the swept path smoothed by its robots
    bound: float | None  # [m] the continuous lower bound
    ompl_raw: Measured | None  # as the planner left it
    ompl: Measured | None  # after OMPL's simplifier

    @property
    def ratio(self) -> float | None:
        """smoothed / OMPL's (the better of raw and simplified)."""
        best = min((m.length for m in (self.ompl_raw, self.ompl) if m is not None), default=None)
        if self.smoothed is None or best is None or best <= 0.0:
            return None
        return self.smoothed.length / best


def ompl_available() -> bool:
    return importlib.util.find_spec("ompl") is not None


def _length(poses: Any) -> float:
    xy = np.asarray(poses, dtype=float)[:, :2]
    return float(np.hypot(*np.diff(xy, axis=0).T).sum()) if len(xy) > 1 else 0.0


def _fits(problem: Problem) -> Callable[[float, float, float], bool]:
    """Whether the true box at (x, y, theta) lies inside the arena and touches no obstacle."""
    obstacle = problem.obstacle
    if not obstacle.is_empty:
        shapely.prepare(obstacle)
    xmin, ymin, xmax, ymax = problem.bounds
    a, b = problem.obj.length / 2.0, problem.obj.width / 2.0

    def fits(x: float, y: float, theta: float) -> bool:
        c, s = math.cos(theta), math.sin(theta)
        corners = [(x + c * u - s * v, y + s * u + c * v) for u, v in ((a, b), (-a, b), (-a, -b), (a, -b))]
        if any(not (xmin < px < xmax and ymin < py < ymax) for px, py in corners):
            return False
        return obstacle.is_empty or not obstacle.intersects(shapely.Polygon(corners))

    return fits


Path = list[tuple[float, float, float]]  # x [m], y [m], theta [rad] per state


def solve_ompl(problem: Problem) -> tuple[Path, Path] | None:
    """OMPL's path (x, y, theta per state) in this process, as the planner left it and after OMPL's
    own simplifier (shortcuts, then B-spline smoothing, each move checked); None if it found no exact
    solution."""
    from ompl import base as ob  # an optional extra, untyped: pyproject.toml lets mypy skip it
    from ompl import geometric as og
    from ompl import util as ou

    ou.setLogLevel(ou.LOG_ERROR)  # its warnings would mix with the progress lines
    ou.RNG.setSeed(problem.seed)
    fits = _fits(problem)
    space = ob.SE2StateSpace()
    bounds = ob.RealVectorBounds(2)
    xmin, ymin, xmax, ymax = problem.bounds
    bounds.setLow(0, xmin)
    bounds.setLow(1, ymin)
    bounds.setHigh(0, xmax)
    bounds.setHigh(1, ymax)
    space.setBounds(bounds)
    space.setSubspaceWeight(1, ROTATION_WEIGHT)
    si = ob.SpaceInformation(space)
    si.setStateValidityChecker(lambda s: fits(s.getX(), s.getY(), s.getYaw()))
    si.setStateValidityCheckingResolution(CHECK_STEP / space.getMaximumExtent())
    si.setup()
    pdef = ob.ProblemDefinition(si)
    goals = ob.GoalStates(si)
    # The box is symmetric: half a turn of start headings is every start; the goal takes both halves,
    # so a path is never charged a half turn to reach the same footprint.
    half = [-math.pi / 2 + k * math.pi / BINS for k in range(BINS)]
    full = [-math.pi + k * math.pi / BINS for k in range(2 * BINS)]
    for (x, y), add, headings in (
        (problem.start, pdef.addStartState, half),
        (problem.goal, goals.addState, full),
    ):
        for theta in headings:
            if fits(x, y, theta):
                state = space.allocState()
                state.setX(x)
                state.setY(y)
                state.setYaw(theta)
                add(state)
    if goals.getStateCount() == 0 or pdef.getStartStateCount() == 0:
        return None
    pdef.setGoal(goals)
    pdef.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
    planner = og.BITstar(si) if problem.planner == "bitstar" else og.RRTstar(si)
    planner.setProblemDefinition(pdef)
    planner.setup()
    planner.solve(problem.seconds)
    if not pdef.hasExactSolution():
        return None
    path = pdef.getSolutionPath()

    def states() -> Path:
        return [
            (s.getX(), s.getY(), s.getYaw()) for s in (path.getState(i) for i in range(path.getStateCount()))
        ]

    raw = states()
    og.PathSimplifier(si).simplifyMax(path)
    return raw, states()


def ompl_path(problem: Problem) -> tuple[Path, Path] | None:
    """solve_ompl in a forked child (see the module's docstring)."""
    # An executor, not a Pool: a child that dies raises here instead of leaving the parent waiting.
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("fork")) as pool:
        return pool.submit(solve_ompl, problem).result()


def _unwrapped(poses: Sequence[tuple[float, float, float]]) -> np.ndarray:
    """OMPL's states as keyframes: theta unwrapped the short way round, as OMPL's SO(2) interpolates."""
    k = np.array(poses, dtype=float).reshape(-1, 3)
    k[:, 2] = np.unwrap(k[:, 2])
    return k


def swept_world(scenario: Scenario) -> World:
    """The scenario under the swept model (it gets the default scan if it has none)."""
    data = scenario.to_json()
    data["cost"]["model"] = "swept"
    return World(parse_scenario(data))


def _measured(poses: Floats, world: World) -> Measured:
    clear = clearances(poses, world.scenario.obj, world.obstacle_geometry(), world.bounds)
    return Measured(_length(poses), float(clear.min()) if len(clear) else None)


def _paper_path(world: World) -> list[int]:
    """Robot ids from the start to the goal along the paper model's reference tree ([]: no route)."""
    scenario = world.scenario
    ref = paper_plan(world, scenario.obj, scenario.cost, scenario.goal)
    return follow_path({i: r.next_hop for i, r in ref.robots.items()}, scenario.start, scenario.goal)


def smoothed_poses(world: World, states: Sequence[State]) -> tuple[Smoothed, Floats]:
    """The swept path `states` smoothed from the robots' readings (agent/core/swept/smoothing.py), and its
    poses in the global frame (the keyframes come in the start robot's frame), spaced as carry's."""
    result = smooth(states, world.sense_all(), world.scenario.mission)
    if not states:
        return result, np.empty((0, 3))
    x0, y0, th0 = world.pose(states[0][0])
    k = np.array(result.keyframes, dtype=float)
    c, s = math.cos(th0), math.sin(th0)
    keys = np.column_stack([x0 + c * k[:, 0] - s * k[:, 1], y0 + s * k[:, 0] + c * k[:, 1], k[:, 2] + th0])
    return result, keyframes_to_poses(keys)


def quality_row(name: str, seconds: float, planner: str, progress: Callable[[str], None]) -> Row:
    """One world's row: its paths planned, smoothed and checked, OMPL given `seconds`."""
    scenario = load_scenario(name)
    world = World(scenario)
    progress(f"{name}: the paper model's tree")
    paper = _paper_path(world)
    progress(f"{name}: the swept reference and its smoothing")
    sworld = swept_world(scenario)
    sref, states, _ = swept_reference_carry(sworld)
    start, goal = world.pose(scenario.start)[:2], world.pose(scenario.goal)[:2]
    bound = continuous_shortest_path(scenario, start, goal)
    progress(f"{name}: OMPL {planner}, {seconds:g} s")
    found = ompl_path(
        Problem(world.bounds, world.obstacle_geometry(), scenario.obj, start, goal, seconds, planner)
    )
    ompl = None if found is None else [_measured(keyframes_to_poses(_unwrapped(p)), world) for p in found]
    return Row(
        name,
        _measured(keyframes_to_poses(paper_keyframes(world, paper)), world) if paper else None,
        _measured(swept_poses(sworld, states, sref.move, sref.heading), sworld) if states else None,
        _measured(smoothed_poses(sworld, states)[1], sworld) if states else None,
        None if bound is None else bound.length,
        None if ompl is None else ompl[0],
        None if ompl is None else ompl[1],
    )


def _cell(m: Measured | float | None) -> str:
    if m is None:
        return "-"
    if isinstance(m, float):
        return f"{m:.3f}"
    return f"{m.length:.3f}{'' if m.clearance is None or m.clearance > 0.0 else '!'}"


HEADER = """\
Lengths [m] of the object centre's path from the start robot to the goal robot ('-': no path; '!': the
box touches or crosses an obstacle on ground truth somewhere along it). paper: the paper model's tree;
swept: the swept model's; smoothed: that one smoothed by its robots; bound: the continuous lower bound
(the MinDim/2 disk); {p}: OMPL's path as it left it, +simpl.: after OMPL's simplifier; ratio:
smoothed / the better of the two ('>': above the {t:.2f}x target); clearance: the smallest [mm] of
paper, swept, smoothed and simplified {p} along the path."""


def table(rows: Sequence[Row], planner: str) -> str:
    cols = ("world", "paper", "swept", "smoothed", "bound", planner, "+simpl.", "ratio", "clearance [mm]")
    lines = [
        HEADER.format(p=planner, t=TARGET),
        "",
        f"{cols[0]:<26}" + "".join(f"{c:>10}" for c in cols[1:8]) + f"  {cols[8]}",
    ]
    for r in rows:
        ratio = r.ratio
        shown = "-" if ratio is None else f"{ratio:.3f}" + (" >" if ratio > TARGET else "")
        clears = " ".join(
            "-" if m is None or m.clearance is None else f"{1000 * m.clearance:.1f}"
            for m in (r.paper, r.swept, r.smoothed, r.ompl)
        )
        cells = (r.paper, r.swept, r.smoothed, r.bound, r.ompl_raw, r.ompl)
        lines.append(f"{r.world:<26}" + "".join(f"{_cell(m):>10}" for m in cells) + f"{shown:>10}  {clears}")
    return "\n".join(lines)


def bench_quality(worlds: str | None, seconds: float, planner: str) -> int:
    """The table on stdout, progress on stderr; 2 without OMPL or for a world that is not shipped."""
    if not ompl_available():
        print(INSTALL, file=sys.stderr)
        return 2
    shipped = shipped_scenarios()
    names = shipped if worlds is None else [w.strip() for w in worlds.split(",") if w.strip()]
    unknown = [n for n in names if n not in shipped]
    if unknown or not names:
        print(
            f"not a shipped world: {', '.join(unknown) or '(none given)'}; shipped: {', '.join(shipped)}",
            file=sys.stderr,
        )
        return 2

    def progress(line: str) -> None:
        print(line, file=sys.stderr, flush=True)

    rows = [quality_row(name, seconds, planner, progress) for name in names]
    print(table(rows, planner))
    return 0
