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

import math
from collections.abc import Mapping
from typing import NamedTuple

from agent.core.classify import classify, gamma, theta_d
from agent.core.paper.cost import EdgeCost, edge_cost
from agent.core.paper.witness import Seen, hits, refutes, refutes_theta, seen
from agent.core.routes import TIE_RELATIVE, Feasibility, Route, Rule, pick_route
from agent.core.types import Mission, NodeReport, SafetyClass, SensorReading, StateMessage

# What _decide works out: the NodeReport fields after (id, round), the StateMessage fields after round.
_Said = tuple[
    SafetyClass, float, float | None, float | None, int | None, int | None, tuple[int, ...], int, bool
]
_Told = tuple[SafetyClass, float | None, float | None, int, int, bool]


_U, _SM, _FEASIBLE = SafetyClass.U, SafetyClass.SM, Rule.FEASIBLE  # enum lookups are slow attribute lookups
_CLASS, _THETA = 1, 2  # what our readings refute of a neighbour's claim (witness.py)


class _View(NamedTuple):
    """What a node makes of one sensor reading, kept while the reading stays the same object."""

    cls: SafetyClass
    gamma: float
    theta_d: float | None
    ids: tuple[int, ...]
    seen: tuple[Seen, ...]  # per neighbour: what our readings bound of it (agent/core/paper/witness.py)


