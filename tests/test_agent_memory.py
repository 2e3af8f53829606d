"""The asyncio agent (synchronizer + node + handlers) over the in-memory bus: fast, no sockets."""

from __future__ import annotations

import asyncio

import msgpack
import pytest
from processes import until

from agent.core.paper.wire import encode
from agent.core.synchronizer import SyncConfig
from agent.core.types import CostParams, Mission, ObjectSpec, SafetyClass, SensorReading, StateMessage
from agent.run.agent import Agent, AgentConfig
from agent.run.memnet import MemoryBus
from deploy.launch.memory.asyncmem import run_async_memory
from sim_world.local_sensors import WorldSensors
from sim_world.reference.paper import compare, plan
from sim_world.result import build_result
from sim_world.scenario import load_scenario
from sim_world.world import World


def _check(world: World, out, slack: int = 3) -> list[str]:
    scn = world.scenario
    result = build_result(
        world,
        out.reports,
        converged=out.converged,
        rounds=out.rounds,
        messages=0,
        bytes_sent=0,
        wall_s=out.wall_s,
        transport="memory",
    )
    ref = plan(world, scn.obj, scn.cost, scn.goal)
    assert out.converged
    assert out.rounds <= ref.hop_depth + slack
    return compare(result, ref)


# Correctness tests must not depend on how busy the machine is: no silence timeout can fire in them.
PATIENT = AgentConfig(sync=SyncConfig(timeout=60.0))


async def test_agents_over_the_memory_bus_match_the_reference():
    world = World(load_scenario("fig8_doors"))
    out = await run_async_memory(world, world.scenario.mission, config=PATIENT)
    assert _check(world, out) == []
    assert out.rounds == 9  # the lock-step model's rounds: the synchronizer adds none


async def test_delays_and_losses_still_match_the_reference():
    world = World(load_scenario("fig11b_rotation_collision"))
    bus = MemoryBus(delay=0.002, loss=0.1, seed=4)
    cfg = AgentConfig(sync=SyncConfig(repeat=0.02, timeout=60.0))
    out = await run_async_memory(world, world.scenario.mission, bus=bus, config=cfg)
    # With losses and delays the rounds spread with the timing: 14-18 in 16 runs here (hop depth 15,
    # no jumps), 19 once in a loaded suite; why they spread below the depth too is not examined
    assert _check(world, out, slack=5) == []
    assert sum(a.counters["repeats"] for a in out.agents.values()) > 0


async def every_robot_reported(bus: MemoryBus, world: World) -> None:
    """Until every robot has reported once (all handlers bound), long before the swarm settles: a fixed
    wait was sometimes after the last report, the whole swarm settling in a few ms."""
    await until(lambda: len(bus.reports) >= len(world.robot_ids()), timeout=30.0)


async def test_garbage_is_counted_and_ignored():
    world = World(load_scenario("fig11a_rotation_penalty"))
    bus = MemoryBus()
    victim = 3
    garbage = [b"", b"\xff" * 30, msgpack.packb([1, 2, 3]), b"\xc1", msgpack.packb({"cost": float("nan")})]
    nan_cost = bytearray(encode(StateMessage(round=1, cls=SafetyClass.S, cost=1.0)))
    nan_cost[-10:-1] = b"\xcb\x7f\xf8\x00\x00\x00\x00\x00\x00"  # the float64 cost, now NaN
    garbage.append(bytes(nan_cost))

    async def inject() -> None:
        await every_robot_reported(bus, world)
        for payload in garbage:
            bus.inject(victim, payload)

    task = asyncio.create_task(inject())
    out = await run_async_memory(world, world.scenario.mission, bus=bus, config=PATIENT)
    await task
    assert _check(world, out) == []
    nbrs = [i for i, a in out.agents.items() if victim in (a.report.neighbors if a.report else ())]
    assert nbrs
    for i in nbrs:
        stats = out.observed[i].stats  # as its reports told an observer
        assert stats.bad >= len(garbage) - 1, stats  # every garbage payload counted by each neighbour
        assert sum(stats.bad_reasons.values()) == stats.bad


async def test_a_closed_agent_does_not_stall_its_neighbours():
    world = World(load_scenario("fig8_doors"))
    bus = MemoryBus()
    cfg = AgentConfig(sync=SyncConfig(timeout=30.0))  # liveliness, not the timeout, must do it
    victim = 40

    async def kill() -> None:
        await every_robot_reported(bus, world)
        bus._open[victim].close()  # like a crash: its liveliness token goes

    task = asyncio.create_task(kill())
    out = await asyncio.wait_for(
        run_async_memory(world, world.scenario.mission, bus=bus, config=cfg, max_wait=10.0), 15.0
    )
    await task
    assert out.converged
    dropped = sum(a.sync.counters["dropped_liveliness"] for a in out.agents.values())
    assert dropped >= 1


@pytest.mark.slow
async def test_control_hook_drops_messages_and_stops_an_agent():
    world = World(load_scenario("fig11a_rotation_penalty"))
    bus = MemoryBus()
    cfg = AgentConfig(sync=SyncConfig(timeout=0.2, repeat=0.02))

    async def control() -> None:
        await every_robot_reported(bus, world)
        bus.control(2, msgpack.packb({"loss": 1.0}))
        bus.control(4, b"\xc1 not msgpack")
        bus.control(5, msgpack.packb({"stop": True}))

    task = asyncio.create_task(control())
    out = await run_async_memory(world, world.scenario.mission, bus=bus, config=cfg, max_wait=5.0)
    await task
    assert out.agents[2].counters["lost"] > 0  # everything it sent was dropped
    assert out.agents[4].bad["control"] == 1
    assert out.agents[5].sync.round < max(a.sync.round for a in out.agents.values())


def test_an_agent_unwraps_sequence_numbers_near_its_own():
    # 8 bits of seq on the wire: after 128 requests the goal's seq must still read as newer
    world = World(load_scenario("fig11a_rotation_penalty"))
    mission = world.scenario.mission
    agent = Agent(1, mission, MemoryBus().transport(1), WorldSensors(world, 1))
    agent.node.seq = 299
    agent._on_states([(2, encode(StateMessage(0, SafetyClass.S, 1.0, seq=300)))])
    assert agent.sync._peers[2].ahead[0].seq == 300  # round 0 is ahead of a robot yet to start


async def test_a_robot_without_neighbours_is_announced_too():
    """The transport declares a robot alive once its neighbours are watched: a robot that senses
    none must be watched (and announced) all the same, or observers wait for it forever."""
    bus = MemoryBus()
    transport = bus.transport(7)
    told: list[frozenset[int]] = []
    transport.set_neighbors = lambda ids: told.append(frozenset(ids))  # type: ignore[method-assign]

    class Alone:
        version = 1

        async def wait_ready(self) -> None: ...

        def reading(self, round_no: int) -> SensorReading:
            return SensorReading((), 5.0, 0.0)

        def bind(self, on_change) -> None: ...  # type: ignore[no-untyped-def]

        def close(self) -> None: ...

    agent = Agent(7, Mission(ObjectSpec(0.8, 0.3), CostParams(), goal=7), transport, Alone())
    task = asyncio.create_task(agent.run())
    await asyncio.wait_for(agent.ready.wait(), 5.0)
    agent.stop()
    await asyncio.wait_for(task, 5.0)
    assert told and told[0] == frozenset()
