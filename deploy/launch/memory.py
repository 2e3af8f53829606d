"""The in-memory transport: every robot's agent core in lock-step rounds over a shared bus.

This is the synchronous model that the alpha-synchronizer realises over Zenoh: in round r every robot
reads its neighbours' round r-1 messages, steps its node, and publishes. Messages go through the real
wire format, so sizes and validation are the same as on the network.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from agent.core.node import BellmanFordNode, Rule
from agent.core.types import Mission, NodeReport, StateMessage
from agent.core.wire import decode, encode
from agent.loss import MessageLoss
from agent.messages import QUIET_ROUNDS
from sim_world.convergence import quiet
from sim_world.events import Event, SetLoss
from sim_world.result import build_result, follow_path
from sim_world.world import World


@dataclass
class RoundStats:
    round: int
    changed: int  # robots whose cost, next hop, seq or request changed this round
    reachable: int  # robots with a cost


@dataclass
class Outcome:
    reports: dict[int, NodeReport]
    converged: bool
    rounds: int  # the last round in which anything changed
    messages: int  # deliveries: one per neighbour per broadcast
    bytes_sent: int
    wall_s: float
    trace: list[RoundStats] = field(default_factory=list)
    events: list[dict[str, Any]] = field(
        default_factory=list
    )  # per scenario event: when it fired, when it settled

    def result(self, world: World, transport: str = "memory") -> dict[str, Any]:
        """result.json for this run, assembled with the world's ground truth."""
        result = build_result(
            world,
            self.reports,
            converged=self.converged,
            rounds=self.rounds,
            messages=self.messages,
            bytes_sent=self.bytes_sent,
            wall_s=self.wall_s,
            transport=transport,
        )
        if self.events:
            result["events"] = self.events
        return result


