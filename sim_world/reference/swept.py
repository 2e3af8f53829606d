"""The Truth of the swept model: the centralized oracle, Dijkstra over (robot, heading bin) on ground
truth; the judge of a swept tree (swept_mismatches); the start's path as (robot, bin) states; the
object carried along it with each move as ground truth has it.

The oracle takes the robots' true poses from the world and noise-free scans, and builds the product
graph with the very functions the agents use (agent/core/swept/moves.py): one robot's place, the moves
between two places. What it shares with SweptNode is thus only the model; the frames come from global
poses and the costs from a global search, not from rounds of messages.

Carrying: bin k of robot i is the global heading place.headings[k] + robot i's heading (each robot has
its own bins, agent/core/swept/moves.py heading_bins); each move goes as move_motion lays it out
(option A turns in place at the robot it leaves, then translates; B translates, then turns at the robot
it reaches), the turn the plan chose, the longer way round where only that arc is free.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

import numpy as np

from agent.core.classify import gamma
from agent.core.geometry import mod_pi
from agent.core.routes import TIE_RELATIVE
from agent.core.swept.moves import Move, Moves, move_motion, moves
from agent.core.swept.node import SweptReport
from agent.core.swept.place import (
    BINS,
    Box,
    Place,
    moved_points,
    place,
    scan_margin,
    scan_points,
    swept_class,
    swept_theta_d,
    wire_scans,
)
from agent.core.types import CostParams, NodeReport, ObjectSpec, SafetyClass
from sim_world.carry import CUT_STEP, CUT_TURN, Floats, carry_block, clearances, turn
from sim_world.graph import dijkstra
from sim_world.reference.truth import Planned
from sim_world.world import World

State = tuple[int, int]  # (robot id, heading bin)

COST_REL = 1e-6  # a (robot, bin) cost equals the reference's within this relative tolerance


@dataclass(frozen=True)
class SweptRobotTruth:
    id: int
    cls: SafetyClass
    theta_d: float | None  # [rad] global, in [0, pi)
    gamma: float
    heading: float  # [rad] the robot's own heading: bin k is place.headings[k] + heading, globally
    place: Place
    neighbors: tuple[int, ...]


class Moving:
    """The moves and headings of states on ground truth, from the robots' truths and their links' move
    tables (a SweptReference's, or a path's alone: columns/swept.py path_moves)."""

    robots: Mapping[int, SweptRobotTruth]
    # robot u, robot v: the moves [h][h'] from u's bins to v's (plan: Moves; plan_columns: rows on demand)
    moves: Mapping[tuple[int, int], Sequence[Sequence[Move | None]]]

    def heading(self, state: State) -> float:
        """The global heading [rad] of a (robot, bin) state."""
        robot = self.robots[state[0]]
        return robot.place.headings[state[1]] + robot.heading

    def move(self, a: State, b: State) -> Move | None:
        table = self.moves.get((a[0], b[0]))
        return None if table is None else table[a[1]][b[1]]


@dataclass(frozen=True)
class SweptReference(Moving):
    robots: dict[int, SweptRobotTruth]
    cost: dict[State, float]  # every (robot, bin) with a route, the goal's fitting bins at 0
    next: dict[State, State | None]  # None at the goal's bins
    hops: dict[State, int]
    moves: Mapping[tuple[int, int], Sequence[Sequence[Move | None]]]
    hop_depth: int

    def argmin_ok(self, a: State, b: State | None, rel: float = 1e-6) -> bool:
        """True if b is one of a's optimal next states (any of several equal ones will do)."""
        ca = self.cost.get(a)
        if b is None or ca is None:
            return b is None and (ca is None or ca == 0.0)
        m, cb = self.move(a, b), self.cost.get(b)
        return m is not None and cb is not None and math.isclose(m.cost + cb, ca, rel_tol=rel, abs_tol=1e-9)

    def path(self, start: int) -> list[State]:
        """The planned path from robot start's cheapest bin (fewest hops, lowest bin on a tie) to a goal
        bin, or [] when no bin of start has a route."""
        bins = [
            (self.cost[(start, k)], self.hops[(start, k)], k) for k in range(BINS) if (start, k) in self.cost
        ]
        if not bins:
            return []
        state: State | None = (start, min(bins)[2])
        out: list[State] = []
        while state is not None:
            out.append(state)
            state = self.next[state]
        return out


