"""Bellman-Ford over (robot, heading bin) for the swept model, as a pure state machine.

The same protocol as agent/core/paper/node.py, one level finer: each robot holds a cost, a next hop
(robot, bin) and a hop count for each of its own heading bins (agent/core/swept/moves.py), the goal holds
cost 0 at every bin where the object fits, and a bin's cost is the cheapest admissible move into a
neighbour's bin plus that bin's cost. The feasibility rule is node.py's with a distance FD per bin and
one goal-issued seq per robot:

- A bin whose best route carries an older seq than the robot's newest is not advertised this round: the
  message has one seq, and a stale route sent under a newer seq could lead back through its own past.
  The seq flood reaches such bins a round or two later.
- A bin left without a feasible route asks for a newer seq only when one would admit an offer it has:
  one refused under its FD's seq, or any, when no neighbour says a route under a seq as new as its FD's
  (an FD of a seq the goal never issued, from corrupted state, would block it for good otherwise).
  With no admissible offer at all (a heading no move reaches) a new seq cannot help, and asking would
  make the goal count its seq up for ever. And it asks only when its FD is of the robot's newest seq:
  an older FD waits for the flood of the seq the robot holds, which reaches its neighbours a round
  later. Asking then was a request cycle that never settled (the goal's answer floods, a robot
  withdraws for a round the bins whose routes still carry the older seq, the bins behind them are
  left with refused offers and ask again: docs/transport.md, "The object changes").
- Requests pass on toward the goal from farther out only, measured by the robot's fewest hops over its
  bins (that falls strictly along the best bin's next hops), so they run downhill as in node.py.
- With the mission's next_hop_every > 1 each bin keeps its next hop (robot, bin) as node.py keeps its
  one (reading note 11): a better route waits until the kept one has been kept that many rounds,
  unless the kept one stops offering a feasible route.

Neighbours need each other's obstacle points for the move test, so the message carries the sender's
beams (wire_scan: rounded to millimetres), from which a receiver gets the points with its own reading's
scan range (every robot has the same scanner); a robot plans its own place from the same rounded beams,
so that its neighbours and the reference see what it sees. Moves to a neighbour are worked out once per
reading and per beams.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import NamedTuple

from agent.core.classify import gamma
from agent.core.routes import TIE_RELATIVE, Feasibility, Route, Rule, best_route
from agent.core.swept.moves import neighbour_moves
from agent.core.swept.place import (
    BINS,
    Box,
    Place,
    place,
    reading_box,
    scan_points,
    swept_class,
    swept_theta_d,
    wire_scan,
)
from agent.core.types import Mission, NodeReport, SafetyClass, SensorReading

Offers = tuple[tuple[tuple[int, float], ...], ...]  # per own bin h: (neighbour's bin h', move cost)
_Held = tuple[tuple[int | None, ...], tuple[int, ...]]  # per bin: the next hop kept, and for how many rounds


class SweptMessage(NamedTuple):
    """What a robot tells its neighbours each round in the swept model; all in the sender's frame."""

    round: int
    costs: tuple[float | None, ...]  # per own bin; None: the object does not fit there or no route
    hops: tuple[int, ...]  # per own bin: hops of that bin's route (0 without one)
    seq: int = 0  # goal-issued route sequence number, one per robot
    request: bool = False  # asks the goal for a sequence number newer than seq
    scan: tuple[float, ...] = ()  # [m] the sender's beams (wire_scan), which the move test needs


class SweptReport(NamedTuple):
    """What a swept node knows after a round, for observers. Own frame only."""

    id: int
    round: int
    cls: SafetyClass  # by the swept model (agent/core/swept/moves.py, swept_class)
    gamma: float
    theta_d: float | None  # [rad] SM only: the fitting heading nearest the paper's theta_d
    costs: tuple[float | None, ...]  # per own bin
    next: tuple[tuple[int, int] | None, ...]  # per own bin: (neighbour id, its bin)
    hops: tuple[int | None, ...]  # per own bin
    neighbors: tuple[int, ...] = ()
    seq: int = 0
    request: bool = False

    def node_report(self) -> NodeReport:
        """The robot's best bin as a paper-style report (monitors and pictures that show one cost)."""
        routed = [k for k in range(BINS) if self.costs[k] is not None]
        best = min(routed, key=lambda k: (self.costs[k], self.hops[k], k), default=None)
        nxt = None if best is None else self.next[best]
        return NodeReport(
            self.id,
            self.round,
            self.cls,
            self.gamma,
            self.theta_d,
            None if best is None else self.costs[best],
            None if nxt is None else nxt[0],
            None if best is None else self.hops[best],
            self.neighbors,
            self.seq,
            self.request,
        )

    def settled_state(self) -> tuple[object, ...]:
        """What must stay unchanged for its changed round to stay: every bin's cost and next state,
        the seq and the request (NodeReport.settled_state, per bin)."""
        return (self.costs, self.next, self.seq, self.request)


