"""The batch core against its specification: BatchNodes must say, round by round, exactly what one
BellmanFordNode per robot says when both are fed the same readings and the same inboxes.

Random cases cover what a swarm meets: every class (S, SM, U), every metric and Table 1 constant
(alpha 0 makes zero-cost edges, tau > 0 the rotation term), both rules, lost deliveries, readings that
change (a door: classes and neighbourhoods change), robots that leave and late joiners, and corrupted
state (arbitrary seqs, feasibility distances and held messages) that must wash out the same way.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

import numpy as np
import pytest

from agent.core.columns import Inbox
from agent.core.paper.batch import BatchNodes, inbox_of
from agent.core.paper.columns import Messages, Round
from agent.core.paper.node import BellmanFordNode
from agent.core.routes import Feasibility, Rule
from agent.core.types import (
    CostParams,
    Metric,
    Mission,
    NeighborObs,
    ObjectSpec,
    SafetyClass,
    SensorReading,
    StateMessage,
)
from tests.touched import TouchedCheck

OBJ = ObjectSpec(length=0.8, width=0.3)


def _readings(
    rng: random.Random, pos: dict[int, tuple[float, float, float]], comm: float, walls: bool
) -> dict[int, SensorReading]:
    """Own-frame readings of robots at (x, y, heading): line of sight is everyone within comm, and
    the nearest obstacle is random, so every class occurs (U below 0.15 m, S from 0.427 m). With
    `walls` the obstacles' directions come from a few global ones, so neighbours' theta_d agree up
    to the float noise of turning between frames (Table 1's rotation term must see no rotation). Some
    carry a random scan. One world's readings disagree here, so the witness refutes many claims
    (agent/core/paper/witness.py): the batch core must refute the same ones."""
    out = {}
    for i, (x, y, h) in pos.items():
        nbs = []
        for j, (xj, yj, hj) in pos.items():
            if j != i and math.hypot(xj - x, yj - y) <= comm:
                bearing = math.atan2(yj - y, xj - x) - h
                nbs.append(NeighborObs(j, math.hypot(xj - x, yj - y), bearing, hj - h))
        rng.shuffle(nbs)
        d_min = rng.choice([rng.uniform(0.05, 0.15), rng.uniform(0.15, 0.43), rng.uniform(0.43, 2.0)])
        bearing = rng.choice([0.0, math.pi / 2, 0.3]) - h if walls else rng.uniform(-math.pi, math.pi)
        if rng.random() < 0.3:  # a range scan: its hits are obstacle points the witness uses too
            reach, noise = rng.uniform(0.3, 1.5), rng.choice([0.0, 0.01])
            scan = tuple(rng.choice([reach, rng.uniform(d_min, reach)]) for _ in range(rng.choice([4, 16])))
            out[i] = SensorReading(tuple(nbs), d_min, bearing, scan, reach, noise)
        else:
            out[i] = SensorReading(tuple(nbs), d_min, bearing)
    return out


@dataclass
class Case:
    seed: int
    rng: random.Random = field(init=False)
    mission: Mission = field(init=False)
    rule: Rule = field(init=False)
    pos: dict[int, tuple[float, float, float]] = field(init=False)
    comm: float = field(init=False)
    loss: float = field(init=False)
    walls: bool = field(init=False)

    def __post_init__(self) -> None:
        rng = self.rng = random.Random(self.seed)
        n = rng.randint(2, 40)
        self.comm = rng.uniform(0.4, 1.2)
        # grid-snapped positions and headings make exact ties and parallel walls, as real worlds do
        snap = rng.random() < 0.3
        self.pos = {}
        for i in rng.sample(range(200), n):
            x, y = rng.uniform(0, 3), rng.uniform(0, 3)
            h = rng.uniform(-math.pi, math.pi)
            if snap:
                x, y, h = round(x * 4) / 4, round(y * 4) / 4, rng.choice([0.0, math.pi / 2])
            self.pos[i] = (x, y, h)
        cost = CostParams(
            alpha=rng.choice([0.0, 0.5, 1.0, 2.5]),
            force=rng.choice([1.0, 0.7]),
            torque=rng.choice([0.0, 0.0, 1.0, 0.3]),
            metric=rng.choice([Metric.EUCLIDEAN, Metric.EUCLIDEAN, Metric.HOPS]),
        )
        every = rng.choice([1, 1, 2, 3])  # next_hop_every: the paper's damped next hop, or none
        self.mission = Mission(OBJ, cost, goal=rng.choice(sorted(self.pos)), next_hop_every=every)
        self.rule = Rule.PLAIN if rng.random() < 0.15 else Rule.FEASIBLE
        self.loss = rng.choice([0.0, 0.0, 0.1, 0.4])
        self.walls = rng.random() < 0.4


def _random_message(rng: random.Random, round_no: int) -> StateMessage:
    cls = rng.choice(list(SafetyClass))
    cost = None if cls is SafetyClass.U or rng.random() < 0.3 else rng.choice([0.0, rng.uniform(0, 10)])
    theta = rng.uniform(0, math.pi) if cls is SafetyClass.SM else None
    return StateMessage(round_no, cls, cost, theta, rng.randint(0, 30), rng.randint(0, 6), rng.random() < 0.3)


class Pair:
    """The scalar nodes and the batch core of one case, with each receiver's held messages."""

    def __init__(self, case: Case) -> None:
        self.case = case
        self.readings = _readings(case.rng, case.pos, case.comm, case.walls)
        self.scalar = {i: BellmanFordNode(i, case.mission, case.rule) for i in case.pos}
        self.batch = BatchNodes(case.pos, case.mission, case.rule)
        for i, r in self.readings.items():
            self.batch.set_reading(i, r)
        self.held: dict[int, dict[int, StateMessage]] = {i: {} for i in case.pos}
        self.round = -1
        self.touched = TouchedCheck()  # the rows it names hold every change

    def corrupt(self) -> None:
        """The same arbitrary state in both: seqs, feasibility distances, held messages."""
        rng = self.case.rng
        for i, node in self.scalar.items():
            if rng.random() < 0.3:
                node.seq = rng.randint(0, 8)
                node.fd = (
                    None
                    if rng.random() < 0.3
                    else Feasibility(rng.randint(0, 8), rng.uniform(0, 8), rng.randint(0, 20))
                )
                k = self.batch.position(i)
                if self.case.mission.next_hop_every > 1:  # the next hop kept, and for how long
                    ids = [nb.id for nb in self.readings[i].neighbors]
                    node._next = rng.choice([None, *ids])
                    node._kept = rng.randint(0, self.case.mission.next_hop_every)
                    self.batch.held[k] = 0 if node._next is None else node._next + 1
                    self.batch.kept[k] = node._kept
                self.batch.seq[k] = node.seq
                self.batch.has_fd[k] = node.fd is not None
                if node.fd is not None:
                    self.batch.fd_seq[k], self.batch.fd_cost[k], self.batch.fd_hops[k] = (
                        node.fd.seq,
                        node.fd.cost,
                        node.fd.hops,
                    )
        self._corrupt_held()

    def _corrupt_held(self) -> None:
        rng = self.case.rng
        for i in self.scalar:
            for nb in self.readings[i].neighbors:
                if rng.random() < 0.3:
                    self.held[i][nb.id] = _random_message(rng, max(self.round, 0))

    def _compare(self, out: Round, views: dict[int, dict[int, StateMessage]]) -> dict[int, StateMessage]:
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
            assert node.refuted == out.refuted[k], f"case {self.case.seed} round {r} robot {i}"
            assert node.theta_refuted == out.theta_refuted[k], f"case {self.case.seed} round {r} robot {i}"
            sent[i] = want_msg
        return sent

    def step(self) -> None:
        self.round += 1
        sent = self._compare(self.batch.step(inbox_of(self.batch, self.held)), self.held)
        rng = self.case.rng
        for i, msg in sent.items():  # each delivery lost on its own; a lost one leaves the older message
            for nb in self.readings[i].neighbors:
                if nb.id in self.held and not (self.case.loss and rng.random() < self.case.loss):
                    self.held[nb.id][i] = msg

    def change_world(self) -> None:
        """A door: some robots move a little (classes, theta and neighbourhoods change)."""
        rng = self.case.rng
        for i in rng.sample(sorted(self.case.pos), max(1, len(self.case.pos) // 4)):
            x, y, h = self.case.pos[i]
            self.case.pos[i] = (x + rng.uniform(-0.3, 0.3), y + rng.uniform(-0.3, 0.3), h)
        self.readings = _readings(rng, self.case.pos, self.case.comm, self.case.walls)
        for i, reading in self.readings.items():
            self.batch.set_reading(i, reading)
            ids = {nb.id for nb in reading.neighbors}
            self.held[i] = {j: m for j, m in self.held[i].items() if j in ids}

    def remove(self, i: int) -> None:
        del self.case.pos[i], self.scalar[i], self.held[i]
        self.batch.remove(i)
        self._resense()

    def add(self, i: int) -> None:
        rng = self.case.rng
        self.case.pos[i] = (rng.uniform(0, 3), rng.uniform(0, 3), rng.uniform(-math.pi, math.pi))
        self.scalar[i] = BellmanFordNode(i, self.case.mission, self.case.rule)
        self.held[i] = {}
        self._resense(joined=i)

    def _resense(self, joined: int | None = None) -> None:
        self.readings = _readings(self.case.rng, self.case.pos, self.case.comm, self.case.walls)
        for i, reading in self.readings.items():
            if i == joined:
                self.batch.add(i, reading)
            else:
                self.batch.set_reading(i, reading)
            ids = {nb.id for nb in reading.neighbors}
            self.held[i] = {j: m for j, m in self.held[i].items() if j in ids}


class SharedPair(Pair):
    """Every receiver holds the same from each sender, as the robots of a packed process do: the batch
    core's step_held, fed a table by sender id and told which senders changed (or, now and then, a
    superset of them, or nothing: then it must look at everyone). A lost message is lost for all."""

    SIZE = 512  # ids of a case stay below this, joiners included

    def __init__(self, case: Case) -> None:
        super().__init__(case)
        self.table: dict[int, StateMessage] = {}
        self.changed: set[int] = set()

    def _corrupt_held(self) -> None:
        rng = self.case.rng
        for j in self.scalar:
            if rng.random() < 0.3:
                self.table[j] = _random_message(rng, max(self.round, 0))
                self.changed.add(j)

    def step(self) -> None:
        self.round += 1
        rng = self.case.rng
        views = {
            i: {nb.id: self.table[nb.id] for nb in self.readings[i].neighbors if nb.id in self.table}
            for i in self.scalar
        }
        msgs, heard = Messages.of([self.table.get(j) for j in range(self.SIZE)])
        hint = self.changed | ({rng.randrange(self.SIZE)} if rng.random() < 0.3 else set())
        changed = None if rng.random() < 0.1 else np.array(sorted(hint), np.int64)
        self.changed = set()
        sent = self._compare(self.batch.step_held(Inbox(heard, msgs), changed), views)
        for i, msg in sent.items():
            if not (self.case.loss and rng.random() < self.case.loss) and self.table.get(i) != msg:
                self.table[i] = msg
                self.changed.add(i)

    def remove(self, i: int) -> None:
        super().remove(i)
        if self.table.pop(i, None) is not None:
            self.changed.add(i)


@pytest.mark.parametrize("shared", [False, True], ids=["per-receiver", "shared"])
@pytest.mark.parametrize("seed", range(300))
def test_batch_core_says_what_the_scalar_nodes_say(seed: int, shared: bool) -> None:
    case = Case(seed)
    pair = SharedPair(case) if shared else Pair(case)
    rng = case.rng
    if rng.random() < 0.3:
        pair.corrupt()
    for _ in range(rng.randint(5, 40)):
        pair.step()
    for _ in range(rng.randint(0, 3)):
        what = rng.choice(["world", "remove", "add", "corrupt"])
        if what == "world":
            pair.change_world()
        elif what == "remove" and len(pair.scalar) > 2:
            pair.remove(rng.choice(sorted(pair.scalar)))
        elif what == "add":
            pair.add(max(pair.scalar) + 1 + rng.randint(0, 5))
        else:
            pair.corrupt()
        for _ in range(rng.randint(3, 25)):
            pair.step()


def test_columns_round_trip_messages() -> None:
    rng = random.Random(7)
    msgs = [None if rng.random() < 0.2 else _random_message(rng, 5) for _ in range(50)]
    cols, heard = Messages.of(msgs)
    for k, m in enumerate(msgs):
        assert heard[k] == (m is not None)
        if m is not None:
            assert cols.message(k, 5) == m


def test_a_robot_without_neighbours_and_an_empty_batch_step() -> None:
    mission = Mission(OBJ, CostParams(), goal=3)
    nodes = BatchNodes([3, 9], mission)
    lone = SensorReading((), 1.0, 0.0)
    nodes.set_reading(3, lone)
    nodes.set_reading(9, lone)
    owner, _ = nodes.edges()
    out = nodes.step(Inbox(np.zeros(len(owner), bool), Messages.empty(len(owner))))
    assert out.report(nodes, 0, 0).cost == 0.0  # the goal
    assert out.report(nodes, 1, 0).cost is None
    nodes.remove(3)
    nodes.remove(9)
    out = nodes.step(Inbox(np.zeros(0, bool), Messages.empty(0)))
    assert len(out.said.cost) == 0


def test_a_robot_needs_a_reading_and_ids_are_unique() -> None:
    nodes = BatchNodes([1, 2], Mission(OBJ, CostParams(), goal=1))
    nodes.set_reading(1, SensorReading((), 1.0, 0.0))
    with pytest.raises(ValueError, match="no reading"):
        nodes.edges()
    with pytest.raises(ValueError, match="hosted already"):
        nodes.add(1, SensorReading((), 1.0, 0.0))
    with pytest.raises(KeyError):
        nodes.set_reading(5, SensorReading((), 1.0, 0.0))


@pytest.mark.parametrize("seed", range(20))
def test_heard_by_names_the_robots_that_hear_a_sender(seed: int) -> None:
    """heard_by (step_held's lookup of who hears a changed row) against its definition, with senders
    nobody hears, repeated ones and ids past every neighbour's."""
    from agent.core.columns import heard_by, hearers

    rng = np.random.default_rng(seed)
    k = int(rng.integers(0, 30))
    degree = rng.integers(0, 6, k)
    owner = np.repeat(np.arange(k, dtype=np.int64), degree)
    nbr = rng.integers(0, 40, len(owner)).astype(np.int64)
    senders = rng.integers(-2, 45, int(rng.integers(0, 20))).astype(np.int64)
    got = np.zeros(k, bool)
    got[heard_by(hearers(owner, nbr), senders)] = True
    assert got.tolist() == [any(int(j) in senders.tolist() for j in nbr[owner == i]) for i in range(k)]
