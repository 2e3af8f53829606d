"""The distributed Bellman-Ford node of paper 3.2, as a pure state machine.

Each round the node is handed its sensor reading and its neighbours' latest messages; it returns what
it now knows (a NodeReport for observers) and what it tells its neighbours (a StateMessage). There is
no clock, socket or event loop here: the synchronizer that decides when a round happens lives outside.

The cost-to-goal is recomputed from the neighbours' current costs every round instead of being kept as
a running minimum, so any change of the world washes out by itself. Recomputing alone can count up
slowly through stale routes after a link breaks, and forever in a region cut off from the goal, so by
default the node also applies Babel's feasibility condition (RFC 8966, 3.5) with goal-issued sequence
numbers:

- A route is (seq, cost, hops); the node remembers its feasibility distance FD = the smallest
  (cost, hops) it has advertised under the newest seq it has used.
- A neighbour's route is feasible if its seq is newer than FD's, or equal with a smaller (cost, hops).
  Costs can only fall under one seq, so no route can lead back through its own stale past: no loops,
  no counting.
- A node left without a feasible route retracts (advertises no cost) and raises `request`; requests
  spread to the goal, which answers with a newer seq, and that fresh seq floods back along the real
  paths. Cut-off regions simply stay retracted.
- Corrupted state washes out too: an FD from nowhere blocks only until the goal's seq passes it, and
  the goal jumps past any seq it is asked to exceed.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import Enum

from agent.core.classify import classify, gamma, theta_d
from agent.core.cost import edge_cost
from agent.core.types import Mission, NodeReport, SafetyClass, SensorReading, StateMessage

# Two candidate routes whose costs differ by less than this (relative) are a tie: equal paths summed in
# a different order must not flip the tree on float noise.
TIE_RELATIVE = 1e-10


class Rule(str, Enum):
    PLAIN = "plain"  # the paper's recompute-from-neighbours rule alone
    FEASIBLE = "feasible"  # plus the feasibility condition and sequence numbers described above


@dataclass(frozen=True)
class Route:
    cost: float
    hops: int
    next_hop: int
    seq: int = 0


def best_route(candidates: list[Route]) -> Route | None:
    """The cheapest candidate; among equal costs the fewest hops, then the lowest neighbour id.

    Preferring fewer hops keeps the tree loop-free where edges cost nothing (alpha = 0 into SM robots):
    along a next-hop chain the hop count strictly falls.
    """
    if not candidates:
        return None
    lowest = min(r.cost for r in candidates)
    bound = lowest + abs(lowest) * TIE_RELATIVE
    return min((r for r in candidates if r.cost <= bound), key=lambda r: (r.hops, r.next_hop))


@dataclass(frozen=True)
class Feasibility:
    """The feasibility distance: what this node advertised, at its best, under the newest seq."""

    seq: int
    cost: float
    hops: int

    def admits(self, msg: StateMessage) -> bool:
        assert msg.cost is not None
        return msg.seq > self.seq or (msg.seq == self.seq and (msg.cost, msg.hops) < (self.cost, self.hops))

    def after_advertising(self, route: Route) -> Feasibility:
        if route.seq > self.seq or (route.cost, route.hops) < (self.cost, self.hops):
            return Feasibility(route.seq, route.cost, route.hops)
        return self


class BellmanFordNode:
    """One robot's planner state. Knows its own id, the mission, and nothing global.

    Round 0 is a step with an empty inbox: only the goal then has a cost (zero).
    """

    def __init__(self, node_id: int, mission: Mission, rule: Rule = Rule.FEASIBLE) -> None:
        self.id = node_id
        self.mission = mission
        self.rule = rule
        self.is_goal = node_id == mission.goal
        self.seq = 0  # the goal's own counter; elsewhere the seq of the current route
        self.fd: Feasibility | None = None  # None until the first route: then anything is feasible

    def step(
        self, round_no: int, reading: SensorReading, inbox: Mapping[int, StateMessage]
    ) -> tuple[NodeReport, StateMessage]:
        obj, params = self.mission.obj, self.mission.cost
        cls = classify(reading.obstacle_range, obj)
        own_theta = theta_d(reading.obstacle_bearing) if cls is SafetyClass.SM else None
        heard = [(nb, inbox[nb.id]) for nb in reading.neighbors if nb.id in inbox]
        feasible_only = self.rule is Rule.FEASIBLE

        route: Route | None = None
        request = False
        if cls is SafetyClass.U:
            route = None  # never part of the tree, not even as the goal
        elif self.is_goal:
            asked = [m.seq for _, m in heard if m.request and m.seq >= self.seq]
            if asked:
                self.seq = max(asked) + 1
            route = Route(0.0, 0, -1, self.seq)
        else:
            candidates: list[Route] = []
            offers: list[tuple[Route, StateMessage]] = []
            for nb, msg in heard:
                if msg.cost is None:
                    continue
                # The neighbour's orientation is in its own frame; rotate it into ours.
                nb_theta = None if msg.theta_d is None else msg.theta_d + nb.rel_heading
                w = edge_cost(cls, own_theta, msg.cls, nb_theta, nb.range, params)
                if w is None:
                    continue
                r = Route(w + msg.cost, msg.hops + 1, nb.id, msg.seq)
                offers.append((r, msg))
                if not feasible_only or self.fd is None or self.fd.admits(msg):
                    candidates.append(r)
            route = best_route(candidates)
            if feasible_only:
                request = self._update_feasibility(route, heard)
                # A refused route that beats ours would stay refused until the seq moves on: ask for
                # a newer one (RFC 8966, 3.8.2.2), or the tree could settle short of the optimum.
                fd = self.fd
                refused = [r for r, m in offers if fd is not None and m.seq == fd.seq and not fd.admits(m)]
                better = best_route(refused)
                if route is not None and better is not None and better.cost < route.cost * (1 - TIE_RELATIVE):
                    request = True

        next_hop = route.next_hop if route is not None and route.next_hop >= 0 else None
        report = NodeReport(
            id=self.id,
            round=round_no,
            cls=cls,
            gamma=gamma(reading.obstacle_range, obj),
            theta_d=own_theta,
            cost=route.cost if route is not None else None,
            next_hop=next_hop,
            hops=route.hops if route is not None else None,
            neighbors=tuple(nb.id for nb in reading.neighbors),
            seq=self.seq,
            request=request,
        )
        message = StateMessage(
            round=round_no,
            cls=cls,
            cost=report.cost,
            theta_d=own_theta,
            hops=report.hops or 0,
            seq=self.seq,
            request=request,
        )
        return report, message

    def _update_feasibility(self, route: Route | None, heard: list) -> bool:
        """Advance FD and seq after choosing `route`; True if this node asks the goal for a newer seq."""
        if route is not None:
            self.seq = route.seq
            self.fd = (
                Feasibility(route.seq, route.cost, route.hops)
                if self.fd is None
                else self.fd.after_advertising(route)
            )
            # Pass a request on toward the goal, unless this route already answers it. Only requests
            # from farther out (more hops, or no route) go on, so requests run downhill to the goal
            # and two neighbours cannot keep one alive by echoing it to each other.
            return any(
                m.request and m.seq >= self.seq and (m.cost is None or m.hops > route.hops) for _, m in heard
            )
        if self.fd is None:
            return False  # never routed: nothing is stale, the goal's first wave is still coming
        # Retracted: ask for a seq newer than the one this node's stale routes carry.
        self.seq = self.fd.seq
        return True
