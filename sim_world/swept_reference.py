"""The centralized oracle of the swept model: Dijkstra over (robot, heading bin) on ground truth.

It takes the robots' true poses from the world and noise-free scans, and builds the product graph with
the very functions the agents use (agent/core/swept/moves.py): one robot's place, the moves between two
places. What it shares with SweptNode is thus only the model; the frames come from global poses and the
costs from a global search, not from rounds of messages.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from agent.core.classify import gamma
from agent.core.geometry import mod_pi
from agent.core.routes import TIE_RELATIVE
from agent.core.swept.moves import (
    BINS,
    Box,
    Move,
    Moves,
    Place,
    moved_points,
    moves,
    place,
    scan_margin,
    scan_points,
    swept_class,
    swept_theta_d,
    wire_scan,
)
from agent.core.types import CostParams, ObjectSpec, SafetyClass
from sim_world.graph import dijkstra
from sim_world.world import World

State = tuple[int, int]  # (robot id, heading bin)


@dataclass(frozen=True)
class SweptRobotTruth:
    id: int
    cls: SafetyClass
    theta_d: float | None  # [rad] global, in [0, pi)
    gamma: float
    heading: float  # [rad] the robot's own heading: bin k is place.headings[k] + heading, globally
    place: Place
    neighbors: tuple[int, ...]


@dataclass(frozen=True)
class SweptReference:
    robots: dict[int, SweptRobotTruth]
    cost: dict[State, float]  # every (robot, bin) with a route, the goal's fitting bins at 0
    next: dict[State, State | None]  # None at the goal's bins
    hops: dict[State, int]
    moves: dict[tuple[int, int], Moves]  # robot u, robot v: the moves from u's bins to v's
    hop_depth: int

    def heading(self, state: State) -> float:
        """The global heading [rad] of a (robot, bin) state."""
        robot = self.robots[state[0]]
        return robot.place.headings[state[1]] + robot.heading

    def move(self, a: State, b: State) -> Move | None:
        table = self.moves.get((a[0], b[0]))
        return None if table is None else table[a[1]][b[1]]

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


def plan(
    world: World, obj: ObjectSpec, params: CostParams, goal: int, *, sensed: bool = False
) -> SweptReference:
    """The swept tree on ground truth: the world's noise-free scans, inflated by the margin its scan's
    noise asks for (the agents', so both build the same graph where the noise happens to be small).
    With `sensed`, from the scans as the robots' readings carry them, noise included: the tree the
    swarm must build from what it sensed (the judge's); without noise the two are the same."""
    scan = world.scan
    if scan is None:
        raise ValueError("the swept model plans from range scans: the world has none")
    box = Box.inflated(obj, scan_margin(scan.beams, scan.max_range, scan.noise))
    ids = world.robot_ids()
    poses = world.poses()
    adjacency = world.neighbors()
    robots: dict[int, SweptRobotTruth] = {}
    scans = world.sensed_scans() if sensed else world.true_scans()
    # the beams as the robots send them (wire_scan), so that both plan from the same numbers
    points = {i: scan_points(wire_scan(scans[i]), scan.max_range) for i in ids}
    for i in ids:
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
