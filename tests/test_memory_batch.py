"""The in-memory runner on the batch core against its specification: a plain lock-step loop of one
BellmanFordNode per robot whose every message goes through the wire (encode, then decode near the
round and the sender's seq), each delivery lost on its own with the same seeded draws.

Random worlds (tests/worlds.py) with doors that close and open, robots that leave and join, message
loss that starts, changes and stops, events due at a distant round, and corrupted state; the runner
must give the same reports, round statistics, message and byte counts, round by round.
"""

from __future__ import annotations

import random
from collections import Counter
from dataclasses import replace
from typing import Any, cast

import pytest
from memory_views import inbox_of, nodes_of
from worlds import random_scenario

from agent.core.paper.node import BellmanFordNode
from agent.core.paper.wire import decode, encode
from agent.core.routes import Feasibility, Rule
from agent.core.types import Mission, NodeReport, SensorReading, StateMessage
from agent.run.loss import MessageLoss
from deploy.launch.memory import paper as memory
from deploy.launch.memory.lockstep import Outcome, RoundStats, run_memory
from deploy.launch.memory.paper import MemorySwarm
from sim_world.events import AddRobots, CloseDoor, Event, OpenDoor, RemoveRobots, SetLoss
from sim_world.result import follow_path
from sim_world.scenario import Scenario, parse_scenario
from sim_world.world import World


class SpecSwarm:
    """The specification: every node steps every round on what it holds, and what it sends is
    encoded and decoded as on the network."""

    def __init__(
        self,
        world: World,
        mission: Mission,
        rule: Rule = Rule.FEASIBLE,
        seed: int = 0,
        *,
        events: object = (),
    ) -> None:
        self.world, self.mission, self.rule = world, mission, rule
        self.loss = MessageLoss(0.0, seed)
        self.nodes: dict[int, BellmanFordNode] = {}
        self.inbox: dict[int, StateMessage] = {}  # without loss, every receiver holds the latest
        self.inbox_of: dict[int, dict[int, StateMessage]] = {}  # with loss, each its own
        self.reports: dict[int, NodeReport] = {}
        self.round, self.messages, self.bytes_sent = -1, 0, 0
        self.refused: Counter[str] = Counter()  # nobody lies here: the claim rule refuses nothing

    def judged(self, done: Outcome) -> Outcome:  # the paper model's runs are judged on result.json
        return done

    def step(self) -> RoundStats:
        self.round += 1
        readings = self.world.sense_all()
        for gone in set(self.nodes) - set(readings):
            del self.nodes[gone]
            self.inbox.pop(gone, None)
            self.reports.pop(gone, None)
            self.inbox_of.pop(gone, None)
        for new in set(readings) - set(self.nodes):
            self.nodes[new] = BellmanFordNode(new, self.mission, self.rule)
        changed = 0
        sent = {}
        for i in sorted(self.nodes):
            held = self.inbox_of.setdefault(i, {}) if self.loss else self.inbox
            report, msg = self.nodes[i].step(self.round, readings[i], held)
            prev = self.reports.get(i)
            changed += prev is None or prev.settled_state() != report.settled_state()
            self.reports[i] = report
            payload = encode(msg)
            sent[i] = decode(payload, near_round=self.round, near_seq=msg.seq)
            self.messages += len(readings[i].neighbors)
            self.bytes_sent += len(payload) * len(readings[i].neighbors)
        for i, msg in sent.items():
            self.inbox[i] = msg
            if self.loss:
                for nb in readings[i].neighbors:
                    if not self.loss.lost():
                        self.inbox_of.setdefault(nb.id, {})[i] = msg
        if self.loss:  # a robot that a receiver it delivers to holds another message of is not settled
            senses = {r: {nb.id for nb in readings[r].neighbors} for r in self.nodes}

            def held_by(r: int, i: int) -> tuple[object, ...] | None:
                m = self.inbox_of.get(r, {}).get(i)
                return None if m is None else m[1:]  # what it says, whatever its round

            changed += sum(
                any(
                    i in senses.get(nb.id, ()) and held_by(nb.id, i) != msg[1:]
                    for nb in readings[i].neighbors
                )
                for i, msg in sent.items()
            )
        return RoundStats(self.round, changed, sum(r.cost is not None for r in self.reports.values()))

    def fire(self, event: Event) -> None:
        if isinstance(event, SetLoss):
            if event.probability and not self.loss:
                self.inbox_of = {i: dict(self.inbox) for i in self.nodes}
            self.loss.probability = event.probability
        else:
            event.apply(self.world)

    def run_until_settled(
        self, *, max_rounds: int, quiet_rounds: int = 3, on_round: None = None
    ) -> tuple[bool, int, list[RoundStats]]:
        trace, last_change, start = [], self.round, self.round
        while self.round - start < max_rounds:
            stats = self.step()
            trace.append(stats)
            if stats.changed:
                last_change = stats.round
            elif stats.round - last_change >= quiet_rounds:
                return True, last_change, trace
        return False, last_change, trace

    def advance_to(self, last: int) -> list[RoundStats]:
        return [self.step() for _ in range(last - self.round)]

    def path_now(self) -> tuple[list[int], float | None]:
        scn = self.world.scenario
        path = follow_path({i: r.next_hop for i, r in self.reports.items()}, scn.start, scn.goal)
        return path, (self.reports[scn.start].cost if path else None)


