"""The in-memory runner of the swept model: every robot's swept node in lock-step rounds over a bus.

The paper runner's synchronous model (deploy/launch/memory/paper.py) for the swept planner: all robots of
the world step together as one BatchSwept (agent/core/swept/batch.py), which computes what one
SweptNode per robot would. The rounds, the settling, the events and the outcome are the paper
runner's (deploy/launch/memory/lockstep.py); the bus here carries swept columns. Each message is counted
with its encoded size on the wire (agent/core/swept/wire.py), computed for every round that runs;
the idle rounds that advance_to counts rather than runs take the size of the round that went idle
(the wire's round counter can change a message's size by a byte or two every 128 rounds).

Without loss every receiver holds each sender's latest message. With loss each receiver holds, per
sender it senses, the last message that reached it (each delivery lost on its own, one draw per
delivery in the order of the robots' edges). A link that is new after a world change starts with
nothing heard; unlike the paper runner's bus, a receiver does not keep what it held of a sender it
no longer senses.

A swept run is judged twice: it settles by the quiet rule (sim_world/convergence.py) and then must
plan what the robots sensed, every (robot, bin) as the swept reference planned from the same scans
(swept_mismatches, in `judged`); without scan noise that is ground truth. The swept model has no
claim rule: run_memory refuses a scenario with rogue events (docs/security.md).
"""

from __future__ import annotations

from math import isnan

import numpy as np

from agent.core.columns import Bools, Ints
from agent.core.routes import Rule
from agent.core.swept.batch import BatchSwept
from agent.core.swept.columns import SweptColumns, SweptInbox, SweptRound
from agent.core.swept.node import SweptReport
from agent.core.swept.wire import encode
from agent.core.types import Mission, SensorReading
from deploy.launch.memory.lockstep import (
    PAIR_SPAN,
    LockStep,
    Outcome,
    RoundStats,
    lookup,
    relaid,
    resync,
    same_state,
    state_of,
)
from sim_world.events import Event
from sim_world.reference.swept import follow_states, plan, robots_of, swept_mismatches
from sim_world.world import World