def robot_truths(
    world: World, obj: ObjectSpec, *, sensed: bool = False, ids: Sequence[int] | None = None
) -> tuple[Box, dict[int, SweptRobotTruth], dict[int, tuple[tuple[float, float], ...]]]:
    """plan's box, every robot's truth (or those of `ids` alone) and its scan's points (in its own
    frame), from the beams as the robots send them (wire_scan), so that both plan from the same numbers."""
    scan = world.scan
    if scan is None:
        raise ValueError("the swept model plans from range scans: the world has none")
    box = Box.inflated(obj, scan_margin(scan.beams, scan.max_range, scan.noise, obj))
    poses = world.poses()
    adjacency = world.neighbors()
    scans = world.sensed_scans() if sensed else world.true_scans()
    chosen = world.robot_ids() if ids is None else ids
    wired = wire_scans([scans[i] for i in chosen])
    points = {i: scan_points(w, scan.max_range) for i, w in zip(chosen, wired, strict=True)}
    robots: dict[int, SweptRobotTruth] = {}
    for i in chosen:
        d_min, (qx, qy) = world.nearest_obstacle(i)
        x, y, th = poses[i]
        p = place(points[i], box)
        local = swept_theta_d(p, math.atan2(qy - y, qx - x) - th)
        robots[i] = SweptRobotTruth(
            i,
            swept_class(p),
            None if local is None else mod_pi(local + th),
            gamma(d_min, obj),
            th,
            p,
            tuple(adjacency[i]),
        )
    return box, robots, points


