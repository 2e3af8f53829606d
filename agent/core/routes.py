"""What every planner of the tree shares: routes, their order and the feasibility condition.

A route is (cost, hops, next hop, seq); best_route picks among candidates by cost (ties within
TIE_RELATIVE), then fewest hops, then lowest neighbour id. Feasibility is Babel's feasibility distance
(RFC 8966, 3.5; agent/core/paper/node.py explains the rule). Every shipped model's node plans with
these."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any, NamedTuple, TypeVar

# Two candidate routes whose costs differ by less than this (relative) are a tie: equal paths summed in
# a different order must not flip the tree on float noise.
TIE_RELATIVE = 1e-10


class Rule(str, Enum):
    PLAIN = "plain"  # the paper's recompute-from-neighbours rule alone
    FEASIBLE = "feasible"  # plus the feasibility condition and sequence numbers (agent/core/paper/node.py)


class Route(NamedTuple):
    """A route via one neighbour. A NamedTuple: the node weighs a dozen a round, as plain tuples of
    this layout, and a frozen dataclass takes far longer to build."""

    cost: float
    hops: int
    next_hop: int
    seq: int = 0


Candidate = TypeVar("Candidate", bound=tuple[Any, ...])  # laid out like a Route: (cost, hops, next_hop, ...)


def best_route(candidates: Sequence[Candidate]) -> Candidate | None:
    """The cheapest candidate; among equal costs the fewest hops, then the lowest neighbour id.

    Candidates are Routes or tuples laid out like them. Preferring fewer hops keeps the tree loop-free
    where edges cost nothing (alpha = 0 into SM robots): along a next-hop chain the hop count strictly
    falls.
    """
    return pick_route(candidates, min(r[0] for r in candidates)) if candidates else None


def pick_route(candidates: Sequence[Candidate], lowest: float) -> Candidate | None:
    """best_route() given the lowest cost among the candidates."""
    bound = lowest + abs(lowest) * TIE_RELATIVE
    best = None
    for r in candidates:  # the first of the fewest hops, then the lowest id, within the bound
        if r[0] <= bound and (best is None or (r[1], r[2]) < (best[1], best[2])):
            best = r
    return best


@dataclass(frozen=True)
class Feasibility:
    """The feasibility distance: what this node advertised, at its best, under the newest seq."""

    seq: int
    cost: float
    hops: int

    def after_advertising(self, route: Route) -> Feasibility:
        if route.seq > self.seq or (route.cost, route.hops) < (self.cost, self.hops):
            return Feasibility(route.seq, route.cost, route.hops)
        return self
