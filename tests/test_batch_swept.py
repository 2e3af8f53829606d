"""The swept batch core against its specification: BatchSwept must say, round by round, exactly what
one SweptNode per robot says when both are fed the same readings and the same inboxes.

Readings come from small generated worlds with scans (so places of every class, gaps and moves occur),
under random Table 1 constants (alpha 0 makes zero-cost moves, tau > 0 the rotation term), both rules
and metrics. Cases add lost deliveries, doors (some robots' beams in a sector shortened, neighbours
lost), robots that leave and late joiners, and corrupted state (arbitrary seqs, per-bin feasibility
distances and held messages, beams included) that must wash out the same way. Each case runs without
damping and with next_hop_every 3 (each bin keeping its next hop: the kept hops are corrupted too).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pytest

from agent.core.routes import Feasibility, Rule
from agent.core.swept.batch import BatchSwept
from agent.core.swept.batch_view import view_of, views_of
from agent.core.swept.columns import SweptColumns, SweptInbox, SweptRound, swept_inbox_of
from agent.core.swept.node import SweptMessage, SweptNode
from agent.core.swept.place import BINS, wire_scan
from agent.core.types import CostParams, Metric, Mission, ObjectSpec, SensorReading
from agent.protocol.messages import cost_to_map
from sim_world.checks import ScenarioError
from sim_world.generated_worlds import generated_scenario
from sim_world.scenario import parse_scenario
from sim_world.world import World
from tests.touched import TouchedCheck


def _world(rng: random.Random, n: int, cost: CostParams) -> tuple[dict[int, SensorReading], Mission]:
    obj = rng.choice([(0.6, 0.25), (0.5, 0.2), (0.8, 0.3)])
    while True:  # a small field can be all obstacle: then another seed
        data: dict[str, Any] = generated_scenario(n, rng.randrange(10_000))
        data["object"] = {"length": obj[0], "width": obj[1]}
        data["comm_range"] *= rng.uniform(0.8, 1.3)
        try:
            scn = parse_scenario(data | {"cost": cost_to_map(cost)})
        except ScenarioError:
            continue
        break
    readings = World(scn).sense_all()
    goal = rng.choice(sorted(readings))
    return readings, Mission(ObjectSpec(*obj), cost, goal)


@dataclass
class Case:
    seed: int
    every: int = 1  # next_hop_every
    rng: random.Random = field(init=False)
    mission: Mission = field(init=False)
    rule: Rule = field(init=False)
    readings: dict[int, SensorReading] = field(init=False)
    loss: float = field(init=False)

    def __post_init__(self) -> None:
        rng = self.rng = random.Random(self.seed)
        cost = CostParams(
            alpha=rng.choice([0.0, 0.5, 1.0, 2.0, 2.5]),
            force=rng.choice([1.0, 0.7]),
            torque=rng.choice([0.0, 1.0, 1.0, 0.3]),
            metric=rng.choice([Metric.EUCLIDEAN, Metric.EUCLIDEAN, Metric.HOPS]),
            model="swept",
        )
        self.readings, self.mission = _world(rng, rng.randint(4, 36), cost)
        self.rule = Rule.PLAIN if rng.random() < 0.15 else Rule.FEASIBLE
        self.loss = rng.choice([0.0, 0.0, 0.1, 0.4])
        self.mission = replace(self.mission, next_hop_every=self.every)


def _random_scan(rng: random.Random, like: SensorReading) -> tuple[float, ...]:
    return wire_scan([rng.uniform(0.05, like.scan_range * 1.1) for _ in like.scan])


def _random_message(rng: random.Random, round_no: int, scan: tuple[float, ...]) -> SweptMessage:
    costs = tuple(None if rng.random() < 0.4 else rng.choice([0.0, rng.uniform(0, 10)]) for _ in range(BINS))
    hops = tuple(0 if c is None and rng.random() < 0.5 else rng.randint(0, 30) for c in costs)
    return SweptMessage(round_no, costs, hops, rng.randint(0, 6), rng.random() < 0.3, scan)


def _door(rng: random.Random, reading: SensorReading) -> SensorReading:
    """A door closing on one side of the robot: a sector of beams shortened, a neighbour or two lost."""
    scan = list(reading.scan)
    if scan:
        start, width = rng.randrange(len(scan)), rng.randint(1, len(scan) // 3)
        near = rng.uniform(0.1, reading.scan_range)
        for k in range(start, start + width):
            scan[k % len(scan)] = min(scan[k % len(scan)], near)
    nbs = tuple(nb for nb in reading.neighbors if rng.random() < 0.8)
    return replace(reading, neighbors=nbs, scan=tuple(scan))


class Pair:
    """The scalar nodes and the batch core of one case, with each receiver's held messages."""

    def __init__(self, case: Case) -> None:
        self.case = case
        self.readings = dict(case.readings)
        self.scalar = {i: SweptNode(i, case.mission, case.rule) for i in self.readings}
        self.batch = BatchSwept(self.readings, case.mission, case.rule)
        for i, r in self.readings.items():
            self.batch.set_reading(i, r)
        self.held: dict[int, dict[int, SweptMessage]] = {i: {} for i in self.readings}
        self.round = -1
        self.touched = TouchedCheck()  # the rows it names hold every change

    def corrupt(self) -> None:
        """The same arbitrary state in both: seqs, per-bin feasibility distances, held messages."""
        rng = self.case.rng
        for i, node in self.scalar.items():
            if rng.random() < 0.3:
                k = self.batch.position(i)
                node.seq = rng.randint(0, 8)
                self.batch.seq[k] = node.seq
                for h in range(BINS):
                    fd = (
                        None
                        if rng.random() < 0.4
                        else Feasibility(rng.randint(0, 8), rng.uniform(0, 8), rng.randint(0, 20))
                    )
                    node.fd[h] = fd
                    self.batch.has_fd[k, h] = fd is not None
                    if fd is not None:
                        self.batch.fd_seq[k, h], self.batch.fd_cost[k, h], self.batch.fd_hops[k, h] = (
                            fd.seq,
                            fd.cost,
                            fd.hops,
                        )
                if self.case.every > 1:  # the next hop each bin keeps, and for how long
                    ids = [nb.id for nb in self.readings[i].neighbors]
                    for h in range(BINS):
                        nxt = (
                            rng.choice(ids) * BINS + rng.randrange(BINS)
                            if ids and rng.random() < 0.7
                            else None
                        )
                        node._next[h], node._kept[h] = nxt, rng.randint(0, self.case.every)
                        self.batch.held[k, h] = 0 if nxt is None else nxt + 1
                        self.batch.kept[k, h] = node._kept[h]
        self._corrupt_held()

    def _scan_for(self, sender: int) -> tuple[float, ...]:
        rng, reading = self.case.rng, self.readings[sender]
        return wire_scan(reading.scan) if rng.random() < 0.7 else _random_scan(rng, reading)

    def _corrupt_held(self) -> None:
        rng = self.case.rng
        for i in self.scalar:
            for nb in self.readings[i].neighbors:
                if nb.id in self.readings and rng.random() < 0.3:
                    self.held[i][nb.id] = _random_message(rng, max(self.round, 0), self._scan_for(nb.id))

    def _compare(self, out: SweptRound, views: dict[int, dict[int, SweptMessage]]) -> dict[int, SweptMessage]:
        """Step the scalar nodes on `views` and require what the batch said in `out`; their messages."""
        self.touched.see(self.batch, out)
        r = self.round
        sent = {}
        for i, node in self.scalar.items():
            k = self.batch.position(i)
            want_report, want_msg = node.step(r, self.readings[i], views[i])
            got_report, got_msg = out.report(self.batch, k, r), out.said.message(k, r)
            assert got_report == want_report, f"case {self.case.seed} round {r} robot {i}"
            assert got_msg == want_msg, f"case {self.case.seed} round {r} robot {i}"
            assert node.seq == self.batch.seq[k]
            for h in range(BINS):
                fd = node.fd[h]
                assert self.batch.has_fd[k, h] == (fd is not None)
                if fd is not None:
                    got = (self.batch.fd_seq[k, h], self.batch.fd_cost[k, h], self.batch.fd_hops[k, h])
                    assert got == (fd.seq, fd.cost, fd.hops)
            held = [0 if h is None else h + 1 for h in node._next]
            assert self.batch.held[k].tolist() == held and self.batch.kept[k].tolist() == node._kept
            sent[i] = want_msg
        return sent

    def step(self) -> None:
        self.round += 1
        sent = self._compare(self.batch.step(swept_inbox_of(self.batch, self.held)), self.held)
        rng = self.case.rng
        for i, msg in sent.items():  # each delivery lost on its own; a lost one leaves the older message
            for nb in self.readings[i].neighbors:
                if nb.id in self.held and not (self.case.loss and rng.random() < self.case.loss):
                    self.held[nb.id][i] = msg

    def door(self) -> None:
        rng = self.case.rng
        for i in rng.sample(sorted(self.readings), max(1, len(self.readings) // 4)):
            self._set(i, _door(rng, self.readings[i]))

    def _set(self, i: int, reading: SensorReading) -> None:
        self.readings[i] = reading
        self.batch.set_reading(i, reading)
        ids = {nb.id for nb in reading.neighbors}
        self.held[i] = {j: m for j, m in self.held[i].items() if j in ids}

    def remove(self, i: int) -> None:
        del self.readings[i], self.scalar[i], self.held[i]
        self.batch.remove(i)
        for j, reading in list(self.readings.items()):
            if any(nb.id == i for nb in reading.neighbors):
                self._set(j, replace(reading, neighbors=tuple(nb for nb in reading.neighbors if nb.id != i)))

    def add(self, i: int) -> None:
        """A late joiner: a copy of some robot's reading (it sees what that one sees), heard by a few."""
        rng = self.case.rng
        like = self.readings[rng.choice(sorted(self.readings))]
        self.readings[i] = like
        self.scalar[i] = SweptNode(i, self.case.mission, self.case.rule)
        self.held[i] = {}
        self.batch.add(i, like)
        for nb in like.neighbors:
            if nb.id in self.readings and rng.random() < 0.7:
                theirs = self.readings[nb.id]
                seen = nb._replace(id=i, bearing=nb.bearing + math.pi, rel_heading=-nb.rel_heading)
                self._set(nb.id, replace(theirs, neighbors=(*theirs.neighbors, seen)))


class SharedPair(Pair):
    """Every receiver holds the same from each sender, as the robots of a packed process do: the batch
    core's step_held, fed a table by sender id and told which senders changed (or, now and then, a
    superset of them, or nothing: then it must look at everyone). A lost message is lost for all."""

    SIZE = 512  # ids of a case stay below this, joiners included

    def __init__(self, case: Case) -> None:
        super().__init__(case)
        self.table: dict[int, SweptMessage] = {}
        self.changed: set[int] = set()

    def _corrupt_held(self) -> None:
        rng = self.case.rng
        for j in self.scalar:
            if rng.random() < 0.3:
                self.table[j] = _random_message(rng, max(self.round, 0), self._scan_for(j))
                self.changed.add(j)

    def step(self) -> None:
        self.round += 1
        rng = self.case.rng
        views = {
            i: {nb.id: self.table[nb.id] for nb in self.readings[i].neighbors if nb.id in self.table}
            for i in self.scalar
        }
        beams = len(next(iter(self.readings.values())).scan)
        msgs, heard = SweptColumns.of([self.table.get(j) for j in range(self.SIZE)], beams)
        hint = self.changed | ({rng.randrange(self.SIZE)} if rng.random() < 0.3 else set())
        changed = None if rng.random() < 0.1 else np.array(sorted(hint), np.int64)
        self.changed = set()
        if self.round % 5 == 1:  # the move tables between its robots priced ahead (a packed process's start)
            self.batch.warm_local()
        sent = self._compare(self.batch.step_held(SweptInbox(heard, msgs), changed), views)
        for i, msg in sent.items():
            if not (self.case.loss and rng.random() < self.case.loss) and self.table.get(i) != msg:
                self.table[i] = msg
                self.changed.add(i)

    def remove(self, i: int) -> None:
        super().remove(i)
        if self.table.pop(i, None) is not None:
            self.changed.add(i)


def _drive(seed: int, shared: bool, every: int) -> None:
    case = Case(seed, every)
    pair = SharedPair(case) if shared else Pair(case)
    rng = case.rng
    if rng.random() < 0.3:
        pair.corrupt()
    for _ in range(rng.randint(5, 30)):
        pair.step()
    for _ in range(rng.randint(0, 3)):
        what = rng.choice(["door", "remove", "add", "corrupt"])
        if what == "door":
            pair.door()
        elif what == "remove" and len(pair.scalar) > 2:
            pair.remove(rng.choice(sorted(pair.scalar)))
        elif what == "add":
            pair.add(max(pair.scalar) + 1 + rng.randint(0, 5))
        else:
            pair.corrupt()
        for _ in range(rng.randint(3, 20)):
            pair.step()


@pytest.mark.parametrize("every", [1, 3], ids=["undamped", "every-3"])
@pytest.mark.parametrize("shared", [False, True], ids=["per-receiver", "shared"])
@pytest.mark.parametrize("seed", range(2))
def test_batch_swept_says_what_the_swept_nodes_say(seed: int, shared: bool, every: int) -> None:
    _drive(seed, shared, every)


@pytest.mark.slow
@pytest.mark.parametrize("every", [1, 3], ids=["undamped", "every-3"])
@pytest.mark.parametrize("shared", [False, True], ids=["per-receiver", "shared"])
@pytest.mark.parametrize("seed", range(2, 20))
def test_batch_swept_says_what_the_swept_nodes_say_many(seed: int, shared: bool, every: int) -> None:
    _drive(seed, shared, every)


def test_columns_round_trip_messages() -> None:
    rng = random.Random(7)
    scan = wire_scan([rng.uniform(0.1, 2.0) for _ in range(30)])
    msgs = [None if rng.random() < 0.2 else _random_message(rng, 5, scan) for _ in range(50)]
    cols, heard = SweptColumns.of(msgs)
    assert cols.beams == 30
    for k, m in enumerate(msgs):
        assert heard[k] == (m is not None)
        if m is not None:
            assert cols.message(k, 5) == m
    assert not np.any(cols.differs(cols.copy()))
    with pytest.raises(ValueError, match="different lengths"):
        SweptColumns.of([_random_message(rng, 0, scan), _random_message(rng, 0, scan[:3])])


def test_a_robot_without_neighbours_and_an_empty_batch_step() -> None:
    rng = random.Random(3)
    readings, mission = _world(rng, 20, CostParams(alpha=2.0, torque=1.0, model="swept"))
    free = replace(next(iter(readings.values())), neighbors=(), scan=(10.0,) * 90, scan_range=10.0)
    nodes = BatchSwept([3, 9], replace(mission, goal=3))
    assert nodes.beams == 0
    nodes.set_reading(3, free)
    assert nodes.beams == 90  # known before the first step
    nodes.set_reading(9, free)
    owner, _ = nodes.edges()
    out = nodes.step(SweptInbox(np.zeros(len(owner), bool), SweptColumns.empty(len(owner), 90)))
    assert out.report(nodes, 0, 0).costs == (0.0,) * BINS  # the goal, free to turn all round
    assert out.report(nodes, 1, 0).costs == (None,) * BINS
    assert list(out.routed()) == [True, False]
    nodes.remove(3)
    nodes.remove(9)
    out = nodes.step(SweptInbox(np.zeros(0, bool), SweptColumns.empty(0)))
    assert out.said.costs.shape == (0, BINS)


def test_a_robot_needs_a_reading_and_ids_are_unique() -> None:
    mission = Mission(ObjectSpec(0.6, 0.25), CostParams(model="swept"), goal=1)
    nodes = BatchSwept([1, 2], mission)
    lone = SensorReading((), 1.0, 0.0)
    nodes.set_reading(1, lone)
    with pytest.raises(ValueError, match="no reading"):
        nodes.edges()
    with pytest.raises(ValueError, match="hosted already"):
        nodes.add(1, lone)
    with pytest.raises(KeyError):
        nodes.set_reading(5, lone)
    nodes.set_reading(2, SensorReading((), 1.0, 0.0, (1.0,) * 4, 2.0))
    with pytest.raises(ValueError, match="different lengths"):
        nodes.edges()


@pytest.mark.parametrize("seed", [0, 1])
def test_views_made_together_are_each_readings_own(seed: int) -> None:
    """views_of rounds every reading's beams as one array: the views are view_of's, field for field
    (beams of NaN, inf, negative and past 65.535 m among them; readings of another width apart)."""
    rng = random.Random(seed)
    readings, mission = _world(rng, 30, CostParams(model="swept"))
    odd = [math.nan, math.inf, -1.0, 70.0]
    some = [
        r
        if k % 3
        else replace(r, scan=tuple(odd[k % 4] if j == k % len(r.scan) else b for j, b in enumerate(r.scan)))
        for k, r in enumerate(readings.values())
    ]
    for group in (some, [*some[:3], replace(some[3], scan=some[3].scan[:10])], []):
        assert [repr(v) for v in views_of(group, mission)] == [repr(view_of(r, mission)) for r in group]
