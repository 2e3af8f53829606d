"""The in-memory transport: every robot's agent core in lock-step rounds over a shared bus.

This is the synchronous model that the alpha-synchronizer realises over Zenoh: in round r every robot
reads its neighbours' round r-1 messages, steps its node, and publishes. All robots of the world step
together as one BatchNodes (agent/core/batch.py), which computes what one BellmanFordNode per robot
would. The bus carries what the wire would: each message is as a receiver decodes it (hops saturated
at the wire's 12 bits, seq and round exact while within the wire's window), and is counted with its
encoded size. tests/test_memory_batch.py holds this runner to a plain loop of BellmanFordNodes whose
messages really go through encode and decode.

Without loss every receiver holds each sender's latest message; with loss each receiver holds, per
sender, the last message that reached it (each delivery lost on its own, one draw per delivery in the
order of senders by id and of each sender's neighbours as it senses them).

The adversary (sim_world/events.py Rogue, docs/security.md) is modelled as the signed wire would meet
it: a rogue robot's row says what agent/liar.py says (its claim, its seq tries, its replays), and in a
scenario with rogue events every receiver applies agent/core/evidence.py's claim rule to every
message (as columns: agent/core/batch_evidence.py), the proof being what the sender held from the
next hop it names. A message the wire would refuse whole (a seq without the goal's token, a replay
of an older round, a neighbour's core on the liar's key) is as if lost on every delivery; a refused
claim reaches its receivers with no cost.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, MutableMapping
from dataclasses import dataclass, field
from math import isnan
from typing import Any

import numpy as np

from agent.core.adversary import REFUSED_AS, Move, move
from agent.core.batch import NONE, BatchNodes, Bools, Inbox, Ints, Messages, Round
from agent.core.batch_evidence import ADMITTED, REASONS, Claims, Proofs, check_claims
from agent.core.node import Feasibility, Rule
from agent.core.types import Mission, NodeReport, SafetyClass, SensorReading, StateMessage
from agent.core.wire import MAX_HOPS, encode
from agent.loss import MessageLoss
from agent.messages import QUIET_ROUNDS
from sim_world.convergence import quiet
from sim_world.events import Event, Rogue, RogueStop, SetLoss, snapshot_of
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
    refused: Counter[str] = field(default_factory=Counter)  # deliveries refused, by reason (claims checked)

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
_PAIR_SPAN = np.int64(1) << 32  # (receiver, sender) ids as one int64 key: ids are below 2**32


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


def _relaid(msgs: Messages, heard: Bools, at: Ints, found: Bools) -> tuple[Messages, Bools]:
    """Rows at[k] of (msgs, heard) where found[k], nothing heard elsewhere: a table moved to new rows."""
    out = Messages.empty(len(at))
    rows = np.flatnonzero(found)
    out.put(rows, msgs.take(at[rows]))
    return out, (found & heard[at]) if len(heard) else found


def _lookup(keys: Ints, wanted: Ints) -> tuple[Ints, Bools]:
    """Positions of `wanted` in the sorted `keys`, and which are there at all."""
    at = np.searchsorted(keys, wanted)
    found = at < len(keys)
    found[found] = keys[at[found]] == wanted[found]
    return np.where(found, at, 0), found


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
        keys = ids[owner] * _PAIR_SPAN + nbr
        order = np.argsort(keys, kind="stable")
        back, found = _lookup(keys[order], nbr * _PAIR_SPAN + ids[owner])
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
        at, found = _lookup(self.pair_keys, new.keys)
        msgs, heard = _relaid(self.pairs, np.ones(len(self.pair_keys), bool), at, found)
        if len(self.base_receivers):
            _, knows = _lookup(self.base_receivers, new.ids[new.owner])
            b_at, b_found = _lookup(self.base_senders, new.nbr)
            fall = np.flatnonzero(~heard & knows & b_found)
            msgs.put(fall, self.base.take(b_at[fall]))
            heard[fall] = True
        self.edges = Inbox(heard, msgs)


class _NodeState:
    """One robot's planner state inside the batch, spelled as BellmanFordNode's (seq, fd)."""

    def __init__(self, swarm: MemorySwarm, rid: int) -> None:
        self._swarm, self.id = swarm, rid

    @property
    def seq(self) -> int:
        nodes = self._swarm.batch
        return int(nodes.seq[nodes.position(self.id)])

    @seq.setter
    def seq(self, value: int) -> None:
        nodes = self._swarm.batch
        nodes.seq[nodes.position(self.id)] = value
        self._swarm._fixed = False

    @property
    def fd(self) -> Feasibility | None:
        nodes = self._swarm.batch
        k = nodes.position(self.id)
        if not nodes.has_fd[k]:
            return None
        return Feasibility(int(nodes.fd_seq[k]), float(nodes.fd_cost[k]), int(nodes.fd_hops[k]))

    @fd.setter
    def fd(self, value: Feasibility | None) -> None:
        nodes = self._swarm.batch
        k = nodes.position(self.id)
        nodes.has_fd[k] = value is not None
        if value is not None:
            nodes.fd_seq[k], nodes.fd_cost[k], nodes.fd_hops[k] = value.seq, value.cost, value.hops
        self._swarm._fixed = False


class _Nodes(Mapping[int, _NodeState]):
    """The robots' planner states by id (for tests that corrupt them)."""

    def __init__(self, swarm: MemorySwarm) -> None:
        self._swarm = swarm

    def __getitem__(self, rid: int) -> _NodeState:
        self._swarm.batch.position(rid)
        return _NodeState(self._swarm, rid)

    def __iter__(self) -> Iterator[int]:
        return iter(self._swarm.batch.ids.tolist())

    def __len__(self) -> int:
        return len(self._swarm.batch.ids)