class BellmanFordNode:
    """One robot's planner state. Knows its own id, the mission, and nothing global.

    Round 0 is a step with an empty inbox: only the goal then has a cost (zero).
    """

    def __init__(
        self, node_id: int, mission: Mission, rule: Rule = Rule.FEASIBLE, edge: EdgeCost = edge_cost
    ) -> None:
        self.id = node_id
        self.mission = mission
        self.rule = rule
        self._edge_cost = edge  # w(u, v): Table 1, or another model's of the same kind
        self.is_goal = node_id == mission.goal
        self.seq = 0  # the goal's own counter; elsewhere the seq of the current route
        self.fd: Feasibility | None = None  # None until the first route: then anything is feasible
        self._reading: SensorReading | None = None
        self._view: _View | None = None
        # Edge cost per neighbour of the current reading (by position), as (its cls, its theta_d, w,
        # what our readings refute of its claim: _CLASS, _THETA or 0): sensors hand the same reading
        # round after round, and neighbours rarely change class or theta.
        self._edges: list[tuple[SafetyClass, float | None, float | None, int] | None] = []
        # The offers of the last step whose claimed class, or theta_d, our readings refuted (witness.py)
        self.refuted = 0
        self.theta_refuted = 0
        # next_hop_every > 1: the next hop we keep, and for how many rounds we have (at most
        # next_hop_every); a better route waits until then, unless the kept one stops offering
        self._every = mission.next_hop_every
        self._next: int | None = None
        self._kept = 0
        # (inputs, seq and fd after, report and message fields, refuted (class, theta), next hop kept
        # and rounds)
        self._memo: tuple[object, int, Feasibility | None, _Said, _Told, int, int, int | None, int] | None = (
            None
        )

    def set_mission(self, mission: Mission) -> None:
        """A new mission (the object measured anew): the robot reclassifies from its readings with it;
        its route state (seq, feasibility distance, next hop kept) stays, as after a new reading."""
        self.mission = mission
        self._every = mission.next_hop_every
        self._view = None

    def _see(self, reading: SensorReading) -> _View:
        view = self._view
        if reading is not self._reading or view is None:
            obj = self.mission.obj
            cls = classify(reading.obstacle_range, obj)
            points, reach = hits(reading), obj.max_dim / 2.0  # no bound above MaxDim/2 refutes anything
            view = self._view = _View(
                cls,
                gamma(reading.obstacle_range, obj),
                theta_d(reading.obstacle_bearing) if cls is _SM else None,
                tuple(nb.id for nb in reading.neighbors),
                tuple(seen(reading, nb, points, reach) for nb in reading.neighbors),
            )
            self._reading = reading
            self._edges = [None] * len(reading.neighbors)
            self._memo = None
        return view

    def _edge(self, view: _View, k: int, cls: SafetyClass, theta: float | None) -> float | None:
        """w(self, j) to the k-th neighbour j of class cls and orientation theta (in j's own frame);
        None also where our readings refute its class or its theta_d."""
        assert self._reading is not None, "called after _see()"
        nb = self._reading.neighbors[k]
        obj = self.mission.obj
        if refutes(cls, view.seen[k], obj):
            self._edges[k] = (cls, theta, None, _CLASS)
            return None
        nb_theta = None if theta is None else theta + nb.rel_heading  # turned into our frame
        if cls is _SM and nb_theta is not None and refutes_theta(nb_theta, view.seen[k], obj):
            self._edges[k] = (cls, theta, None, _THETA)
            return None
        w = self._edge_cost(view.cls, view.theta_d, cls, nb_theta, nb.range, self.mission.cost)
        self._edges[k] = (cls, theta, w, 0)
        return w

    def step(
        self, round_no: int, reading: SensorReading, inbox: Mapping[int, StateMessage]
    ) -> tuple[NodeReport, StateMessage]:
        view = self._see(reading)
        heard = [inbox.get(j) for j in view.ids]  # by position in the reading, None: not heard
        # A pure step fed what it was fed last round says what it said then, with the round moved on;
        # once the wave has passed that is most rounds, and comparing is much cheaper than recomputing.
        inputs = ([None if m is None else m[1:] for m in heard], self.seq, self.fd, self.rule, self._next,
                  self._kept)  # fmt: skip
        memo = self._memo
        if memo is not None and memo[0] == inputs:
            _, self.seq, self.fd, said, told, self.refuted, self.theta_refuted, self._next, self._kept = memo
        else:
            self.refuted = self.theta_refuted = 0
            said, told = self._decide(view, heard)
            self._memo = (inputs, self.seq, self.fd, said, told, self.refuted, self.theta_refuted, self._next,
                          self._kept)  # fmt: skip
        return NodeReport(self.id, round_no, *said), StateMessage(round_no, *told)

    def _decide(self, view: _View, heard: list[StateMessage | None]) -> tuple[_Said, _Told]:
        """This round's NodeReport fields after (id, round), and its StateMessage fields after round."""
        cls = view.cls
        route: Route | None = None
        request = False
        if cls is _U:
            route = None  # never part of the tree, not even as the goal
        elif self.is_goal:
            asked = [m.seq for m in heard if m is not None and m.request and m.seq >= self.seq]
            if asked:
                self.seq = max(asked) + 1
            route = Route(0.0, 0, -1, self.seq)
        else:
            route, request = self._choose(view, heard)

        if route is None:
            cost = next_hop = hops = None
        else:
            cost, hops = route.cost, route.hops
            next_hop = route.next_hop if route.next_hop >= 0 else None
        if self._every > 1:
            self._kept = min(self._kept + 1, self._every) if next_hop == self._next else 1
            self._next = next_hop
        theta, seq = view.theta_d, self.seq
        said = (cls, view.gamma, theta, cost, next_hop, hops, view.ids, seq, request)
        return said, (cls, cost, theta, hops or 0, seq, request)

    def _choose(self, view: _View, heard: list[StateMessage | None]) -> tuple[Route | None, bool]:
        """This round's route from the neighbours' offers, and whether to ask the goal for a newer seq."""
        feasible_only = self.rule is _FEASIBLE
        fd = self.fd if feasible_only else None  # None admits every offer
        if fd is not None:
            fd_seq, fd_cost, fd_hops = fd.seq, fd.cost, fd.hops
        edges = self._edges
        offers = []  # (cost, hops, next_hop, seq, its cost, its hops) via every neighbour with a route
        candidates = []  # the feasible ones
        refused = []  # offers of FD's seq that FD refuses
        asking = []  # messages that carry a request
        lowest = refused_lowest = math.inf
        for k, msg in enumerate(heard):
            if msg is None:
                continue
            _, m_cls, m_cost, m_theta, m_hops, m_seq, m_request = msg
            if m_request:
                asking.append(msg)
            if m_cost is None:
                continue
            known = edges[k]  # inlined lookup of the edge cost: this loop is most of a robot's round
            if known is None or known[0] is not m_cls or known[1] != m_theta:
                self._edge(view, k, m_cls, m_theta)
                known = edges[k]
                assert known is not None
            w = known[2]
            if w is None:
                why = known[3]
                if why:
                    if why == _CLASS:
                        self.refuted += 1
                    else:
                        self.theta_refuted += 1
                continue
            offer = (w + m_cost, m_hops + 1, view.ids[k], m_seq, m_cost, m_hops)
            offers.append(offer)
            # feasible: a newer seq than FD's, or FD's seq with a smaller (cost, hops)
            if (
                fd is None
                or m_seq > fd_seq
                or (m_seq == fd_seq and (m_cost < fd_cost or (m_cost == fd_cost and m_hops < fd_hops)))
            ):
                candidates.append(offer)
                if offer[0] < lowest:  # noqa: PLR1730 - cheaper than min() in this loop
                    lowest = offer[0]
            elif m_seq == fd_seq:
                refused.append(offer)
                if offer[0] < refused_lowest:  # noqa: PLR1730
                    refused_lowest = offer[0]
        best = pick_route(candidates, lowest)
        kept = self._next
        if best is not None and kept is not None and best[2] != kept and self._kept < self._every:
            best = next((o for o in candidates if o[2] == kept), best)  # its feasible offer, if it has one
        route = None if best is None else Route(best[0], best[1], best[2], best[3])
        if not feasible_only:
            return route, False
        request = self._update_feasibility(route, asking)
        if route is not None and not request:
            # A refused route that beats ours would stay refused until the seq moves on: ask for a
            # newer one (RFC 8966, 3.8.2.2), or the tree could settle short of the optimum.
            if self.fd is not fd:  # FD moved: refuse again by the new one
                fd = self.fd
                assert fd is not None
                refused = [o for o in offers if o[3] == fd.seq and not (o[4], o[5]) < (fd.cost, fd.hops)]
                refused_lowest = min((o[0] for o in refused), default=math.inf)
            threshold = route.cost * (1 - TIE_RELATIVE)
            if refused_lowest < threshold:  # else nothing refused can beat ours: skip the tie rules
                better = pick_route(refused, refused_lowest)
                request = better is not None and better[0] < threshold
        return route, request

    def _update_feasibility(self, route: Route | None, asking: list[StateMessage]) -> bool:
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
            return bool(asking) and any(
                m.seq >= self.seq and (m.cost is None or m.hops > route.hops) for m in asking
            )
        if self.fd is None:
            return False  # never routed: nothing is stale, the goal's first wave is still coming
        # Retracted: ask for a seq newer than the one this node's stale routes carry.
        self.seq = self.fd.seq
        return True