class _View(NamedTuple):
    """What a node makes of one sensor reading, kept while the reading stays the same object."""

    box: Box  # the object inflated by this reading's scan margin
    scan: tuple[float, ...]  # the reading's beams as the message carries them (wire_scan)
    place: Place
    cls: SafetyClass
    gamma: float
    theta_d: float | None
    ids: tuple[int, ...]


_U = SafetyClass.U
_NONE_COSTS: tuple[float | None, ...] = (None,) * BINS
_NO_HOPS: tuple[int, ...] = (0,) * BINS


class SweptNode:
    """One robot's planner state in the swept model. Round 0 is a step with an empty inbox."""

    def __init__(self, node_id: int, mission: Mission, rule: Rule = Rule.FEASIBLE) -> None:
        self.id = node_id
        self.mission = mission
        self.rule = rule
        self.is_goal = node_id == mission.goal
        # witnessed classes and theta_d are the paper family's (agent/core/paper/witness.py)
        self.refuted = self.theta_refuted = 0
        self.seq = 0
        self.fd: list[Feasibility | None] = [None] * BINS  # per bin; None: anything is feasible
        self._reading: SensorReading | None = None
        self._view: _View | None = None
        # Per neighbour of the current reading (by position): its beams and the offers they allow.
        self._moves: list[tuple[tuple[float, ...], Offers] | None] = []
        # next_hop_every > 1, per bin: the next hop kept (id * BINS + its bin) and for how many rounds
        # (at most next_hop_every); a better route waits until then, unless the kept one stops offering
        self._every = mission.next_hop_every
        self._next: list[int | None] = [None] * BINS
        self._kept = [0] * BINS
        # (inputs, seq, FDs, next hops kept and rounds after, report, message)
        self._memo: tuple[object, int, list[Feasibility | None], _Held, SweptReport, SweptMessage] | None = (
            None
        )

    def set_mission(self, mission: Mission) -> None:
        """A new mission (the object measured anew): the robot's place is worked out again with it;
        its route state (seq, feasibility distances, next hops kept) stays, as after a new reading."""
        self.mission = mission
        self._every = mission.next_hop_every
        self._view = None

    def _see(self, reading: SensorReading) -> _View:
        view = self._view
        if reading is not self._reading or view is None:
            scan = wire_scan(reading.scan)
            box = reading_box(reading, self.mission.obj)
            p = place(scan_points(scan, reading.scan_range), box)
            cls = swept_class(p)
            view = self._view = _View(
                box,
                scan,
                p,
                cls,
                gamma(reading.obstacle_range, self.mission.obj),
                swept_theta_d(p, reading.obstacle_bearing),
                tuple(nb.id for nb in reading.neighbors),
            )
            self._reading = reading
            self._moves = [None] * len(reading.neighbors)
            self._memo = None
        return view

    def _offers_of(self, view: _View, k: int, scan: tuple[float, ...]) -> Offers:
        known = self._moves[k]
        if known is not None and known[0] == scan:
            return known[1]
        assert self._reading is not None, "called after _see()"
        v = place(scan_points(scan, self._reading.scan_range), view.box)
        table = neighbour_moves(view.place, v, self._reading.neighbors[k], view.box, self.mission.cost)
        offers = tuple(tuple((h2, m.cost) for h2, m in enumerate(row) if m is not None) for row in table)
        self._moves[k] = (scan, offers)
        return offers

    def step(
        self, round_no: int, reading: SensorReading, inbox: Mapping[int, SweptMessage]
    ) -> tuple[SweptReport, SweptMessage]:
        view = self._see(reading)
        heard = [inbox.get(j) for j in view.ids]
        inputs = ([None if m is None else m[1:] for m in heard], self.seq, tuple(self.fd), self.rule,
                  tuple(self._next), tuple(self._kept))  # fmt: skip
        memo = self._memo
        if memo is not None and memo[0] == inputs:
            _, self.seq, fd, (nxt, kept), said, told = memo
            self.fd, self._next, self._kept = list(fd), list(nxt), list(kept)
            return said._replace(round=round_no), told._replace(round=round_no)
        routes, request = self._decide(view, heard)
        if self._every > 1:
            self._keep(routes)
        said, told = self._say(round_no, view, routes, request)
        self._memo = (inputs, self.seq, list(self.fd), (tuple(self._next), tuple(self._kept)), said, told)
        return said, told

    def _keep(self, routes: Sequence[Route | None]) -> None:
        """Count the rounds each bin has kept its next hop (node.py's, per bin)."""
        for h, r in enumerate(routes):
            nxt = None if r is None or r.next_hop < 0 else r.next_hop
            self._kept[h] = min(self._kept[h] + 1, self._every) if nxt == self._next[h] else 1
            self._next[h] = nxt

    def _say(
        self, round_no: int, view: _View, routes: Sequence[Route | None], request: bool
    ) -> tuple[SweptReport, SweptMessage]:
        costs = tuple(None if r is None else r.cost for r in routes)
        hops = tuple(None if r is None else r.hops for r in routes)
        nxt = tuple(
            None if r is None or r.next_hop < 0 else (r.next_hop // BINS, r.next_hop % BINS) for r in routes
        )
        said = SweptReport(
            self.id,
            round_no,
            view.cls,
            view.gamma,
            view.theta_d,
            costs,
            nxt,
            hops,
            view.ids,
            self.seq,
            request,
        )
        told = SweptMessage(round_no, costs, tuple(h or 0 for h in hops), self.seq, request, view.scan)
        return said, told

    def _decide(self, view: _View, heard: list[SweptMessage | None]) -> tuple[list[Route | None], bool]:
        if view.cls is _U:
            return [None] * BINS, False
        if self.is_goal:
            asked = [m.seq for m in heard if m is not None and m.request and m.seq >= self.seq]
            if asked:
                self.seq = max(asked) + 1
            fitting = set(view.place.fitting)
            return [Route(0.0, 0, -1, self.seq) if k in fitting else None for k in range(BINS)], False
        return self._choose(view, heard)

    def _choose(self, view: _View, heard: list[SweptMessage | None]) -> tuple[list[Route | None], bool]:
        feasible_only = self.rule is Rule.FEASIBLE
        # (cost, hops, next (id * BINS + bin), seq, its cost, its hops) per own bin
        offers: list[list[tuple[float, int, int, int, float, int]]] = [[] for _ in range(BINS)]
        asking = []
        ahead = -1  # the newest seq a neighbour says a route under
        for k, msg in enumerate(heard):
            if msg is None:
                continue
            if msg.request:
                asking.append(msg)
            if all(c is None for c in msg.costs):
                continue
            ahead = max(ahead, msg.seq)
            base = view.ids[k] * BINS
            for h, row in enumerate(self._offers_of(view, k, msg.scan)):
                for h2, w in row:
                    c = msg.costs[h2]
                    if c is not None:
                        offers[h].append((w + c, msg.hops[h2] + 1, base + h2, msg.seq, c, msg.hops[h2]))

        chosen: list[Route | None] = []
        refused: list[list[tuple[float, int, int, int, float, int]]] = []
        stuck: list[bool] = []  # per bin: offers a newer seq would admit (refused, or all older than FD)
        for h in range(BINS):
            fd = self.fd[h] if feasible_only else None
            mine, no = [], []
            for o in offers[h]:
                if fd is None or o[3] > fd.seq or (o[3] == fd.seq and (o[4], o[5]) < (fd.cost, fd.hops)):
                    mine.append(o)
                elif o[3] == fd.seq:
                    no.append(o)
            best = best_route(mine)
            kept = self._next[h]
            if best is not None and kept is not None and best[2] != kept and self._kept[h] < self._every:
                best = next((o for o in mine if o[2] == kept), best)  # its feasible offer, if it has one
            chosen.append(None if best is None else Route(best[0], best[1], best[2], best[3]))
            refused.append(no)
            stuck.append(bool(no) or (bool(offers[h]) and fd is not None and fd.seq > ahead))
        if not feasible_only:
            self.seq = max((r.seq for r in chosen if r is not None), default=self.seq)
            return chosen, False
        return self._feasible(chosen, refused, stuck, asking)

    def _feasible(
        self,
        chosen: list[Route | None],
        refused: list[list[tuple[float, int, int, int, float, int]]],
        stuck: list[bool],
        asking: list[SweptMessage],
    ) -> tuple[list[Route | None], bool]:
        """The routes to advertise under one seq, FD advanced past them, and whether to ask for a newer seq."""
        newest = [r.seq for r in chosen if r is not None]
        stale = [fd.seq for fd in self.fd if fd is not None]
        self.seq = max(newest) if newest else max(stale, default=self.seq)
        routes: list[Route | None] = []
        request = False
        for h, r in enumerate(chosen):
            fd = self.fd[h]
            if r is not None and r.seq == self.seq:
                fd = self.fd[h] = (
                    Feasibility(r.seq, r.cost, r.hops) if fd is None else fd.after_advertising(r)
                )
                routes.append(r)
                # a refused route that beats ours stays refused until the seq moves on (RFC 8966, 3.8.2.2)
                threshold = r.cost * (1 - TIE_RELATIVE)
                request = request or any(
                    o[0] < threshold and o[3] == fd.seq and not (o[4], o[5]) < (fd.cost, fd.hops)
                    for o in refused[h]
                )
            else:
                routes.append(None)
                # an FD older than our seq: its refusals are of that older seq, which ours floods past
                request = request or (r is None and fd is not None and fd.seq >= self.seq and stuck[h])
        fewest = min((r.hops for r in routes if r is not None), default=None)
        if fewest is not None and not request:
            request = any(
                m.seq >= self.seq and (all(c is None for c in m.costs) or _fewest_hops(m) > fewest)
                for m in asking
            )
        return routes, request


def _fewest_hops(m: SweptMessage) -> int:
    return min(h for h, c in zip(m.hops, m.costs, strict=True) if c is not None)