class _Latest(MutableMapping[int, StateMessage]):
    """The latest message of each robot as its receivers decode it, by sender id (the lossless bus)."""

    def __init__(self, swarm: MemorySwarm) -> None:
        self._swarm = swarm

    def _position(self, rid: int) -> int:
        swarm = self._swarm
        k = int(np.searchsorted(swarm.batch.ids, rid))
        if k == len(swarm.batch.ids) or swarm.batch.ids[k] != rid or not swarm._has_said[k]:
            raise KeyError(rid)
        return k

    def __getitem__(self, rid: int) -> StateMessage:
        return self._swarm._said.message(self._position(rid), self._swarm.round)

    def __setitem__(self, rid: int, msg: StateMessage) -> None:
        swarm = self._swarm
        k = swarm.batch.position(rid)
        one, _ = Messages.of([msg])  # as given, like a message put straight into a receiver's inbox
        swarm._said.put(np.array([k]), one)
        swarm._has_said[k] = True
        swarm._fixed = False

    def __delitem__(self, rid: int) -> None:
        self._swarm._has_said[self._position(rid)] = False
        self._swarm._fixed = False

    def __iter__(self) -> Iterator[int]:
        swarm = self._swarm
        return iter(swarm.batch.ids[swarm._has_said].tolist())

    def __len__(self) -> int:
        return int(np.count_nonzero(self._swarm._has_said))


