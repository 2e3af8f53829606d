"""`bench core`: per-robot, per-round CPU of the agent core (node.step, the alpha-synchronizer) and of
one report on both ends (the agent's encoding, the monitor's decoding)."""

from __future__ import annotations

import math
import random
import time
from collections.abc import Callable

from agent.core.paper.node import BellmanFordNode
from agent.core.synchronizer import AlphaSynchronizer, SyncConfig
from agent.core.types import (
    CostParams,
    Mission,
    NeighborObs,
    NodeReport,
    ObjectSpec,
    SafetyClass,
    SensorReading,
    StateMessage,
)


def _core_case(k: int, seed: int = 3) -> tuple[Mission, SensorReading, dict[int, StateMessage]]:
    """A robot with k neighbours, a mix of S and SM around it, all routed under one seq."""
    rng = random.Random(seed)
    mission = Mission(ObjectSpec(0.6, 0.25), CostParams(alpha=2.0, torque=0.5), goal=0)
    nbs = tuple(
        NeighborObs(
            10 + j, rng.uniform(0.1, 0.5), rng.uniform(-math.pi, math.pi), rng.uniform(-math.pi, math.pi)
        )
        for j in range(k)
    )
    reading = SensorReading(nbs, 0.2, 0.3)  # SM itself: the costliest edge rule
    inbox = {}
    for j, nb in enumerate(nbs):
        sm = j % 3 == 0
        cls = SafetyClass.SM if sm else SafetyClass.S
        theta = rng.uniform(0, math.pi) if sm else None
        inbox[nb.id] = StateMessage(5, cls, rng.uniform(2.0, 4.0), theta, hops=rng.randrange(5, 9), seq=3)
    return mission, reading, inbox


