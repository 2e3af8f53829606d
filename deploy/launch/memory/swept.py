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
(swept_mismatches, in `judged`); without scan noise that is ground truth.

The adversary is the paper runner's (deploy/launch/memory/paper.py), per heading bin: a rogue's row
says what agent/run/liar.py says in the swept model (its claim at every bin, through the neighbour's
bin that the claim rule lets it name most cheaply, or its seq tries and replays, refused whole), and
in a scenario with rogue events every receiver applies the swept claim rule to every (robot, bin)
claim (agent/core/swept/batch_evidence.py), the proof being what the sender held from the next robot
each bin names, and the distance the one that robot senses to the sender. A refused bin reaches its
receivers without a route, counted by reason per bin and delivery (`refused`).
"""

from __future__ import annotations

from math import isnan

import numpy as np

from agent.core.adversary import REFUSED_AS, Move, move
from agent.core.columns import NONE, Bools, Hosted, Ints
from agent.core.routes import Rule
from agent.core.swept.batch import BatchSwept
from agent.core.swept.batch_evidence import REASONS, BinClaims, BinProofs, check_bin_claims, least_edges
from agent.core.swept.columns import Scans, SweptColumns, SweptInbox, SweptRound
from agent.core.swept.evidence import MAX_HOPS
from agent.core.swept.node import SweptReport
from agent.core.swept.place import BINS
from agent.core.swept.wire import encoded_sizes, scan_sizes
from agent.core.types import Mission, SensorReading
from deploy.launch.memory.lockstep import (
    PAIR_SPAN,
    LockStep,
    Outcome,
    RoundStats,
    lookup,
    owing,
    planning_readings,
    relaid,
    resync,
    said_again,
    same_state,
    state_of,
)
from sim_world.events import Event, Rogue, RogueStop
from sim_world.reference.columns.swept import plan_columns
from sim_world.reference.swept import follow_states, robots_of, swept_mismatches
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
        checked: bool = False,
        events: tuple[Event, ...] = (),
    ) -> None:
        super().__init__(world, mission, rule, seed)
        # every receiver applies the claim rule to every claim; always to a rogue's, so to all where
        # the events bring one
        self.checked = checked or any(isinstance(e, Rogue) for e in events)
        self._rogues: dict[int, tuple[float, int]] = {}  # id -> (its claimed cost, the round it turned)
        self.batch = BatchSwept((), mission, rule)
        self._readings: dict[int, SensorReading] = {}
        self._ids: Ints = np.zeros(0, np.int64)  # robots by position, as the batch has them now
        self._owner: Ints = np.zeros(0, np.int64)  # per edge: the receiver's position
        self._sender: Ints = np.zeros(0, np.int64)  # per edge: the sender's position
        self._keys: Ints = np.zeros(0, np.int64)  # per edge: (receiver id, sender id)
        self._degree: Ints = np.zeros(0, np.int64)  # per robot: its deliveries per broadcast
        self._range = np.zeros(0)  # per edge: the receiver's range to the sender [m], as float32 carries it
        self._order: Ints = np.zeros(0, np.int64)  # the edges by key
        self._said = SweptColumns.empty(0)  # per robot (by position): its latest message
        self._has_said: Bools = np.zeros(0, bool)
        self._scan_bytes: tuple[Scans, Ints] | None = None  # the beams last sized, and their scan_sizes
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
        done.reference = plan_columns(self.world, scn.obj, scn.cost, scn.goal)
        judge = (
            plan_columns(self.world, scn.obj, scn.cost, scn.goal, sensed=True)
            if scn.noisy_scan
            else done.reference
        )
        done.mismatches = swept_mismatches(self.reports, judge)
        done.converged = done.converged and not done.mismatches
        return done

    def core(self) -> Hosted:
        return self.batch

    def deliveries(self) -> int:
        return len(self._owner)

    def hold(self) -> None:
        self._held = self._latest()

    def _latest(self) -> SweptInbox:
        """Per edge, the sender's latest message (what every receiver holds without loss)."""
        return SweptInbox(self._has_said[self._sender], self._said.take(self._sender))

    # --- the world --------------------------------------------------------------------------------------

    def _sense(self) -> None:
        readings = planning_readings(self.world)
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
        self._order = np.argsort(keys, kind="stable")
        self._range = np.array(
            [nb.range for rid in ids.tolist() for nb in readings[rid].neighbors], np.float32
        ).astype(np.float64)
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
        blocked = np.zeros(len(self._ids), bool)
        if self.checked or self._rogues:
            said = out.said.copy()  # what receivers take; the reports say what was claimed
            if self._rogues:
                blocked = self._lie(out, said, inbox)
            self._check_claims(out, said, inbox, blocked)
        changed = self._count_changed(out)
        self._fixed = (
            not self._rogues  # a liar's cycle goes on, even when what its receivers hold does not
            and not lossy
            and bool(np.all(self._has_said))
            and len(said.seq) == len(self._said.seq)
            and not np.any(said.differs(self._said))
            and same_state(state, nodes)
        )
        self._last, self._last_ids = out, self._ids
        has_said = np.ones(len(self._ids), bool)
        has_said[blocked] = self._has_said[blocked]
        self._said, self._has_said = said, has_said
        sized = self._scan_bytes
        if sized is None or sized[0].shape != said.scan.shape or not np.array_equal(sized[0], said.scan):
            sized = self._scan_bytes = (said.scan.copy(), scan_sizes(said.scan))
        sizes = encoded_sizes(said.costs, said.hops, said.seq, said.request, sized[1], self.round)
        self._bytes_per_round = int(sizes @ self._degree)
        self.messages += len(self._owner)
        self.bytes_sent += self._bytes_per_round
        if lossy:
            assert self._held is not None
            self._deliver(self._held, said, blocked)
            held = self._held
            changed += owing(self._sender, self._ids, held.heard, held.msgs, said, blocked, self._rogues)
        self._reachable = int(np.count_nonzero(out.routed()))
        return RoundStats(self.round, changed, self._reachable)

    def _deliver(self, held: SweptInbox, said: SweptColumns, refused: Bools) -> None:
        """Each delivery of this round's messages lost on its own; a lost one leaves the older message,
        as does every delivery of a message refused whole (`refused`, by sender position)."""
        draw = self._loss.lost
        lost = np.fromiter((draw() for _ in range(len(self._owner))), bool, len(self._owner))
        lost |= refused[self._sender]
        arrived = np.flatnonzero(~lost)
        held.msgs.put(arrived, said.take(self._sender[arrived]))
        held.heard[arrived] = True

    # --- the adversary --------------------------------------------------------------------------------

    def _edge_of(self, receiver: Ints, sender: Ints) -> tuple[Ints, Bools]:
        """The edges on which robots `receiver` (ids) read robots `sender` (ids), and which exist."""
        at, found = lookup(self._keys[self._order], receiver * PAIR_SPAN + sender)
        return (self._order[at] if len(self._order) else at), found

    def _lie(self, out: SweptRound, said: SweptColumns, inbox: SweptInbox) -> Bools:
        """Each rogue's row becomes what its liar says this round (agent/run/liar.py's cycle): its claim
        at every bin, in `out` and in `said`, each bin through the neighbour's bin the claim rule lets it
        name most cheaply (that bin's cost plus the least edge to it); a move the wire refuses whole
        leaves what its receivers held (returned: per position, refused whole), and in `out` the
        rogue's row of the round before."""
        blocked = np.zeros(len(self._ids), bool)
        off = self.batch.off
        for rid, (claim, since) in self._rogues.items():
            k = int(np.searchsorted(self._ids, rid))
            if k == len(self._ids) or self._ids[k] != rid:
                continue
            what = move(self.round - since)
            if what is not Move.CLAIM:
                blocked[k] = True
                self.refused[REFUSED_AS[what]] += int(self._degree[k])
                continue
            lo, hi = int(off[k]), int(off[k + 1])
            costs = inbox.msgs.costs[lo:hi]
            priced = np.where(inbox.heard[lo:hi, None], costs, np.nan)
            said.request[k] = out.said.request[k] = False
            said.costs[k] = out.said.costs[k] = claim
            if np.all(np.isnan(priced)):  # nobody to name: the claim rule refuses it
                out.next_id[k], out.next_bin[k] = NONE, NONE
                said.hops[k] = out.said.hops[k] = 0
                continue
            floor = priced + least_edges(self.mission.cost, self._range[lo:hi])[:, None]
            e, h2 = np.unravel_index(int(np.nanargmin(floor)), floor.shape)  # cheapest, lowest id and bin
            e_all = lo + int(e)
            hops = min(int(inbox.msgs.hops[e_all, h2]) + 1, MAX_HOPS)
            out.next_id[k], out.next_bin[k] = self.batch.nbr[e_all], h2
            said.hops[k] = out.said.hops[k] = hops
            said.seq[k] = out.said.seq[k] = inbox.msgs.seq[e_all]
        last = None if self._last is None else (self._last_ids, self._last.said)
        rows, at = said_again(blocked, said, self._said, self._ids, out.said, last)
        if self._last is not None:
            out.next_id[rows], out.next_bin[rows] = self._last.next_id[at], self._last.next_bin[at]
        return blocked

    def _check_claims(self, out: SweptRound, said: SweptColumns, inbox: SweptInbox, blocked: Bools) -> None:
        """The swept claim rule at every receiver (check_bin_claims) for this round's claims (all
        robots' when `checked`, else the rogues'), not those refused whole: each bin's proof is what
        the sender held from the robot it names, of the round before, and the distance that robot's
        reading gives to the sender, if it senses it. A refused bin reaches its receivers with no cost
        and hops 0; the sender's report still says what it claimed."""
        ids = self._ids
        rogue = np.isin(ids, list(self._rogues))
        rows = np.flatnonzero((rogue | self.checked) & ~blocked & ~np.all(np.isnan(said.costs), axis=1))
        n = len(rows)
        next_id, next_bin = out.next_id[rows], out.next_bin[rows]
        sender = np.repeat(ids[rows], BINS).reshape(n, BINS)
        e, has = self._edge_of(sender, next_id)
        back, hears = self._edge_of(next_id, sender)
        has &= next_id != NONE
        msgs = inbox.msgs
        b = np.clip(next_bin, 0, BINS - 1)
        now = np.full(n, self.round, np.int64)
        claims = BinClaims(
            ids[rows], now, said.costs[rows], said.hops[rows], said.seq[rows], next_id, next_bin
        )
        proofs = BinProofs(
            has & inbox.heard[e], np.where(has, self.batch.nbr[e], NONE), np.broadcast_to(now[:, None] - 1, b.shape),
            np.where(has, msgs.costs[e, b], np.nan), msgs.hops[e, b], msgs.seq[e],
            np.where(has & hears, self._range[back], np.nan),
        )  # fmt: skip
        codes = check_bin_claims(
            claims, proofs, self.mission.goal, self.mission.cost, self.rule is Rule.FEASIBLE
        )
        bad = codes != 0
        for code, k in zip(codes[bad].tolist(), np.nonzero(bad)[0].tolist(), strict=True):
            reason = REASONS[code]
            assert reason is not None
            self.refused[reason] += int(self._degree[rows[k]])
        refused_rows, refused_bins = rows[np.nonzero(bad)[0]], np.nonzero(bad)[1]
        said.costs[refused_rows, refused_bins], said.hops[refused_rows, refused_bins] = np.nan, 0

    def fire(self, event: Event) -> None:
        if isinstance(event, Rogue):  # a robot not in the world cannot turn: nothing happens
            if event.claim_class is not None:
                raise ValueError("the swept model's liar lies about its costs only, not a class")
            if event.id in self._readings:
                self._rogues[event.id] = (event.claim_cost, self.round + 1)
                self._fixed = False
        elif isinstance(event, RogueStop):
            self._rogues.pop(event.id, None)
            event.apply(self.world)
        else:
            super().fire(event)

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
