"""The swept model's reference planner as columns: sim_world/reference/swept.py `plan` (the
specification) with every link's move table from agent/core/swept/move_columns.py (moves() as
columns, cell for cell the same) and scipy's Dijkstra over (robot, bin) states.

It returns the same SweptReference, float for float. The robots' places and classes are plan's own
(robot_truths); each link's frame is computed per link as plan computes it; the costs are the same
sums along the same shortest paths (a state's cost is the least of its moves' cost plus the next
state's, whichever search finds it); the hops are the fewest among the exactly shortest paths (a
search over the tight moves, which is what plan's search breaks its ties by), and the next state the
one of fewest hops, then the lowest (id, bin), among the moves within TIE_RELATIVE of the best.
tests/test_swept_reference_columns.py drives both on every shipped world.

Independent of the swarm all the same: the tables come from ground-truth poses and the world's
scans, not from any robot's reading or message, and the search is global, not rounds of messages;
what it shares with the robots is the model, as plan does (moves() is the specification of both).
Its `moves` are read row by row (MoveTables), not made as one dict of tuples.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import overload

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from agent.core.routes import TIE_RELATIVE
from agent.core.swept.move_columns import MoveColumns, edge_moves
from agent.core.swept.moves import Move
from agent.core.swept.place import BINS, Box
from agent.core.types import CostParams, ObjectSpec
from sim_world.reference.swept import Moving, State, SweptReference, SweptRobotTruth, robot_truths
from sim_world.world import World


class MoveTables(Mapping[tuple[int, int], Sequence[Sequence[Move | None]]]):
    """SweptReference.moves as columns: (u, v) -> u's moves into v, [h][h'], each Move made when it is
    read (the judge and the carry read one per bin; a dict of every table would take longer to make
    than the plan)."""

    def __init__(self, links: list[tuple[int, int]], cols: MoveColumns) -> None:
        self.cols = cols
        self._links = links
        self._at = {link: e for e, link in enumerate(links)}

    def __getitem__(self, link: tuple[int, int]) -> _Table:
        return _Table(self.cols, self._at[link])

    def __iter__(self) -> Iterator[tuple[int, int]]:
        return iter(self._links)

    def __len__(self) -> int:
        return len(self._links)


class _Table(Sequence["_Row"]):
    """One link's moves by u's bin h (rows of MoveColumns.cell), as moves() gives them."""

    def __init__(self, cols: MoveColumns, e: int) -> None:
        self._cols, self._e = cols, e

    @overload
    def __getitem__(self, h: int) -> _Row: ...
    @overload
    def __getitem__(self, h: slice) -> Sequence[_Row]: ...
    def __getitem__(self, h: int | slice) -> _Row | Sequence[_Row]:
        if isinstance(h, slice):
            return [self[k] for k in range(BINS)[h]]
        return _Row(self._cols, self._e, _bin(h))

    def __len__(self) -> int:
        return BINS


class _Row(Sequence[Move | None]):
    """One link's moves from u's bin h, by v's bin h'."""

    def __init__(self, cols: MoveColumns, e: int, h: int) -> None:
        self._cols, self._e, self._h = cols, e, h

    @overload
    def __getitem__(self, h2: int) -> Move | None: ...
    @overload
    def __getitem__(self, h2: slice) -> Sequence[Move | None]: ...
    def __getitem__(self, h2: int | slice) -> Move | None | Sequence[Move | None]:
        if isinstance(h2, slice):
            return [self[k] for k in range(BINS)[h2]]
        return self._cols.cell(self._e, self._h, _bin(h2))

    def __len__(self) -> int:
        return BINS


def _bin(h: int) -> int:
    if not -BINS <= h < BINS:
        raise IndexError(h)
    return h % BINS


def _link_moves(
    world: World,
    box: Box,
    robots: Mapping[int, SweptRobotTruth],
    links: list[tuple[int, int]],
    params: CostParams,
) -> MoveColumns:
    """The move tables of these links (u, v), each in u's frame as plan has it."""
    poses = world.poses()
    frames, us, vs = [], [], []
    for u, v in links:
        xu, yu, th = poses[u]
        c, s = math.cos(th), math.sin(th)
        xv, yv, tv = poses[v]
        frames.append((c * (xv - xu) + s * (yv - yu), -s * (xv - xu) + c * (yv - yu), tv - th))
        us.append(robots[u].place)
        vs.append(robots[v].place)
    dx, dy, phi = np.array(frames, float).reshape(-1, 3).T
    return edge_moves(us, vs, dx, dy, phi, [box] * len(us), params)