class MemorySwarm:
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
    ) -> None:
        self.world = world
        self.mission = mission
        self.rule = rule
        # Every receiver applies the claim rule to every message (as the signed wire does); always to
        # a rogue's messages.
        self.checked = checked
        self._rogues: dict[int, tuple[float, int]] = {}  # id -> (its claimed cost, the round it turned)
        self.refused: Counter[str] = Counter()  # deliveries refused, by reason (agent/core/evidence.py's)
        self._loss = MessageLoss(0.0, seed)  # of each delivery of each message
        self.batch = BatchNodes((), mission, rule)
        self._readings: dict[int, SensorReading] = {}
        self._topo = _Topology.of(self.batch)
        self._said = Messages.empty(0)  # per robot (by position): its latest message, as received
        self._has_said: Bools = np.zeros(0, bool)
        self._held: _Held | None = None  # None: no receiver holds anything of its own yet
        self._last: Round | None = None  # the last round's outcome, by position in _last_ids
        self._last_ids: Ints = np.zeros(0, np.int64)
        self._reports: dict[int, NodeReport] | None = None  # built when asked for, until the next round
        # True once a round's inputs were those of the round before: every later round says the same
        self._fixed = False
        self.round = -1
        self.messages = 0
        self.bytes_sent = 0
        self._bytes_per_round = 0
        self._sensed_version = -1

    @property
    def loss(self) -> float:
        """The probability that one delivery of one message is lost."""
        return self._loss.probability

    @loss.setter
    def loss(self, probability: float) -> None:
        self._loss.probability = probability

    @property
    def nodes(self) -> Mapping[int, _NodeState]:
        return _Nodes(self)

    @property
    def inbox(self) -> MutableMapping[int, StateMessage]:
        """The latest message of each robot, as its neighbours decode it (seq and round exact)."""
        return _Latest(self)

    @property
    def reports(self) -> dict[int, NodeReport]:
        """Every robot's NodeReport after the last round, as its BellmanFordNode would give it."""
        if self._reports is None:
            self._reports = self._build_reports()
        return self._reports

    # --- the world --------------------------------------------------------------------------------------

    def _sense(self) -> None:
        """Membership and readings after a change of the world; the others keep their state."""
        readings = self.world.sense_all()
        old_ids = self.batch.ids
        if not len(old_ids):
            self.batch = BatchNodes(readings, self.mission, self.rule)
            for rid, reading in readings.items():
                self.batch.set_reading(rid, reading)
        else:
            live = set(readings)
            for gone in set(old_ids.tolist()) - live:
                self.batch.remove(gone)
            for rid, reading in readings.items():
                known = self._readings.get(rid)
                if known is None:
                    self.batch.add(rid, reading)
                elif known != reading:
                    self.batch.set_reading(rid, reading)
        self._readings = readings
        new_ids = self.batch.ids
        at, found = _lookup(old_ids, new_ids)
        self._said, self._has_said = _relaid(self._said, self._has_said, at, found)
        topo = _Topology.of(self.batch)
        if self._held is not None:
            self._held.moved(self._topo, topo)
        self._topo = topo
        self._sensed_version = self.world.version
        self._fixed = False

    # --- one round --------------------------------------------------------------------------------------

    def step(self) -> RoundStats:
        """One synchronous round for every live robot."""
        self.round += 1
        self._reports = None
        if self.world.version != self._sensed_version:
            self._sense()
        topo = self._topo
        if self._fixed and not self.loss:  # the same inputs as last round: the same round again
            self.messages += len(topo.owner)
            self.bytes_sent += self._bytes_per_round
            assert self._last is not None
            return RoundStats(self.round, 0, int(np.count_nonzero(~np.isnan(self._last.said.cost))))
        lossy = bool(self.loss)
        if lossy:
            if self._held is None:
                self._held = _Held.nothing(topo)
            inbox = self._held.edges
        else:
            inbox = Inbox(self._has_said[topo.sender], self._said.take(topo.sender))
        nodes = self.batch
        state = (
            nodes.seq.copy(),
            nodes.has_fd.copy(),
            nodes.fd_seq.copy(),
            nodes.fd_cost.copy(),
            nodes.fd_hops.copy(),
        )
        out = nodes.step(inbox)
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
            and all(
                np.array_equal(a, b)
                for a, b in zip(state, (nodes.seq, nodes.has_fd, nodes.fd_seq, nodes.fd_cost, nodes.fd_hops))
            )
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
        return RoundStats(self.round, changed, int(np.count_nonzero(~np.isnan(said.cost))))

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
            held.store(topo.nbr[off] * _PAIR_SPAN + topo.ids[topo.owner[off]], said.take(topo.owner[off]))

    # --- the adversary --------------------------------------------------------------------------------

    def _lie(self, out: Round, said: Messages, inbox: Inbox) -> Bools:
        """Each rogue's row becomes what its liar says this round (agent/liar.py's cycle): its claim,
        in `out` and in `said`; a move the wire refuses whole leaves what its receivers held (returned:
        per position, refused whole), and in `out` the rogue's claim of the round before."""
        topo, nodes = self._topo, self.batch
        blocked = np.zeros(len(topo.ids), bool)
        for rid, (claim, since) in self._rogues.items():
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
        rows = np.flatnonzero(blocked)
        if len(rows):
            said.put(rows, self._said.take(rows))
            if self._last is not None:
                at, found = _lookup(self._last_ids, topo.ids[rows])
                rows, at = rows[found], at[found]
                out.said.put(rows, self._last.said.take(at))
                out.next_hop[rows], out.hops[rows] = self._last.next_hop[at], self._last.hops[at]
        return blocked

    def _check_claims(self, out: Round, said: Messages, inbox: Inbox, blocked: Bools) -> None:
        """The claim rule at every receiver (agent/core/batch_evidence.py, check_claim as columns) for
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
            at, found = _lookup(self._last_ids, ids)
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

        Once a round's inputs are those of the round before (no robot's message or state moved, no
        loss, no world change), every later round says the same with the round moved on. So the
        rounds before the last are counted rather than run, each with the deliveries and bytes of the
        round that went idle (a message's size does not depend on its round); the last one runs, so
        reports and inboxes carry its round. The result and round numbers are those of stepping every
        round, and an event's distant round costs no time."""
        trace: list[RoundStats] = []
        while self.round < last:
            stats = self.step()
            trace.append(stats)
            skip = last - 1 - self.round
            if skip > 0 and self._fixed and not self.loss and self.world.version == self._sensed_version:
                trace.extend(RoundStats(self.round + k, 0, stats.reachable) for k in range(1, skip + 1))
                self.round += skip
                self.messages += skip * len(self._topo.owner)
                self.bytes_sent += skip * self._bytes_per_round
        return trace

    def fire(self, event: Event) -> None:
        if isinstance(event, Rogue):  # a robot not in the world cannot turn: nothing happens
            if event.id in self._readings:
                self._rogues[event.id] = (event.claim_cost, self.round + 1)
                self._fixed = False
        elif isinstance(event, RogueStop):
            self._rogues.pop(event.id, None)
            event.apply(self.world)
        elif isinstance(event, SetLoss):
            if event.probability and not self.loss:  # from now on every receiver holds its own
                held = _Held.nothing(self._topo)
                senders = np.flatnonzero(self._has_said)
                held.base_senders, held.base = self.batch.ids[senders], self._said.take(senders)
                held.base_receivers = self.batch.ids.copy()
                held.edges = Inbox(self._has_said[self._topo.sender], self._said.take(self._topo.sender))
                self._held = held
            self.loss = event.probability
        else:
            event.apply(self.world)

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
    swarm.checked = any(isinstance(e, Rogue) for e in events)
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
                snapshot=snapshot_of({rid: (r.cost, r.next_hop) for rid, r in swarm.reports.items()}),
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
        refused=swarm.refused,
    )