def _scenario(rng: random.Random, seed: int) -> Scenario:
    data = random_scenario(
        seed,
        rng.randint(3, 30),
        alpha=rng.choice([0.0, 0.5, 1.0]),
        torque=rng.choice([0.0, 0.0, 1.0]),
        metric=rng.choice(["euclidean", "euclidean", "hops"]),
        door_closed=rng.random() < 0.5,
    )
    data["comm_range"] = rng.uniform(0.7, 1.3)
    return parse_scenario(data)


def _event(rng: random.Random, world: World) -> Event:
    kind = rng.choice(["door", "remove", "add", "loss", "loss"])
    if kind == "door":
        return CloseDoor("d") if rng.random() < 0.5 else OpenDoor("d")
    live = world.robot_ids()
    if kind == "remove" and len(live) > 3:
        return RemoveRobots(tuple(rng.sample(live, rng.randint(1, max(1, len(live) // 4)))))
    if kind == "add":
        return AddRobots(
            tuple(
                (rng.uniform(0.1, 5.9), rng.uniform(0.1, 3.9), rng.uniform(-3, 3))
                for _ in range(rng.randint(1, 4))
            )
        )
    return SetLoss(rng.choice([0.0, 0.1, 0.3, 0.6]))


def _corrupt(rng: random.Random, fast: MemorySwarm, spec: SpecSwarm) -> None:
    """The same arbitrary seqs, feasibility distances and latest messages in both (hops beyond what
    the wire carries, so that its saturation shows)."""
    for i, node in spec.nodes.items():
        if rng.random() < 0.4:
            node.seq = rng.randrange(-5, 40)
            node.fd = (
                None
                if rng.random() < 0.3
                else Feasibility(rng.randrange(-5, 40), rng.uniform(0, 6), rng.randrange(30))
            )
            nodes_of(fast)[i].seq, nodes_of(fast)[i].fd = node.seq, node.fd
    for i, msg in list(spec.inbox.items()):
        if rng.random() < 0.4:
            cost = None if msg.cost is None or rng.random() < 0.3 else rng.uniform(0, 12)
            hops = rng.choice([rng.randrange(40), rng.randrange(4090, 6000)])
            bad = StateMessage(
                msg.round, msg.cls, cost, msg.theta_d, hops, rng.randrange(-5, 40), rng.random() < 0.3
            )
            spec.inbox[i] = inbox_of(fast)[i] = bad


def _same(fast: MemorySwarm, spec: SpecSwarm, what: str) -> None:
    assert fast.round == spec.round, what
    assert fast.reports == spec.reports, what
    assert (fast.messages, fast.bytes_sent) == (spec.messages, spec.bytes_sent), what
    if not spec.loss:
        assert inbox_of(fast) == spec.inbox, what


def _cases(n: int, fast: int) -> list[Any]:
    """Seeds 0..n-1, all but the first `fast` of them in the slow part of the suite."""
    return [pytest.param(s, marks=[pytest.mark.slow] if s >= fast else []) for s in range(n)]


@pytest.mark.parametrize("seed", _cases(200, 15))
def test_the_batch_runner_says_what_one_node_per_robot_says(seed: int) -> None:
    rng = random.Random(seed)
    scn = _scenario(rng, seed)
    rule = Rule.PLAIN if rng.random() < 0.15 else Rule.FEASIBLE
    fast = MemorySwarm(World(scn), scn.mission, rule, seed=seed)
    spec = SpecSwarm(World(scn), scn.mission, rule, seed=seed)
    if rng.random() < 0.3:  # lossy from the first round
        for swarm in (fast, spec):
            swarm.fire(SetLoss(0.2))
    for act in range(rng.randint(2, 6)):
        what = f"case {seed}, act {act}, round {spec.round}"
        for _ in range(rng.randint(3, 30)):
            assert fast.step() == spec.step(), what
            _same(fast, spec, what)
        choice = rng.random()
        if choice < 0.15 and not spec.loss:
            _corrupt(rng, fast, spec)
        elif choice < 0.3:  # an event due at a distant round: the runner counts idle rounds
            last = spec.round + rng.randint(1, 60)
            trace = fast.advance_to(last)
            assert trace == [spec.step() for _ in range(last - spec.round)], what
            _same(fast, spec, what)
        elif choice < 0.4:  # the loss model set directly, as a sweep does
            p = rng.choice([0.0, 0.25])
            fast.loss = spec.loss.probability = p
        else:
            event = _event(rng, spec.world)
            for swarm in (fast, spec):
                swarm.fire(event)
        assert fast.path_now() == spec.path_now(), what


@pytest.mark.parametrize("seed", _cases(60, 5))
def test_run_memory_with_events_matches_the_specification(seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """run_memory's schedule (settle, each event at its round or once settled) on the runner and on
    the specification."""
    rng = random.Random(1000 + seed)
    scn = _scenario(rng, seed)
    world = World(scn)
    events = []
    for _ in range(rng.randint(1, 4)):
        event = _event(rng, world)
        if rng.random() < 0.4:  # due at a round rather than once settled
            event = type(event)(**{**vars(event), "round": rng.randint(1, 200)})
        events.append(event)
    got = run_memory(World(scn), scn.mission, events=tuple(events))
    monkeypatch.setattr(memory, "MemorySwarm", SpecSwarm)
    want = run_memory(World(scn), scn.mission, events=tuple(events))
    fields = ("reports", "converged", "rounds", "messages", "bytes_sent", "trace", "events")
    assert [getattr(got, k) for k in fields] == [getattr(want, k) for k in fields]


def test_hops_saturate_on_the_wire_as_a_decode_gives_them() -> None:
    rng = random.Random(3)
    scn = _scenario(rng, 3)
    fast = MemorySwarm(World(scn), scn.mission)
    spec = SpecSwarm(World(scn), scn.mission, Rule.FEASIBLE, seed=0)
    for _ in range(3):
        assert fast.step() == spec.step()
    for i, msg in list(spec.inbox.items()):
        if msg.cost is not None:
            far = msg._replace(hops=5000)
            spec.inbox[i] = inbox_of(fast)[i] = far
    fast.step(), spec.step()
    assert max(m.hops for m in spec.inbox.values()) == 4095  # what the neighbours of those now hear
    assert inbox_of(fast) == spec.inbox and fast.reports == spec.reports


# 6 and 78: a receiver's held message decides a route once its link is back (from when loss began;
# from before the second break)
@pytest.mark.parametrize("seed", [0, 1, 6, 78])
def test_with_loss_a_link_that_comes_back_finds_what_its_receiver_held(seed: int) -> None:
    """Links through the door break and return while messages are lost: a receiver meets the
    sender's message it held before (from the last delivery, or from when loss began) again."""
    rng = random.Random(seed)
    scn = parse_scenario(
        random_scenario(seed, rng.randint(20, 30), 1.0, 0.0, "euclidean", door_closed=seed % 2 == 0)
    )
    fast = MemorySwarm(World(scn), scn.mission, seed=seed)
    spec = SpecSwarm(World(scn), scn.mission, Rule.FEASIBLE, seed=seed)
    door = [OpenDoor("d"), CloseDoor("d")] if seed % 2 == 0 else [CloseDoor("d"), OpenDoor("d")]
    for event in [SetLoss(0.4), *door, *door]:
        for _ in range(rng.randint(2, 12)):
            assert fast.step() == spec.step()
            _same(fast, spec, f"case {seed} round {spec.round}")
        for swarm in (fast, spec):
            swarm.fire(event)


class _OneWayWorld:
    """A world whose robots miss some of their neighbours one way (the other still senses them)."""

    def __init__(self, world: World, seed: int) -> None:
        self.world, self.scenario, self.version = world, world.scenario, world.version
        rng = random.Random(seed)
        self.readings = {
            i: replace(r, neighbors=tuple(nb for nb in r.neighbors if rng.random() < 0.7))
            for i, r in world.sense_all().items()
        }

    def sense_all(self) -> dict[int, SensorReading]:
        return dict(self.readings)

    def heal(self) -> None:
        """Every robot senses all its neighbours again."""
        self.readings, self.version = self.world.sense_all(), self.version + 1

    def robot_ids(self) -> list[int]:
        return sorted(self.readings)


@pytest.mark.parametrize("seed", range(6))
def test_neighbourhoods_that_are_not_symmetric_with_and_without_loss(seed: int) -> None:
    scn = _scenario(random.Random(seed), seed)
    worlds = _OneWayWorld(World(scn), seed), _OneWayWorld(World(scn), seed)
    # the runners ask a world only for its readings, version, scenario and robot ids
    fast = MemorySwarm(cast(World, worlds[0]), scn.mission, seed=seed)
    spec = SpecSwarm(cast(World, worlds[1]), scn.mission, seed=seed)
    for p, heal in ((0.0, False), (0.3, False), (0.3, True), (0.0, False)):
        fast.loss = spec.loss.probability = p
        if heal:  # what a receiver kept from a sender it did not sense now counts
            for world in worlds:
                world.heal()
        for _ in range(10):
            assert fast.step() == spec.step()
            _same(fast, spec, f"case {seed} round {spec.round}")