class SweptMemorySwarm(LockStep[SweptReport]):
    """All robots' swept nodes as one BatchSwept, plus the bus between them."""

    def __init__(
        self,
        world: World,
        mission: Mission,
        rule: Rule = Rule.FEASIBLE,
        seed: int = 0,
        *,
        events: tuple[Event, ...] = (),
    ) -> None:
        super().__init__(world, mission, rule, seed)
        self.batch = BatchSwept((), mission, rule)
        self._readings: dict[int, SensorReading] = {}
        self._ids: Ints = np.zeros(0, np.int64)  # robots by position, as the batch has them now
        self._owner: Ints = np.zeros(0, np.int64)  # per edge: the receiver's position
        self._sender: Ints = np.zeros(0, np.int64)  # per edge: the sender's position
        self._keys: Ints = np.zeros(0, np.int64)  # per edge: (receiver id, sender id)
        self._degree: Ints = np.zeros(0, np.int64)  # per robot: its deliveries per broadcast
        self._said = SweptColumns.empty(0)  # per robot (by position): its latest message
        self._has_said: Bools = np.zeros(0, bool)
        self._held: SweptInbox | None = None  # per edge, once loss began
        self._last: SweptRound | None = None  # the last round's outcome, by position in _last_ids
        self._last_ids: Ints = np.zeros(0, np.int64)

    def _build_reports(self) -> dict[int, SweptReport]:
        out, nodes = self._last, self.batch  # as it was in the last round
        if out is None:
            return {}
        return {rid: out.report(nodes, k, self.round) for k, rid in enumerate(nodes.ids.tolist())}

    def _relaid(self, cols: SweptColumns, heard: Bools, at: Ints, found: Bools) -> tuple[SweptColumns, Bools]:
        """lockstep.relaid with the batch's beams; a world whose scans changed width hears nothing of before."""
        beams = self.batch.beams
        if cols.beams != beams:
            found = np.zeros(len(at), bool)
        return relaid(cols, heard, at, found, SweptColumns.empty(len(at), beams))

    def judged(self, done: Outcome) -> Outcome:
        """The tree against the swept reference of the world as it ended: planned from the scans the
        robots sensed (the judge), and on ground truth (the carry's moves)."""
        scn = self.world.scenario
        done.reference = plan(self.world, scn.obj, scn.cost, scn.goal)
        judge = (
            plan(self.world, scn.obj, scn.cost, scn.goal, sensed=True) if scn.noisy_scan else done.reference
        )
        done.mismatches = swept_mismatches(self.reports, judge)
        done.converged = done.converged and not done.mismatches
        return done

    def deliveries(self) -> int:
        return len(self._owner)

    def hold(self) -> None:
        self._held = self._latest()

    def _latest(self) -> SweptInbox:
        """Per edge, the sender's latest message (what every receiver holds without loss)."""
        return SweptInbox(self._has_said[self._sender], self._said.take(self._sender))

    # --- the world --------------------------------------------------------------------------------------

    def _sense(self) -> None:
        readings = self.world.sense_all()
        if not len(self.batch.ids):
            self.batch = BatchSwept(readings, self.mission, self.rule)
            for rid, reading in readings.items():
                self.batch.set_reading(rid, reading)
        else:
            resync(self.batch, self.batch.ids.tolist(), self._readings, readings)
        self._readings = readings
        owner, nbr = self.batch.edges()
        ids = self.batch.ids
        at, found = lookup(self._ids, ids)
        self._said, self._has_said = self._relaid(self._said, self._has_said, at, found)
        keys = ids[owner] * PAIR_SPAN + nbr
        if self._held is not None:
            order = np.argsort(self._keys, kind="stable")
            at, found = lookup(self._keys[order], keys)
            at = order[at] if len(order) else at
            msgs, heard = self._relaid(self._held.msgs, self._held.heard, at, found)
            self._held = SweptInbox(heard, msgs)
        self._ids, self._owner, self._keys = ids, owner, keys
        self._sender = np.searchsorted(ids, nbr)
        self._degree = np.bincount(owner, minlength=len(ids))
        self._sensed_version = self.world.version
        self._fixed = False

    # --- one round --------------------------------------------------------------------------------------

    def _round(self) -> RoundStats:
        lossy = bool(self.loss)
        if lossy and self._held is None:
            self.hold()
        inbox = self._held if lossy and self._held is not None else self._latest()
        nodes = self.batch
        state = state_of(nodes)
        out = nodes.step(inbox)
        said = out.said
        changed = self._count_changed(out)
        self._fixed = (
            not lossy
            and bool(np.all(self._has_said))
            and len(said.seq) == len(self._said.seq)
            and not np.any(said.differs(self._said))
            and same_state(state, nodes)
        )
        self._last, self._last_ids = out, self._ids
        self._said, self._has_said = said, np.ones(len(self._ids), bool)
        sizes = np.array([len(encode(said.message(k, self.round))) for k in range(len(self._ids))], np.int64)
        self._bytes_per_round = int(sizes @ self._degree)
        self.messages += len(self._owner)
        self.bytes_sent += self._bytes_per_round
        if lossy:
            assert self._held is not None
            self._deliver(self._held, said)
        self._reachable = int(np.count_nonzero(out.routed()))
        return RoundStats(self.round, changed, self._reachable)

    def _deliver(self, held: SweptInbox, said: SweptColumns) -> None:
        """Each delivery of this round's messages lost on its own; a lost one leaves the older message."""
        draw = self._loss.lost
        lost = np.fromiter((draw() for _ in range(len(self._owner))), bool, len(self._owner))
        arrived = np.flatnonzero(~lost)
        held.msgs.put(arrived, said.take(self._sender[arrived]))
        held.heard[arrived] = True

    def _count_changed(self, out: SweptRound) -> int:
        """Robots whose settled state (costs, next states, seq, request) differs from last round's; a
        new robot counts as changed."""
        ids, last = self._ids, self._last
        if last is None or not len(self._last_ids):
            return len(ids)
        at, found = lookup(self._last_ids, ids)
        was = last.said
        same = (
            found
            & np.all(
                (out.said.costs == was.costs[at]) | (np.isnan(out.said.costs) & np.isnan(was.costs[at])),
                axis=1,
            )
            & np.all(out.next_id == last.next_id[at], axis=1)
            & np.all(out.next_bin == last.next_bin[at], axis=1)
            & (out.said.seq == was.seq[at])
            & (out.said.request == was.request[at])
        )
        return len(ids) - int(np.count_nonzero(same))

    def path_now(self) -> tuple[list[int], float | None]:
        scn = self.world.scenario
        reports = self.reports
        states = follow_states(reports, scn.start, scn.goal)
        if not states:
            return [], None
        cost = reports[scn.start].costs[states[0][1]]
        return robots_of(states), None if cost is None or isnan(cost) else cost