def plan(
    world: World, obj: ObjectSpec, params: CostParams, goal: int, *, sensed: bool = False
) -> SweptReference:
    """The swept tree on ground truth: the world's noise-free scans, inflated by the margin its scan's
    noise asks for (the agents', so both build the same graph where the noise happens to be small).
    With `sensed`, from the scans as the robots' readings carry them, noise included: the tree the
    swarm must build from what it sensed (the judge's); without noise the two are the same. The
    specification of sim_world/reference/columns/swept.py plan_columns, which the runs use."""
    box, robots, points = robot_truths(world, obj, sensed=sensed)
    ids = world.robot_ids()
    poses = world.poses()
    adjacency = world.neighbors()
    table: dict[tuple[int, int], Moves] = {}
    # States are numbered id * BINS + bin, so that the search's tie-break on the lower node is the
    # agents' tie-break on the lower (id, bin). Reversed edges: who moves into a state, at what cost.
    into: dict[int, dict[int, float]] = {}
    for u in ids:
        xu, yu, th = poses[u]
        c, s = math.cos(th), math.sin(th)
        for v in adjacency[u]:
            xv, yv, tv = poses[v]
            dx, dy = c * (xv - xu) + s * (yv - yu), -s * (xv - xu) + c * (yv - yu)  # v in u's frame
            phi = tv - th
            m = table[(u, v)] = moves(
                robots[u].place,
                robots[v].place,
                moved_points(points[v], dx, dy, phi),
                dx,
                dy,
                phi,
                box,
                params,
            )
            for h, row in enumerate(m):
                state = u * BINS + h
                for h2, mv in enumerate(row):
                    if mv is not None:
                        into.setdefault(v * BINS + h2, {})[state] = mv.cost

    # One search from a virtual source joined to every fitting goal bin at no cost; its hop counts
    # are one too many.
    source = -1
    goal_bins = {goal * BINS + k: 0.0 for k in robots[goal].place.fitting} if goal in robots else {}
    into[source] = goal_bins
    nothing: dict[int, float] = {}

    def neighbors(n: int) -> dict[int, float]:
        return into.get(n, nothing)

    def weight(n: int, m: int) -> float | None:
        return into[n][m]

    dist, hop = dijkstra(source, neighbors, weight)
    cost = {(n // BINS, n % BINS): d for n, d in dist.items() if n != source}
    hops = {(n // BINS, n % BINS): h - 1 for n, h in hop.items() if n != source}

    nxt: dict[State, State | None] = {}
    for (u, h), cu in cost.items():
        if u == goal:
            nxt[(u, h)] = None
            continue
        cands = [
            (mv.cost + cost[(v, h2)], hops[(v, h2)] + 1, v * BINS + h2)
            for v in adjacency[u]
            for h2, mv in enumerate(table[(u, v)][h])
            if mv is not None and (v, h2) in cost
        ]
        bound = cu + abs(cu) * TIE_RELATIVE
        best = min((hh, n) for c, hh, n in cands if c <= bound)[1]
        nxt[(u, h)] = (best // BINS, best % BINS)
    return SweptReference(robots, cost, nxt, hops, table, max(hops.values(), default=0))


class Bins(Protocol):
    """What the swept judge reads of a robot's report (SweptReport has it)."""

    @property
    def costs(self) -> Sequence[float | None]: ...  # per own heading bin

    @property
    def next(self) -> Sequence[tuple[int, int] | None]: ...  # per own bin: (neighbour id, its bin)


def swept_mismatches(reports: Mapping[int, Bins], ref: SweptReference) -> list[str]:
    """Where the swept tree of `reports` differs from the reference's, per (robot, bin), for every
    robot of the reference (the world's live ones): empty when the swarm planned what ground truth
    says. A bin's cost must equal the reference's (both None, or within COST_REL) and its next state
    be one of the reference's optimal ones (any of several equal ones will do)."""
    out = []
    for i in sorted(ref.robots):
        rep = reports.get(i)
        if rep is None:
            out.append(f"robot {i}: no report")
            continue
        for k in range(BINS):
            got, want = rep.costs[k], ref.cost.get((i, k))
            if (got is None) != (want is None) or (
                got is not None
                and want is not None
                and not math.isclose(got, want, rel_tol=COST_REL, abs_tol=1e-9)
            ):
                out.append(f"({i}, {k}): cost {got}, reference {want}")
            elif got is not None and not ref.argmin_ok((i, k), rep.next[k], COST_REL):
                out.append(f"({i}, {k}): next {rep.next[k]} is not optimal, reference {ref.next[(i, k)]}")
    return out


def best_bin(rep: SweptReport) -> int | None:
    """A swept robot's bin the path starts from: lowest cost, then fewest hops, then lowest bin."""
    routed = [(c, rep.hops[k] or 0, k) for k, c in enumerate(rep.costs) if c is not None]
    return min(routed)[2] if routed else None


def follow_states(reports: Mapping[int, SweptReport], start: int, goal: int) -> list[State]:
    """(start, its best bin), its next, ... up to a state of the goal; empty if the chain breaks or
    loops before the goal, or the start has no route."""
    first = reports.get(start)
    k = None if first is None else best_bin(first)
    if k is None:
        return []
    state: State = (start, k)
    path, seen = [state], {state}
    while state[0] != goal:
        rep = reports.get(state[0])
        nxt = None if rep is None else rep.next[state[1]]
        if nxt is None or nxt in seen:
            return []
        state = nxt
        path.append(state)
        seen.add(state)
    return path


def robots_of(states: list[State]) -> list[int]:
    """The robot ids of a states path, a robot once however many of its bins follow each other."""
    return [rid for rid, _ in itertools.groupby(s[0] for s in states)]


def truth_move(ref: Moving) -> Callable[[State, State], Move]:
    """The move between two states as ground truth has it (the reference's); a move ground truth does
    not admit is carried straight (turning the shorter way while it translates) so that its collision
    shows in the carry block instead of vanishing from the path."""

    def move(a: State, b: State) -> Move:
        m = ref.move(a, b)
        if m is not None:
            return m
        end = ref.heading(b)
        return Move(math.nan, "A", turn(ref.heading(a), end), end)

    return move


class _Bins(NamedTuple):
    """A swept robot's bins as result.json has them."""

    costs: list[float | None]
    next: list[tuple[int, int] | None]


class SweptTruth:
    def plan(self, world: World, *, sensed: bool = False) -> SweptReference:
        # plan's columns (the same SweptReference; tests/test_swept_reference_columns.py)
        from sim_world.reference.columns.swept import plan_columns

        scn = world.scenario
        return plan_columns(world, scn.obj, scn.cost, scn.goal, sensed=sensed)

    def robot(self, report: object) -> tuple[NodeReport | None, dict[str, Any]]:
        bins = report if isinstance(report, SweptReport) else None
        if bins is None:
            return None, {"costs": [None] * BINS, "next": [None] * BINS, "hops": [None] * BINS}
        own = {
            "costs": list(bins.costs),
            "next": [None if n is None else list(n) for n in bins.next],
            "hops": list(bins.hops),
        }
        return bins.node_report(), own

    def path(
        self, reports: Mapping[int, Any], robots: Sequence[Mapping[str, Any]], start: int, goal: int
    ) -> tuple[list[int], list[State]]:
        states = follow_states({i: r for i, r in reports.items() if isinstance(r, SweptReport)}, start, goal)
        return robots_of(states), states

    def carry(
        self, world: World, path: Sequence[int], states: Sequence[Any] | None, reference: Planned | None
    ) -> dict[str, Any]:
        # the path's own links' moves alone where no reference was planned: the same moves (edge_moves
        # is the same per edge whatever else it is given), without planning every robot's
        from sim_world.reference.columns.swept import path_moves

        carried = np.empty((0, 3))
        if states:
            scn = world.scenario
            ref = (
                reference
                if isinstance(reference, SweptReference)
                else path_moves(world, scn.obj, scn.cost, states)
            )
            carried = swept_poses(world, states, truth_move(ref), ref.heading)
        return carry_block(carried, world.scenario.obj, world)

    def problems(
        self, result: Mapping[str, Any], world: World, reference: Planned | None
    ) -> tuple[list[str], SweptReference]:
        """Per (robot, bin) (sim_world.convergence.swept_mismatches); with scan noise, against the
        reference planned from the scans the robots sensed, in the result's `noise_epoch`, which
        `world` takes."""
        if world.scenario.noisy_scan:
            world.set_epoch(result.get("noise_epoch", 0))  # the robots planned from noisy scans
            ref = self.plan(world, sensed=True)
        else:
            ref = reference if isinstance(reference, SweptReference) else self.plan(world)
        bins = {
            r["id"]: _Bins(r["costs"], [None if n is None else (n[0], n[1]) for n in r["next"]])
            for r in result["robots"]
            if r["class"] is not None
        }
        return swept_mismatches(bins, ref), ref

    def guide(self, world: World, reports: Mapping[int, Any]) -> Any:
        from sim_world.transport.swept import SweptGuide  # (see PaperTruth.guide)

        return SweptGuide(world, reports)


SWEPT_TRUTH = SweptTruth()


def swept_poses(
    world: World,
    states: Sequence[State],
    move: Callable[[State, State], Move | None],
    heading: Callable[[State], float],
) -> Floats:
    """Poses of the swept model's motion along `states` ((robot, heading bin), start to goal), each move
    as move(a, b) says it goes (option A or B, its signed turn), heading(s) being state s's global
    heading [rad] (its robot's place.headings of the bin plus the robot's heading: SweptReference.heading)."""
    poses = world.poses()
    if not states:
        return np.empty((0, 3))
    out: list[tuple[float, float, float]] = [(*poses[states[0][0]][:2], heading(states[0]))]
    for a, b in itertools.pairwise(states):
        m = move(a, b)
        if m is None:
            raise ValueError(f"no admissible move from {a} to {b}")
        ua, ub = poses[a[0]], poses[b[0]]
        out += move_motion(ua[:2], ub[:2], m, heading(a), max_step=CUT_STEP, max_turn=CUT_TURN)[1:]
    return np.array(out, dtype=float)


def swept_reference_carry(world: World) -> tuple[SweptReference, list[State], dict[str, Any]]:
    """The swept reference on the world's ground truth (noise-free scans), its path from the
    scenario's start and that path's carry block."""
    scn = world.scenario
    ref = plan(world, scn.obj, scn.cost, scn.goal)
    path = ref.path(scn.start) if scn.start in ref.robots else []
    return ref, path, carry_block(swept_poses(world, path, ref.move, ref.heading), scn.obj, world)


@dataclass(frozen=True)
class TreeCarry:
    """Every move of a tree carried on ground truth (carry_tree)."""

    moves: int  # tree moves carried
    colliding: list[tuple[State, State, float]]  # (from, to, its least clearance [m])


def carry_tree(world: World, ref: SweptReference | None = None) -> TreeCarry:
    """Every move of the tree the robots plan from what they sensed (noise included; or `ref`), laid out
    as poses (swept_poses, sampled as the carry check samples a path) and checked against the true
    obstacles, doors and the arena's edge: the judge of the claim that no admitted move touches what the
    scans resolve (sim_world/resolution.py)."""
    scn = world.scenario
    if ref is None:
        ref = plan(world, scn.obj, scn.cost, scn.goal, sensed=True)
    obstacle = world.obstacle_geometry()
    colliding = []
    count = 0
    for a, b in sorted(ref.next.items()):
        if b is None:
            continue
        count += 1
        clear = float(
            clearances(
                swept_poses(world, [a, b], ref.move, ref.heading), scn.obj, obstacle, world.bounds
            ).min()
        )
        if clear <= 0.0:
            colliding.append((a, b, clear))
    return TreeCarry(count, colliding)
