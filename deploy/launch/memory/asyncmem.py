"""The asyncio agents of a whole swarm in one event loop over the in-memory bus (tests, profiling).

Unlike deploy/launch/memory/paper.py (lock-step rounds, the reference model), every robot here is the real Agent
with its alpha-synchronizer, exactly as in an agent process, only the transport is in memory. `liars`
puts the adversary's agent (agent/run/liar.py) in the place of some robots from the start.
"""

from __future__ import annotations

import asyncio
import functools
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from agent.core.types import Mission, NodeReport
from agent.protocol.reports import Report, decode_report
from agent.run.agent import Agent, AgentConfig
from agent.run.memnet import MemoryBus
from sim_world.convergence import settled
from sim_world.events import Rogue
from sim_world.local_sensors import WorldSensors
from sim_world.world import World


@dataclass
class AsyncOutcome:
    reports: dict[int, NodeReport]
    converged: bool
    rounds: int
    wall_s: float
    agents: dict[int, Agent]
    bus: MemoryBus
    observed: dict[int, Report]  # every robot's latest report as an observer decoded it


async def run_async_memory(
    world: World,
    mission: Mission,
    *,
    config: AgentConfig | None = None,
    bus: MemoryBus | None = None,
    max_wait: float = 60.0,
    stop_when_settled: bool = True,
    signers: Mapping[int, Any] | None = None,
    liars: Mapping[int, float | Rogue] | None = None,
    until: Callable[[Mapping[int, Any]], bool] | None = None,
) -> AsyncOutcome:
    """The swarm until it settles (or max_wait [s]); `liars`: robot id -> the cost its liar claims, or
    the rogue event that says its lie (signed mode only); `until(agents)`: what ends the run instead
    of settling (a swarm with a liar in it need not settle), looked at as reports come."""
    from agent.run.liar import Liar

    bus = bus or MemoryBus()
    ids = world.robot_ids()
    config = config or AgentConfig()
    lies = {i: e if isinstance(e, Rogue) else Rogue(i, e) for i, e in (liars or {}).items()}

    def liar(e: Rogue) -> Any:
        return functools.partial(
            Liar, claim_cost=e.claim_cost, claim_class=e.claim_class, claim_theta=e.claim_theta
        )

    agents = {
        i: (liar(lies[i]) if i in lies else Agent)(
            i,
            mission,
            bus.transport(i),
            WorldSensors(world, i),
            config,
            signer=None if signers is None else signers[i],
        )
        for i in ids
    }
    settle = asyncio.Event()
    reps: dict[int, Report] = {}
    check = [0.0]

    def on_report(rid: int, payload: bytes) -> None:
        rep = decode_report(payload, rid, reps.get(rid))
        if rep is None:  # a short report can always be resolved here: the bus loses nothing
            raise RuntimeError(f"robot {rid}: a short report before its full report")
        reps[rid] = rep
        now = time.perf_counter()
        if now - check[0] > 0.01 or len(reps) >= len(ids) - 1:  # an O(N) check, at most every 10 ms
            check[0] = now
            if until(agents) if until is not None else settled(reps, bus.alive())[0]:
                settle.set()

    bus.on_report = on_report
    t0 = time.perf_counter()
    converged = False
    async with asyncio.TaskGroup() as tg:
        tasks = [tg.create_task(a.run()) for a in agents.values()]
        for a in agents.values():
            a.start()
        try:
            async with asyncio.timeout(max_wait):
                await settle.wait()
                converged = True
        except TimeoutError:
            pass
        if stop_when_settled:
            for a in agents.values():
                a.stop()
        del tasks
    wall = time.perf_counter() - t0
    done, last = settled(reps, bus.alive())
    converged = converged if until is None else done
    for a in agents.values():
        a.transport.close()
    reports = {i: a.report for i, a in agents.items() if a.report is not None}
    return AsyncOutcome(reports, converged, last, wall, agents, bus, reps)