def _per_call_us(fn: Callable[[], object], calls: int, repeat: int = 5) -> float:
    """[us] the best of `repeat` timings of `calls` calls: the least disturbed by the shared machine."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, time.perf_counter() - t0)
    return 1e6 * best / calls


def bench_core(k: int) -> None:
    """Per-robot, per-round CPU of the agent core: node.step and the alpha-synchronizer."""
    mission, reading, inbox = _core_case(k)
    node = BellmanFordNode(1, mission)
    rnd = iter(range(10**9))
    node.step(next(rnd), reading, inbox)
    steady = _per_call_us(lambda: node.step(next(rnd), reading, inbox), 20_000)
    other = {j: m._replace(cost=(m.cost or 0.0) + 0.01) for j, m in inbox.items()}
    both = [inbox, other]
    changed = _per_call_us(lambda: node.step(r := next(rnd), reading, both[r % 2]), 20_000)
    fresh = _per_call_us(  # a new reading object every round: what a changed world costs
        lambda: node.step(next(rnd), SensorReading(reading.neighbors, 0.2, 0.3), inbox), 20_000
    )

    ids = [nb.id for nb in reading.neighbors]
    msgs = [inbox[j] for j in ids]
    sync: AlphaSynchronizer[StateMessage] = AlphaSynchronizer(SyncConfig(timeout=2.0, repeat=0.5))
    clock = [0.0]
    sync.sensed(ids, 0.0)
    sync.start(0.0)
    for j in ids:
        sync.on_liveliness(j, True, 0.0)
    frozen = frozenset(ids)

    def one_round() -> None:
        now = clock[0] = clock[0] + 1e-3
        sync.ready(now)
        sync.advance(now, frozen)
        sync.sent(now)
        sync.repeat_due(now)  # the agent's loop waits once per round
        sync.deadline(now)
        sync.blocking(now)

    rounds = 5_000
    # Every other neighbour runs a round ahead, as on a busy host: its next message is already in.
    by_round = [
        [(j, m._replace(round=r + n % 2)) for n, (j, m) in enumerate(zip(ids, msgs))]
        for r in range(6 * rounds + 2)
    ]
    for j, m in by_round[0][1::2]:
        sync.on_message(j, m._replace(round=0), 0.0)

    def messages() -> None:
        now = clock[0]
        for j, m in by_round[sync.round]:
            sync.on_message(j, m, now)
            _ = sync.unblocked  # the agent asks after every message

    # Time a round's calls and its messages apart, round after round, as the agent meets them.
    t_round = t_msg = float("inf")
    for _ in range(5):
        a = b = 0.0
        for _ in range(rounds):
            t0 = time.perf_counter()
            one_round()
            t1 = time.perf_counter()
            messages()
            b += time.perf_counter() - t1
            a += t1 - t0
        t_round, t_msg = min(t_round, a), min(t_msg, b)
    print(f"agent core, one robot with {k} neighbours (best of 5, microseconds)")
    print(f"  node.step, nothing changed              {steady:8.2f} us")
    print(f"  node.step, neighbours' costs changed    {changed:8.2f} us")
    print(f"  node.step, new reading object           {fresh:8.2f} us")
    print(f"  synchronizer, per message (+unblocked)  {1e6 * t_msg / rounds / k:8.2f} us")
    print(f"  synchronizer, per round without them    {1e6 * t_round / rounds:8.2f} us")
    bench_reports(k)


class _NoSensors:
    """agent.interfaces.Sensors for an agent of which only the counters are used."""

    version: int | None = None

    async def wait_ready(self) -> None:
        return None

    def reading(self, round_no: int) -> SensorReading | None:
        return None

    def bind(self, on_change: Callable[[], None]) -> None:
        pass

    def close(self) -> None:
        pass


def bench_reports(k: int) -> None:
    """Per-report CPU on both ends: the agent's statistics and encoding, the monitor's decoding
    (SwarmView.on_report's share), full and short form. Each case in turn, many times over, best of
    each: the machine is shared, and interleaving keeps the ratios fair."""
    from agent.protocol.reports import decode_report, encode_report
    from agent.run.agent import Agent
    from agent.run.memnet import MemoryBus

    mission, reading, _ = _core_case(k)
    agent = Agent(1, mission, MemoryBus().transport(1), _NoSensors())
    agent.counters.update(sent=41, repeats=2, rounds=40)
    agent.received, agent.bytes_received = 40 * k, 40 * k * 21
    agent.sync.counters.update(duplicate=3, accepted=40 * k)
    agent._durations_sorted = [0.1] * 64
    nbrs = tuple(nb.id for nb in reading.neighbors)
    node = NodeReport(1, 40, SafetyClass.SM, 0.73, 1.25, 12.5, 11, 9, nbrs)

    full = encode_report(node, changed=30, sense_version=2, stats=agent.statistics())
    short = encode_report(node, changed=30, sense_version=2, stats=agent.statistics(), base=40)
    known = decode_report(full, 1)
    cases: dict[str, Callable[[], object]] = {
        "v2 full:    stats + encode": lambda: encode_report(
            node, changed=30, sense_version=2, stats=agent.statistics()
        ),
        "v2 short:   stats + encode": lambda: encode_report(
            node, changed=30, sense_version=2, stats=agent.statistics(), base=40
        ),
        "v2 full:    decode": lambda: decode_report(full, 1),
        "v2 short:   decode": lambda: decode_report(short, 1, known),
    }
    best = dict.fromkeys(cases, float("inf"))
    for _ in range(100):
        for name, fn in cases.items():
            t0 = time.perf_counter()
            for _ in range(200):
                fn()
            best[name] = min(best[name], time.perf_counter() - t0)
    print(f"reports, a robot with {k} neighbours (best of 100 x 200, microseconds; bytes)")
    sizes = {"v2 full": len(full), "v2 short": len(short)}
    for name, t in best.items():
        side = "agent  " if "encode" in name else "monitor"
        size = sizes[name.split(":")[0]]
        print(f"  {side} {name:34} {1e6 * t / 200:8.2f} us  {size:4} B")
