"""The Truth (sim_world/truth.py) of the swept model: its reference is Dijkstra over (robot, heading
bin) on ground truth (sim_world/swept_reference.py), its path a chain of (robot, bin) states followed
through the robots' per-bin next states, and the object is carried along it with each move as ground
truth has it (the reference's moves)."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from agent.core.swept.moves import BINS, Move
from agent.core.swept.node import SweptReport
from agent.core.types import NodeReport
from sim_world.carry import carry_block, swept_poses, turn
from sim_world.convergence import swept_mismatches
from sim_world.swept_reference import State, SweptReference, plan
from sim_world.truth import Planned
from sim_world.world import World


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


def truth_move(ref: SweptReference) -> Callable[[State, State], Move]:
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
        scn = world.scenario
        return plan(world, scn.obj, scn.cost, scn.goal, sensed=sensed)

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
        carried = np.empty((0, 3))
        if states:
            ref = reference if isinstance(reference, SweptReference) else self.plan(world)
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


SWEPT_TRUTH = SweptTruth()
