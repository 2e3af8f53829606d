"""The distributed Bellman-Ford node of paper 3.2, as a pure state machine.

Each round the node is handed its sensor reading and its neighbours' latest messages; it returns what
it now knows (a NodeReport for observers) and what it tells its neighbours (a StateMessage). There is
no clock, socket or event loop here: the synchronizer that decides when a round happens lives outside.

The cost-to-goal is recomputed from the neighbours' current costs every round instead of being kept as
a running minimum, so any change of the world (or a corrupted state) washes out by itself.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from agent.core.classify import classify, gamma, theta_d
from agent.core.cost import edge_cost
from agent.core.types import Mission, NodeReport, SafetyClass, SensorReading, StateMessage

# Two candidate routes whose costs differ by less than this (relative) are a tie: equal paths summed in
# a different order must not flip the tree on float noise.
TIE_RELATIVE = 1e-10


@dataclass(frozen=True)
class Route:
    cost: float
    hops: int
    next_hop: int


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


class BellmanFordNode:
    """One robot's planner state. Knows its own id, the mission, and nothing global.

    Round 0 is a step with an empty inbox: only the goal then has a cost (zero).
    """

    def __init__(self, node_id: int, mission: Mission) -> None:
        self.id = node_id
        self.mission = mission
        self.is_goal = node_id == mission.goal

    def step(
        self, round_no: int, reading: SensorReading, inbox: Mapping[int, StateMessage]
    ) -> tuple[NodeReport, StateMessage]:
        obj, params = self.mission.obj, self.mission.cost
        cls = classify(reading.obstacle_range, obj)
        own_theta = theta_d(reading.obstacle_bearing) if cls is SafetyClass.SM else None

        route: Route | None = None
        if cls is SafetyClass.U:
            route = None  # never part of the tree, not even as the goal
        elif self.is_goal:
            route = Route(0.0, 0, -1)
        else:
            candidates: list[Route] = []
            for nb in reading.neighbors:
                msg = inbox.get(nb.id)
                if msg is None or msg.cost is None:
                    continue
                # The neighbour's orientation is in its own frame; rotate it into ours.
                nb_theta = None if msg.theta_d is None else msg.theta_d + nb.rel_heading
                w = edge_cost(cls, own_theta, msg.cls, nb_theta, nb.range, params)
                if w is not None:
                    candidates.append(Route(w + msg.cost, msg.hops + 1, nb.id))
            route = best_route(candidates)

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
        )
        message = StateMessage(
            round=round_no, cls=cls, cost=report.cost, theta_d=own_theta, hops=report.hops or 0
        )
        return report, message