class MemorySwarm:
    """Nodes plus the bus between them. The world is only asked for each robot's own-frame reading."""

    def __init__(self, world: World, mission: Mission, rule: Rule = Rule.FEASIBLE, seed: int = 0) -> None:
        self.world = world
        self.mission = mission
        self.rule = rule
        self._loss = MessageLoss(0.0, seed)  # of each delivery of each message
        # With loss every receiver has its own view of its neighbours; without, all share one.
        self._inbox_of: dict[int, dict[int, StateMessage]] = {}
        self.nodes: dict[int, BellmanFordNode] = {}
        self.inbox: dict[int, StateMessage] = {}  # latest decoded message per sender
        self.reports: dict[int, NodeReport] = {}
        self.round = -1
        self.messages = 0
        self.bytes_sent = 0
        self._sensed_version = -1
        self._content: dict[
            int, tuple[Any, ...]
        ] = {}  # message content without the round, to skip idle nodes
        self._dirty: set[int] = set()

    def _sync_membership(self) -> None:
        live = set(self.world.robot_ids())
        for gone in set(self.nodes) - live:
            del self.nodes[gone]
            self.inbox.pop(gone, None)
            self.reports.pop(gone, None)
            self._content.pop(gone, None)
            self._inbox_of.pop(gone, None)
        for new in live - set(self.nodes):
            self.nodes[new] = BellmanFordNode(new, self.mission, self.rule)

    @property
    def loss(self) -> float:
        """The probability that one delivery of one message is lost."""
        return self._loss.probability

    @loss.setter
    def loss(self, probability: float) -> None:
        self._loss.probability = probability

    def step(self) -> RoundStats:
        """One synchronous round for every live robot."""
        self.round += 1
        readings = self.world.sense_all()
        if self.world.version != self._sensed_version:
            self._sync_membership()
            self._sensed_version = self.world.version
            self._dirty = set(self.nodes)  # every reading may have changed
        changed = 0
        outgoing: dict[int, bytes] = {}
        # Every receiver would unwrap the 8-bit wire seq near its own; decoding once near the sender's
        # gives the same value as long as the swarm's seqs are within the wire's window.
        seqs: dict[int, int] = {}
        next_dirty: set[int] = set()
        for i in sorted(self.nodes):
            reading = readings[i]
            prev = self.reports.get(i)
            if i in self._dirty or prev is None or self.loss:
                inbox = self._inbox_of.setdefault(i, {}) if self.loss else self.inbox
                report, msg = self.nodes[i].step(self.round, reading, inbox)
                content = (msg.cls, msg.cost, msg.theta_d, msg.hops, msg.seq, msg.request)
                if content != self._content.get(i):
                    self._content[i] = content
                    next_dirty.update(nb.id for nb in reading.neighbors)
                if prev is None or prev.settled_state() != report.settled_state():
                    changed += 1
                self.reports[i] = report
            else:  # a pure node fed the same inputs says the same thing; only the round moves on
                self.reports[i] = prev._replace(round=self.round)
                msg = StateMessage(self.round, *self._content[i])
            payload = encode(msg)
            outgoing[i] = payload
            seqs[i] = msg.seq
            self.messages += len(reading.neighbors)
            self.bytes_sent += len(payload) * len(reading.neighbors)
        for i, payload in outgoing.items():
            msg = decode(payload, near_round=self.round, near_seq=seqs[i])
            self.inbox[i] = msg
            if self.loss:
                for nb in readings[i].neighbors:
                    if not self._loss.lost():  # a lost delivery leaves the older message
                        self._inbox_of.setdefault(nb.id, {})[i] = msg
        self._dirty = next_dirty
        reachable = sum(1 for r in self.reports.values() if r.cost is not None)
        return RoundStats(self.round, changed, reachable)

    def run_until_settled(
        self,
        *,
        max_rounds: int,
        quiet_rounds: int = QUIET_ROUNDS,
        on_round: Callable[[RoundStats], None] | None = None,
    ) -> tuple[bool, int, list[RoundStats]]:
        """Step until nothing changed for quiet_rounds rounds; returns (converged, last change, trace)."""
        trace: list[RoundStats] = []
        last_change = self.round
        start_round = self.round
        while self.round - start_round < max_rounds:
            stats = self.step()
            trace.append(stats)
            if on_round:
                on_round(stats)
            if stats.changed:
                last_change = stats.round
            elif quiet(stats.round, last_change, quiet_rounds):
                return True, last_change, trace
        return False, last_change, trace

    def advance_to(self, last: int) -> list[RoundStats]:
        """Step until round `last` has run (an event due at round last + 1 waits for it).

        A settled lock-step swarm whose inputs do not change says the same every round: no node
        steps, each repeats its message with the round moved on (step's idle branch). So once a round
        left no node with new input, no loss and no world change, the rounds before the last are
        counted rather than run, each with the deliveries and bytes of the round that went idle (a
        message's size does not depend on its round); the last one runs, so reports and inboxes
        carry its round. The result and round numbers are those of stepping every round, and an
        event's distant round costs no time."""
        trace: list[RoundStats] = []
        while self.round < last:
            messages, bytes_sent = self.messages, self.bytes_sent
            stats = self.step()
            trace.append(stats)
            skip = last - 1 - self.round
            if skip > 0 and not self._dirty and not self.loss and self.world.version == self._sensed_version:
                trace.extend(RoundStats(self.round + k, 0, stats.reachable) for k in range(1, skip + 1))
                self.round += skip
                self.messages += skip * (self.messages - messages)
                self.bytes_sent += skip * (self.bytes_sent - bytes_sent)
        return trace

    def fire(self, event: Event) -> None:
        if isinstance(event, SetLoss):
            if event.probability and not self.loss:
                self._inbox_of = {i: dict(self.inbox) for i in self.nodes}
            self.loss = event.probability
        else:
            event.apply(self.world)

    def path_now(self) -> tuple[list[int], float | None]:
        scn = self.world.scenario
        path = follow_path({i: r.next_hop for i, r in self.reports.items()}, scn.start, scn.goal)
        return path, (self.reports[scn.start].cost if path else None)


def run_memory(
    world: World,
    mission: Mission,
    *,
    events: tuple[Event, ...] = (),
    rule: Rule = Rule.FEASIBLE,
    max_rounds: int | None = None,
    on_round: Callable[[RoundStats], None] | None = None,
) -> Outcome:
    """Plan until settled; then fire each event (when settled, or at its "round") and settle again."""
    t0 = time.perf_counter()
    swarm = MemorySwarm(world, mission, rule)
    limit = max_rounds if max_rounds is not None else 4 * len(world.robot_ids()) + 20
    converged, last_change, trace = swarm.run_until_settled(max_rounds=limit, on_round=on_round)
    records = []
    for event in events:
        if event.round is not None:
            trace.extend(swarm.advance_to(event.round - 1))
        swarm.fire(event)
        fired = swarm.round + 1
        limit = max_rounds if max_rounds is not None else 4 * len(world.robot_ids()) + 20
        converged, last_change, more = swarm.run_until_settled(max_rounds=limit, on_round=on_round)
        trace.extend(more)
        path, cost = swarm.path_now()
        records.append(
            event.record(
                fired_round=fired,
                reconverged_round=max(last_change, fired),
                converged=converged,
                path=path,
                path_cost=cost,
            )
        )
    return Outcome(
        reports=dict(swarm.reports),
        converged=converged,
        rounds=max(last_change, 0),
        messages=swarm.messages,
        bytes_sent=swarm.bytes_sent,
        wall_s=time.perf_counter() - t0,
        trace=trace,
        events=records,
    )