@dataclass(frozen=True)
class PathMoves(Moving):
    """The moves along a path of states and their headings, as the path's robots' reference has them."""

    robots: dict[int, SweptRobotTruth]
    moves: MoveTables


def path_moves(world: World, obj: ObjectSpec, params: CostParams, states: Sequence[State]) -> PathMoves:
    """plan_columns(world, obj, params, goal)'s move and heading of the states along `states`, from
    the truths of its robots and the move tables of its links alone (a link the world has not: no
    move, as in the reference)."""
    ids = sorted({rid for rid, _ in states})
    box, robots, _ = robot_truths(world, obj, ids=ids)
    adjacency = world.neighbors()
    links = sorted({(a[0], b[0]) for a, b in itertools.pairwise(states) if b[0] in adjacency[a[0]]})
    return PathMoves(robots, MoveTables(links, _link_moves(world, box, robots, links, params)))


def plan_columns(
    world: World, obj: ObjectSpec, params: CostParams, goal: int, *, sensed: bool = False
) -> SweptReference:
    """sim_world/reference/swept.py plan(world, obj, params, goal, sensed=sensed), as columns."""
    box, robots, _ = robot_truths(world, obj, sensed=sensed)
    ids = world.robot_ids()
    pos = {i: k for k, i in enumerate(ids)}
    adjacency = world.neighbors()
    links = [(u, v) for u in ids for v in adjacency[u]]
    cols = _link_moves(world, box, robots, links, params)

    # states by position: k * BINS + bin, in the order of (id, bin)
    n = len(ids) * BINS
    src_pos = np.array([pos[u] for u, _ in links], np.int64)
    dst_pos = np.array([pos[v] for _, v in links], np.int64)
    e_i, h_i, h2_i = np.nonzero(~np.isnan(cols.cost))
    frm = src_pos[e_i] * BINS + h_i  # a move from state frm into state to, of weight w
    to = dst_pos[e_i] * BINS + h2_i
    w = cols.cost[e_i, h_i, h2_i]
    cost = np.full(n, np.inf)
    hops = np.full(n, -1, np.int64)
    sources = [pos[goal] * BINS + k for k in robots[goal].place.fitting] if goal in robots else []
    if sources:
        # from the goal's bins over reversed moves: C(s) = min over moves s -> t of w + C(t)
        reverse = csr_matrix((w, (to, frm)), shape=(n, n))
        cost = np.asarray(dijkstra(reverse, indices=sources, min_only=True), dtype=float)
        tight = np.isfinite(cost[to]) & (cost[to] + w == cost[frm])
        on_tight = csr_matrix((np.ones(int(tight.sum())), (to[tight], frm[tight])), shape=(n, n))
        depth = np.asarray(dijkstra(on_tight, indices=sources, min_only=True, unweighted=True), dtype=float)
        hops = np.where(np.isfinite(depth), depth, -1).astype(np.int64)
    reached = hops >= 0

    # the next state: among the moves within the tie bound of the best, fewest hops, then lowest state
    goal_at = pos.get(goal, -1)
    cand = reached[frm] & reached[to] & (frm // BINS != goal_at)
    cf, ct = frm[cand], to[cand]
    total = w[cand] + cost[ct]
    bound = cost[cf] + np.abs(cost[cf]) * TIE_RELATIVE
    ok = total <= bound
    cf, ct = cf[ok], ct[ok]
    order = np.lexsort((ct, hops[ct], cf))
    first = np.unique(cf[order], return_index=True)[1]
    nxt_of = np.full(n, -1, np.int64)
    nxt_of[cf[order][first]] = ct[order][first]

    id_arr = np.array(ids, np.int64)
    states = np.flatnonzero(reached)
    keys: list[State] = list(zip(id_arr[states // BINS].tolist(), (states % BINS).tolist(), strict=True))
    cost_d = dict(zip(keys, cost[states].tolist(), strict=True))
    hops_d = dict(zip(keys, hops[states].tolist(), strict=True))
    nxt: dict[State, State | None] = {}
    for key, t in zip(keys, nxt_of[states].tolist(), strict=True):
        nxt[key] = None if t < 0 else (int(id_arr[t // BINS]), t % BINS)
    depth_max = int(hops[states].max()) if len(states) else 0
    return SweptReference(robots, cost_d, nxt, hops_d, MoveTables(links, cols), depth_max)
