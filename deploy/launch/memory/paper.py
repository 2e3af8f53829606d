"""The in-memory transport: every robot's agent core in lock-step rounds over a shared bus.

This is the synchronous model that the alpha-synchronizer realises over Zenoh: in round r every robot
reads its neighbours' round r-1 messages, steps its node, and publishes. All robots of the world step
together as one BatchNodes (agent/core/paper/batch.py), which computes what one BellmanFordNode per robot
would. The bus carries what the wire would: each message is as a receiver decodes it (hops saturated
at the wire's 12 bits, seq and round exact while within the wire's window), and is counted with its
encoded size. tests/test_memory_batch.py holds this runner to a plain loop of BellmanFordNodes whose
messages really go through encode and decode.

Without loss every receiver holds each sender's latest message; with loss each receiver holds, per
sender, the last message that reached it (each delivery lost on its own, one draw per delivery in the
order of senders by id and of each sender's neighbours as it senses them).

The adversary (sim_world/events.py Rogue, docs/security.md) is modelled as the signed wire would meet
it: a rogue robot's row says what agent/run/liar.py says (its claim, with the class and theta_d the
event gives it, its seq tries, its replays), and in a scenario with rogue events every receiver
applies agent/core/paper/evidence.py's claim rule to every message (as columns:
agent/core/paper/batch_evidence.py), the proof being what the sender held from the next hop it names;
its readings witness the class and theta_d (agent/core/paper/witness.py). A message the wire would refuse whole (a seq without the goal's token, a replay
of an older round, a neighbour's core on the liar's key) is as if lost on every delivery; a refused
claim reaches its receivers with no cost.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import isnan

import numpy as np

from agent.core.adversary import REFUSED_AS, Move, move
from agent.core.columns import CLASS_CODE, NONE, Bools, Hosted, Inbox, Ints
from agent.core.models import model_of
from agent.core.paper.batch import BatchNodes
from agent.core.paper.batch_evidence import ADMITTED, REASONS, Claims, Proofs, check_claims
from agent.core.paper.columns import Messages, Round
from agent.core.paper.wire import MAX_HOPS, encode
from agent.core.routes import Rule
from agent.core.types import Mission, NodeReport, SafetyClass, SensorReading, StateMessage
from deploy.launch.memory.lockstep import (
    PAIR_SPAN,
    LockStep,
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
from sim_world.result import follow_path
from sim_world.world import World


def _wire_sizes() -> Ints:
    """Encoded size [bytes] of a message by (has a cost) * 2 + (has a theta_d).

    Nothing else changes a message's size: the version bits make every control word 32 bits wide,
    so msgpack always packs it in the same width (checked here at both ends of its range)."""
    sizes = []
    for has_cost in (False, True):
        for has_theta in (False, True):
            cost, theta = (0.0 if has_cost else None), (0.0 if has_theta else None)
            low = encode(StateMessage(0, SafetyClass.S, cost, theta, 0, 0, False))
            high = encode(StateMessage(-1, SafetyClass.U, cost, theta, MAX_HOPS, -1, True))
            assert len(low) == len(high)
            sizes.append(len(low))
    return np.array(sizes, np.int64)


_WIRE_SIZE = _wire_sizes()


def _as_received(said: Messages) -> Messages:
    """What a receiver decodes of these messages (hops saturate at the wire's 12 bits), in arrays of
    its own: the bus's table is written in place, the round's outcome must stay as it was."""
    return Messages(
        said.cls.copy(),
        said.cost.copy(),
        said.theta.copy(),
        np.clip(said.hops, 0, MAX_HOPS),
        said.seq.copy(),
        said.request.copy(),
    )


@dataclass
class _Topology:
    """The edges of the robots' current readings, as BatchNodes lays them out, and what the bus
    derives from them."""

    ids: Ints  # robots by position
    owner: Ints  # per edge: the position of the robot that senses the neighbour
    nbr: Ints  # per edge: the neighbour's id
    sender: Ints  # per edge: the neighbour's position (whose message the owner reads)
    keys: Ints  # per edge: (owner id, neighbour id) as a pair key
    reverse: Ints  # per edge: the edge on which the neighbour reads the owner, -1 if it does not sense it
    degree: Ints  # per robot: its deliveries per broadcast

    @classmethod
    def of(cls, nodes: BatchNodes) -> _Topology:
        owner, nbr = nodes.edges()
        ids = nodes.ids
        sender = np.searchsorted(ids, nbr)
        keys = ids[owner] * PAIR_SPAN + nbr
        order = np.argsort(keys, kind="stable")
        back, found = lookup(keys[order], nbr * PAIR_SPAN + ids[owner])
        reverse = np.where(found, order[back], -1)
        return cls(ids, owner, nbr, sender, keys, reverse, np.bincount(owner, minlength=len(ids)))


@dataclass
class _Held:
    """With loss: what each receiver holds from each sender. Per edge of the current topology, plus
    every other pair ever held (a link that breaks and comes back finds the older message again),
    plus the swarm's latest messages as they were when loss began (what every robot held then)."""

    edges: Inbox  # per edge of the current topology, kept up to date by every delivery
    pair_keys: Ints  # sorted (receiver, sender) keys of every pair held when the edges last changed
    pairs: Messages  # ...and what each held then
    base_senders: Ints  # sorted ids
    base: Messages
    base_receivers: Ints  # sorted ids

    @classmethod
    def nothing(cls, topo: _Topology) -> _Held:
        none = np.zeros(0, np.int64)
        e = len(topo.owner)
        return cls(
            Inbox(np.zeros(e, bool), Messages.empty(e)),
            none,
            Messages.empty(0),
            none,
            Messages.empty(0),
            none,
        )

    def store(self, keys: Ints, msgs: Messages) -> None:
        """Pairs `keys` (distinct) now hold `msgs`, whether held before or not."""
        both = np.concatenate([keys, self.pair_keys])
        self.pair_keys, first = np.unique(both, return_index=True)  # the first of a key is the newer
        pairs = Messages.empty(len(both))
        pairs.put(slice(0, len(keys)), msgs)
        pairs.put(slice(len(keys), len(both)), self.pairs)
        self.pairs = pairs.take(first)

    def moved(self, old: _Topology, new: _Topology) -> None:
        """The same pairs' messages laid out on the edges of a new topology."""
        rows = np.flatnonzero(self.edges.heard)
        self.store(old.keys[rows], self.edges.msgs.take(rows))
        at, found = lookup(self.pair_keys, new.keys)
        msgs, heard = relaid(
            self.pairs, np.ones(len(self.pair_keys), bool), at, found, Messages.empty(len(at))
        )
        if len(self.base_receivers):
            _, knows = lookup(self.base_receivers, new.ids[new.owner])
            b_at, b_found = lookup(self.base_senders, new.nbr)
            fall = np.flatnonzero(~heard & knows & b_found)
            msgs.put(fall, self.base.take(b_at[fall]))
            heard[fall] = True
        self.edges = Inbox(heard, msgs)


class MemorySwarm(LockStep[NodeReport]):
    """All robots' nodes as one batch, plus the bus between them. The world is only asked for each
    robot's own-frame reading."""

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
        # Every receiver applies the claim rule to every message (as the signed wire does); always to
        # a rogue's messages, so to all where the events bring one.
        self.checked = checked or any(isinstance(e, Rogue) for e in events)
        self._rogues: dict[int, tuple[Rogue, int]] = {}  # id -> (its event, the round it turned)
        self.batch = model_of(mission).batch((), mission, rule)
        self._readings: dict[int, SensorReading] = {}
        self._topo = _Topology.of(self.batch)
        self._said = Messages.empty(0)  # per robot (by position): its latest message, as received
        self._has_said: Bools = np.zeros(0, bool)
        self._held: _Held | None = None  # None: no receiver holds anything of its own yet
        self._last: Round | None = None  # the last round's outcome, by position in _last_ids
        self._last_ids: Ints = np.zeros(0, np.int64)

    # --- the world --------------------------------------------------------------------------------------

    def _sense(self) -> None:
        readings = planning_readings(self.world)
        old_ids = self.batch.ids
        if not len(old_ids):
            self.batch = model_of(self.mission).batch(readings, self.mission, self.rule)
            for rid, reading in readings.items():
                self.batch.set_reading(rid, reading)
        else:
            resync(self.batch, old_ids.tolist(), self._readings, readings)
        self._readings = readings
        new_ids = self.batch.ids
        at, found = lookup(old_ids, new_ids)
        self._said, self._has_said = relaid(self._said, self._has_said, at, found, Messages.empty(len(at)))
        topo = _Topology.of(self.batch)
        if self._held is not None:
            self._held.moved(self._topo, topo)
        self._topo = topo
        self._sensed_version = self.world.version
        self._fixed = False

    # --- one round --------------------------------------------------------------------------------------

    def _round(self) -> RoundStats:
        topo = self._topo
        lossy = bool(self.loss)
        if lossy:
            if self._held is None:
                self._held = _Held.nothing(topo)
            inbox = self._held.edges
        else:
            inbox = Inbox(self._has_said[topo.sender], self._said.take(topo.sender))
        nodes = self.batch
        state = state_of(nodes)
        out = nodes.step(inbox)
        refuted, theta_refuted = int(out.refuted.sum()), int(out.theta_refuted.sum())
        if refuted:  # offers whose claimed class a receiver's own readings refute (witness.py)
            self.refused["class_witness"] += refuted
        if theta_refuted:  # ... or whose theta_d
            self.refused["theta_witness"] += theta_refuted
        said = _as_received(out.said)
        blocked = self._lie(out, said, inbox) if self._rogues else np.zeros(len(topo.ids), bool)
        if self.checked or self._rogues:
            self._check_claims(out, said, inbox, blocked)
        changed = self._count_changed(out)
        self._fixed = (
            not self._rogues  # a liar's cycle goes on, even when what its receivers hold does not
            and not lossy
            and bool(np.all(self._has_said))
            and len(said.cls) == len(self._said.cls)
            and not np.any(said.differs(self._said))
            and same_state(state, nodes)
        )
        self._last, self._last_ids = out, topo.ids
        has_said = np.ones(len(topo.ids), bool)
        has_said[blocked] = self._has_said[blocked]
        self._said, self._has_said = said, has_said
        sizes = _WIRE_SIZE[(~np.isnan(said.cost)) * 2 + ~np.isnan(said.theta)]
        self._bytes_per_round = int(sizes @ topo.degree)
        self.messages += len(topo.owner)
        self.bytes_sent += self._bytes_per_round
        if lossy:
            assert self._held is not None
            self._deliver(self._held, said, blocked)
            edges = self._held.edges
            on = topo.reverse[topo.reverse >= 0]  # a receiver holds only what its sender delivers to it
            changed += owing(topo.sender[on], topo.ids, edges.heard[on], edges.msgs.take(on), said, blocked,
                             self._rogues)  # fmt: skip
        self._reachable = int(np.count_nonzero(~np.isnan(said.cost)))
        return RoundStats(self.round, changed, self._reachable)

    def _deliver(self, held: _Held, said: Messages, refused: Bools) -> None:
        """Each delivery of this round's messages lost on its own; a lost one leaves the older message,
        as does every delivery of a message refused whole (`refused`, by sender position)."""
        topo = self._topo
        draw = self._loss.lost
        lost = np.fromiter((draw() for _ in range(len(topo.owner))), bool, len(topo.owner))
        lost |= refused[topo.owner]
        arrived = np.flatnonzero(~lost)
        to = topo.reverse[arrived]
        on_edge = to >= 0
        held.edges.msgs.put(to[on_edge], said.take(topo.owner[arrived[on_edge]]))
        held.edges.heard[to[on_edge]] = True
        off = arrived[~on_edge]  # a receiver that does not sense its sender keeps it for later
        if len(off):
            held.store(topo.nbr[off] * PAIR_SPAN + topo.ids[topo.owner[off]], said.take(topo.owner[off]))

    # --- the adversary --------------------------------------------------------------------------------

    def _lie(self, out: Round, said: Messages, inbox: Inbox) -> Bools:
        """Each rogue's row becomes what its liar says this round (agent/run/liar.py's cycle): its claim,
        in `out` and in `said`; a move the wire refuses whole leaves what its receivers held (returned:
        per position, refused whole), and in `out` the rogue's claim of the round before."""
        topo, nodes = self._topo, self.batch
        blocked = np.zeros(len(topo.ids), bool)
        for rid, (event, since) in self._rogues.items():
            claim = event.claim_cost
            k = int(np.searchsorted(topo.ids, rid))
            if k == len(topo.ids) or topo.ids[k] != rid:
                continue
            what = move(self.round - since)
            if what is not Move.CLAIM:
                blocked[k] = True
                self.refused[REFUSED_AS[what]] += int(topo.degree[k])
                continue
            said.cost[k] = out.said.cost[k] = claim
            said.request[k] = out.said.request[k] = False
            if event.claim_class is not None:  # a class (and theta_d) of its choosing
                said.cls[k] = out.said.cls[k] = CLASS_CODE[event.claim_class]
                theta = np.nan if event.claim_theta is None else event.claim_theta
                said.theta[k] = out.said.theta[k] = theta
            lo, hi = int(nodes.off[k]), int(nodes.off[k + 1])
            offers = lo + np.flatnonzero(inbox.heard[lo:hi] & ~np.isnan(inbox.msgs.cost[lo:hi]))
            if not len(offers):  # nobody to name as next hop: the claim rule refuses it
                out.next_hop[k], out.hops[k] = NONE, 0
                said.hops[k] = out.said.hops[k] = 0
                continue
            e = offers[np.lexsort((topo.nbr[offers], inbox.msgs.cost[offers]))[0]]  # cheapest, lowest id
            hops = min(int(inbox.msgs.hops[e]) + 1, MAX_HOPS)
            out.next_hop[k], out.hops[k] = topo.nbr[e], hops
            said.hops[k] = out.said.hops[k] = hops
            said.seq[k] = out.said.seq[k] = inbox.msgs.seq[e]
        last = None if self._last is None else (self._last_ids, self._last.said)
        rows, at = said_again(blocked, said, self._said, topo.ids, out.said, last)
        if self._last is not None:
            out.next_hop[rows], out.hops[rows] = self._last.next_hop[at], self._last.hops[at]
        return blocked

    def _check_claims(self, out: Round, said: Messages, inbox: Inbox, blocked: Bools) -> None:
        """The claim rule at every receiver (agent/core/paper/batch_evidence.py, check_claim as columns) for
        the claims of this round (all robots' when `checked`, else the rogues'), not those refused
        whole: the proof is the message the sender held from the next hop it names, of the round
        before (the lock-step bus's proofs are never older), naming the sender if that next hop senses
        it. A refused claim reaches its receivers with no cost and hops 0; the sender's report still
        says what it claimed."""
        topo = self._topo
        rogue = np.isin(topo.ids, list(self._rogues))
        rows = np.flatnonzero((rogue | self.checked) & ~blocked & ~np.isnan(said.cost))
        on_path = topo.nbr == out.next_hop[topo.owner]  # per robot, at most one edge: to its next hop
        proof_edge = np.full(len(topo.ids), -1, np.int64)
        proof_edge[topo.owner[on_path]] = np.flatnonzero(on_path)
        edge = proof_edge[rows]
        has = edge >= 0
        e = np.where(has, edge, 0)
        now = np.full(len(rows), self.round, np.int64)
        claims = Claims(
            topo.ids[rows], now, said.cost[rows], said.hops[rows], said.seq[rows], out.next_hop[rows]
        )
        held = inbox.msgs
        proofs = Proofs(
            has & inbox.heard[e], np.where(has, topo.nbr[e], NONE), now - 1, held.cost[e], held.hops[e],
            held.seq[e], has & (topo.reverse[e] >= 0),
        )  # fmt: skip
        codes = check_claims(claims, proofs, self.mission.goal)
        bad = codes != ADMITTED
        for code, k in zip(codes[bad].tolist(), rows[bad].tolist()):
            reason = REASONS[code]
            assert reason is not None
            self.refused[reason] += int(topo.degree[k])
        said.cost[rows[bad]], said.hops[rows[bad]] = np.nan, 0

    def _count_changed(self, out: Round) -> int:
        """Robots whose settled state (cost, next hop, seq, request) differs from last round's; a new
        robot counts as changed."""
        ids, last = self._topo.ids, self._last
        if last is None or not len(self._last_ids):
            return len(ids)
        if self._last_ids is ids:  # no robot joined or left
            at, found = np.arange(len(ids)), np.ones(len(ids), bool)
        else:
            at, found = lookup(self._last_ids, ids)
        was = last.said
        same = (
            found
            & ((out.said.cost == was.cost[at]) | (np.isnan(out.said.cost) & np.isnan(was.cost[at])))
            & (out.next_hop == last.next_hop[at])
            & (out.said.seq == was.seq[at])
            & (out.said.request == was.request[at])
        )
        return len(ids) - int(np.count_nonzero(same))

    def _build_reports(self) -> dict[int, NodeReport]:
        out = self._last
        if out is None:
            return {}
        nodes = self.batch  # as it was in the last round: membership and readings change as one steps
        return {rid: out.report(nodes, k, self.round) for k, rid in enumerate(nodes.ids.tolist())}

    # --- runs -------------------------------------------------------------------------------------------

    def core(self) -> Hosted:
        return self.batch

    def deliveries(self) -> int:
        return len(self._topo.owner)

    def hold(self) -> None:
        held = _Held.nothing(self._topo)
        senders = np.flatnonzero(self._has_said)
        held.base_senders, held.base = self.batch.ids[senders], self._said.take(senders)
        held.base_receivers = self.batch.ids.copy()
        held.edges = Inbox(self._has_said[self._topo.sender], self._said.take(self._topo.sender))
        self._held = held

    def fire(self, event: Event) -> None:
        if isinstance(event, Rogue):  # a robot not in the world cannot turn: nothing happens
            if event.id in self._readings:
                self._rogues[event.id] = (event, self.round + 1)
                self._fixed = False
        elif isinstance(event, RogueStop):
            self._rogues.pop(event.id, None)
            event.apply(self.world)
        else:
            super().fire(event)

    def path_now(self) -> tuple[list[int], float | None]:
        scn = self.world.scenario
        out = self._last
        if out is None:
            return [], None
        ids = self._last_ids.tolist()
        path = follow_path(
            {i: None if n == NONE else n for i, n in zip(ids, out.next_hop.tolist())}, scn.start, scn.goal
        )
        if not path:
            return [], None
        cost = float(out.said.cost[ids.index(scn.start)])
        return path, None if isnan(cost) else cost  # None: the start is the goal, and U
