"""What the in-memory runners share: lock-step rounds over a batch core, settling, events, the outcome.

A runner (a model's `lockstep` part, one module a model beside this one: paper.py MemorySwarm for the
models over robots) is a LockStep: it knows its batch core and its bus, that is how to
follow a change of the world (`_sense`), run one round (`_round`, which also says whether the next
round would repeat it), start holding per-receiver messages when loss begins (`hold`), and read its
reports and path. Written once, here: the round's prelude and the repeat of an idle round, the
settling loop and the skipping of idle rounds up to an event, the core's membership after a change
(`resync`), the tables moved onto new rows (`lookup`, `relaid`), the events and the Outcome.

What the buses do not share: their columns (the paper's Messages carry class and theta_d, another
model's what its messages carry), the paper bus's memory of every pair ever held under loss, and the
adversary (rogues and the claim rule), which only a model with a claim rule has.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Generic, Protocol, Self, TypeVar

import numpy as np

from agent.core.columns import Bools, Hosted, Ints
from agent.core.makeway import plan_reading
from agent.core.models import model_of, model_part, rogue_refusal
from agent.core.routes import Rule
from agent.core.types import Mission, SensorReading
from agent.protocol.messages import QUIET_ROUNDS
from agent.run.loss import MessageLoss
from sim_world.convergence import quiet
from sim_world.events import Event, SetLoss, has_rogues, snapshot_of
from sim_world.reference.truth import Planned
from sim_world.result import build_result
from sim_world.world import World

R = TypeVar("R")  # a report of the runner's cost model
PAIR_SPAN = np.int64(1) << 32  # (receiver, sender) ids as one int64 key: ids are below 2**32


@dataclass
class RoundStats:
    round: int
    # robots whose cost, next hop, seq or request changed this round, plus (with loss) those that a
    # receiver holds another message of (`owing`)
    changed: int
    reachable: int  # robots with a cost


@dataclass
class Outcome:
    reports: dict[int, Any]  # the model's reports
    converged: bool
    rounds: int  # the last round in which anything changed
    messages: int  # deliveries: one per neighbour per broadcast
    bytes_sent: int
    wall_s: float
    ready_s: float = 0.0  # [s] of wall_s: building the swarm before its first round
    trace: list[RoundStats] = field(default_factory=list)
    events: list[dict[str, Any]] = field(
        default_factory=list
    )  # per scenario event: when it fired, when it settled
    refused: Counter[str] = field(default_factory=Counter)  # deliveries refused, by reason (claims checked)
    # Where the runner judged the tree itself (LockStep.judged): the reference it was judged against,
    # and where the tree differs from it
    reference: Planned | None = None
    mismatches: list[str] = field(default_factory=list)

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
            reference=self.reference,
            # what the receivers refused where claims are checked (a scenario with rogues)
            totals={"bad": sum(self.refused.values()), "bad_reasons": dict(self.refused)}
            if self.refused
            else None,
        )
        if self.events:
            result["events"] = self.events
        return result


class Core(Protocol):
    """The membership side of a batch core (a model's batch(), as agent/core/paper/batch.py BatchNodes)."""

    def add(self, rid: int, reading: SensorReading) -> None: ...
    def remove(self, rid: int) -> None: ...
    def set_reading(self, rid: int, reading: SensorReading) -> None: ...


def planning_readings(world: World) -> dict[int, SensorReading]:
    """Every robot's reading as its planner takes it: the carried object's returns told apart
    (agent/core/makeway.py plan_reading), as each robot does for itself."""
    return {rid: plan_reading(r) for rid, r in world.sense_all().items()}


def resync(
    core: Core, ids: list[int], known: Mapping[int, SensorReading], now: Mapping[int, SensorReading]
) -> None:
    """The core's robots and readings as the world's `now`, from `known` (robots `ids` hosted): the
    gone ones leave, new ones join, a changed reading is set; the others keep their state."""
    for gone in set(ids) - set(now):
        core.remove(gone)
    for rid, reading in now.items():
        was = known.get(rid)
        if was is None:
            core.add(rid, reading)
        elif was != reading:
            core.set_reading(rid, reading)


def lookup(keys: Ints, wanted: Ints) -> tuple[Ints, Bools]:
    """Positions of `wanted` in the sorted `keys`, and which are there at all."""
    at = np.searchsorted(keys, wanted)
    found = at < len(keys)
    found[found] = keys[at[found]] == wanted[found]
    return np.where(found, at, 0), found


class Columns(Protocol):
    """What the buses need of a core's message columns (agent/core/columns.py Columns)."""

    def take(self, index: Ints) -> Self: ...
    def put(self, rows: Ints | slice, other: Self) -> None: ...


C = TypeVar("C", bound=Columns)


def said_again(
    blocked: Bools, said: C, held: C, ids: Ints, out_said: C, last: tuple[Ints, C] | None
) -> tuple[Ints, Ints]:
    """The robots whose round was refused whole (a rogue the model cannot voice) say what they said
    before: `said` takes their rows of `held` (what the bus holds of them), and the round's own
    columns `out_said` their rows of the last round (`last`: its ids and said columns). Returns the
    rows found in the last round and their positions there, for the model's next-hop columns."""
    rows = np.flatnonzero(blocked)
    none = np.zeros(0, np.int64)
    if not len(rows):
        return none, none
    said.put(rows, held.take(rows))
    if last is None:
        return none, none
    at, found = lookup(last[0], ids[rows])
    rows, at = rows[found], at[found]
    out_said.put(rows, last[1].take(at))
    return rows, at


def owing(
    sender: Ints, ids: Ints, heard: Bools, msgs: Any, said: Any, refused: Bools, rogues: Mapping[int, object]
) -> int:
    """With loss, after a round's deliveries: the robots that some receiver they deliver to still holds
    another message of than their own (or none of), a delivery lost. They count as changed, so that
    the quiet rounds the judge waits for start only once every neighbour steps on their latest
    message (else a change lost QUIET_ROUNDS times in a row passes unseen). Per edge a sender
    delivers on: its position `sender`, and what the receiver holds (`heard`, `msgs`); a message
    refused whole, and a rogue's, owe nothing: their receivers keep the older one on purpose."""
    stale = ~heard | msgs.differs(said.take(sender))
    owes = np.zeros(len(ids), bool)
    owes[sender[stale]] = True
    owes &= ~refused
    for rid in rogues:
        k = int(np.searchsorted(ids, rid))
        if k < len(ids) and ids[k] == rid:
            owes[k] = False
    return int(np.count_nonzero(owes))


def relaid(cols: C, heard: Bools, at: Ints, found: Bools, blank: C) -> tuple[C, Bools]:
    """Rows at[k] of (cols, heard) where found[k], nothing heard elsewhere: a table moved to new rows
    (`blank`, as many rows as `at` with nothing in them, is filled and returned)."""
    rows = np.flatnonzero(found)
    if len(rows):
        blank.put(rows, cols.take(at[rows]))
    return blank, (found & heard[at]) if len(heard) else found


def state_of(core: Hosted) -> list[np.ndarray]:
    """A copy of the batch core's state that outlives a round (seq, feasibility distances, the next
    hop kept: its `state_names`)."""
    return [getattr(core, name).copy() for name in core.state_names]


def same_state(before: list[np.ndarray], core: Hosted) -> bool:
    """Is the core's state still `before` (state_of)?"""
    return all(np.array_equal(a, getattr(core, n)) for a, n in zip(before, core.state_names, strict=True))


class LockStep(ABC, Generic[R]):
    """Lock-step rounds of one batch core over an in-memory bus (subclasses: the core and the bus)."""

    def __init__(self, world: World, mission: Mission, rule: Rule, seed: int) -> None:
        self.world = world
        self.mission = mission
        self.model = model_of(mission)
        self.rule = rule
        self.refused: Counter[str] = Counter()  # deliveries refused, by reason (where claims are checked)
        self._loss = MessageLoss(0.0, seed)  # of each delivery of each message
        # True once a round's inputs were those of the round before: every later round says the same
        self._fixed = False
        self.round = -1
        self.messages = 0
        self.bytes_sent = 0
        self._bytes_per_round = 0
        self._reachable = 0  # robots with a cost after the last round
        self._sensed_version = -1
        self._reports: dict[int, R] | None = None  # built when asked for, until the next round

    @property
    def loss(self) -> float:
        """The probability that one delivery of one message is lost."""
        return self._loss.probability

    @loss.setter
    def loss(self, probability: float) -> None:
        self._loss.probability = probability

    @property
    def reports(self) -> dict[int, R]:
        """Every robot's report after the last round, as its node would give it."""
        if self._reports is None:
            self._reports = self._build_reports()
        return self._reports

    @abstractmethod
    def _build_reports(self) -> dict[int, R]: ...

    def judged(self, done: Outcome) -> Outcome:
        """The outcome of a run, judged by the runner if its model judges the tree itself (the others'
        are judged on their result.json: sim_world/outputs.py verify)."""
        return done

    @abstractmethod
    def core(self) -> Hosted:
        """The runner's batch core (every robot's node, as columns)."""

    def _follow_object(self) -> None:
        """The object measured anew (the world's object_size op, an ObjectChange event): every robot's
        node takes the mission with the new size and plans on from its state (docs/transport.md)."""
        obj = self.world.scenario.obj
        if obj != self.mission.obj:
            self.mission = replace(self.mission, obj=obj)
            self.core().set_mission(self.mission)
            self._fixed = False

    @abstractmethod
    def _sense(self) -> None:
        """Membership and readings after a change of the world; the others keep their state."""

    @abstractmethod
    def _round(self) -> RoundStats:
        """Run this round (self.round) of the core over the bus; sets _fixed, _reachable and
        _bytes_per_round, and counts the deliveries."""

    def step(self) -> RoundStats:
        """One synchronous round for every live robot."""
        self.round += 1
        self._reports = None
        if self.world.version != self._sensed_version:
            self._follow_object()
            self._sense()
        if self._fixed and not self.loss:  # the same inputs as last round: the same round again
            self.messages += self.deliveries()
            self.bytes_sent += self._bytes_per_round
            return RoundStats(self.round, 0, self._reachable)
        return self._round()

    @abstractmethod
    def deliveries(self) -> int:
        """Deliveries of one broadcast round on the current topology (one per edge)."""

    @abstractmethod
    def hold(self) -> None:
        """Loss begins: from now on every receiver holds its own copy of what it heard."""

    @abstractmethod
    def path_now(self) -> tuple[list[int], float | None]:
        """The planned path (robot ids) from start to goal after the last round, and its cost."""

    def _idle(self) -> bool:
        return self._fixed and not self.loss and self.world.version == self._sensed_version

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
            if skip > 0 and self._idle():
                trace.extend(RoundStats(self.round + k, 0, stats.reachable) for k in range(1, skip + 1))
                self.round += skip
                self.messages += skip * self.deliveries()
                self.bytes_sent += skip * self._bytes_per_round
        return trace

    def fire(self, event: Event) -> None:
        """A scenario event: loss changes the bus, anything else the world (which the next round senses)."""
        if isinstance(event, SetLoss):
            if event.probability and not self.loss:
                self.hold()
            self.loss = event.probability
        else:
            event.apply(self.world)


def drive(
    swarm: LockStep[Any],
    events: tuple[Event, ...],
    max_rounds: int | None,
    on_round: Callable[[RoundStats], None] | None,
) -> tuple[bool, int, list[RoundStats], list[dict[str, Any]]]:
    """Plan until settled; then fire each event (when settled, or at its "round") and settle again.
    Returns (converged, the last change, the trace, the events' records)."""

    def limit() -> int:
        return max_rounds if max_rounds is not None else 4 * len(swarm.world.robot_ids()) + 20

    converged, last_change, trace = swarm.run_until_settled(max_rounds=limit(), on_round=on_round)
    records = []
    for event in events:
        if event.round is not None:
            trace.extend(swarm.advance_to(event.round - 1))
        swarm.fire(event)
        fired = swarm.round + 1
        converged, last_change, more = swarm.run_until_settled(max_rounds=limit(), on_round=on_round)
        trace.extend(more)
        path, cost = swarm.path_now()
        best = model_of(swarm.mission).best
        routes = {rid: best(r) for rid, r in swarm.reports.items()}
        records.append(
            event.record(
                fired_round=fired,
                gone_round=fired if event.ends_agents() else None,  # in lockstep, gone as it fires
                reconverged_round=max(last_change, fired),
                converged=converged,
                path=path,
                path_cost=cost,
                snapshot=snapshot_of({rid: (r.cost, r.next_hop) for rid, r in routes.items()}),
            )
        )
    return converged, last_change, trace, records


def outcome(
    swarm: LockStep[Any],
    t0: float,
    run: tuple[bool, int, list[RoundStats], list[dict[str, Any]]],
    refused: Counter[str] | None = None,
) -> Outcome:
    """The Outcome of a driven run (drive's answer), its wall time from t0 (time.perf_counter)."""
    converged, last_change, trace, records = run
    return Outcome(
        reports=dict(swarm.reports),
        converged=converged,
        rounds=max(last_change, 0),
        messages=swarm.messages,
        bytes_sent=swarm.bytes_sent,
        wall_s=time.perf_counter() - t0,
        trace=trace,
        events=records,
        refused=refused if refused is not None else Counter(),
    )


def run_memory(
    world: World,
    mission: Mission,
    *,
    events: tuple[Event, ...] = (),
    rule: Rule | None = None,
    max_rounds: int | None = None,
    on_round: Callable[[RoundStats], None] | None = None,
    watch: Callable[[LockStep[Any], RoundStats], None] | None = None,
) -> Outcome:
    """Plan until settled; then fire each event (when settled, or at its "round") and settle again.
    The mission's cost model gives the runner (its `lockstep` part: paper.py MemorySwarm for the
    models over robots), which judges the outcome its way."""
    model = model_of(mission)
    refusal = rogue_refusal(model) if has_rogues(events) else None
    if refusal is not None:
        raise ValueError(refusal)
    t0 = time.perf_counter()
    swarm: LockStep[Any] = model_part(model, lambda p: p.lockstep)(
        world, mission, rule or mission.rule, events=events
    )
    ready_s = time.perf_counter() - t0
    # `watch` sees the swarm after every round stepped: an observer (deploy/ros/mcap.py records it),
    # whose time is not the planning's, so not in wall_s
    each = on_round
    watched = [0.0]  # [s]
    if watch is not None:

        def each(stats: RoundStats) -> None:
            if on_round is not None:
                on_round(stats)
            t = time.perf_counter()
            watch(swarm, stats)
            watched[0] += time.perf_counter() - t

    done = outcome(swarm, t0, drive(swarm, events, max_rounds, each), swarm.refused)
    done.wall_s -= watched[0]
    done.ready_s = ready_s
    return swarm.judged(done)
