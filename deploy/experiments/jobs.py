"""One plan of a sweep: a picklable recipe (scenario, alpha, tau, placement seed, range) planned on a
transport and measured, run in this process or on a spawn-started pool, outputs sorted by their key.

Every plan goes through plan_once(scenario, transport), so a sweep runs on any transport that can plan
one scenario.
"""

from __future__ import annotations

import math
import multiprocessing
import signal
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

from agent.core.types import SafetyClass
from deploy.launch.memory.lockstep import run_memory
from sim_world.random_networks import mean_degree, random_network, range_for_degree
from sim_world.scenario import Scenario
from sim_world.world import World

TRANSPORTS = ("memory", "zenoh")

Key = tuple[Any, ...]  # sort key of a row
Row = dict[str, Any]  # CSV columns of one plan
Drawn = dict[str, Any]  # the robots and the path, for the paths figure
Done = tuple[Key, Row, Drawn | None]


class TransportUnavailable(RuntimeError):
    """The transport was asked for but this installation cannot plan with it."""


def _plan_zenoh(scenario: Scenario) -> tuple[dict[str, Any], World]:
    """The same plan as real processes over Zenoh on loopback: router, world, monitor, one process per
    robot (or packed), ended when the monitor has judged the swarm settled."""
    import asyncio
    import json
    import tempfile
    from pathlib import Path

    from deploy.launch.swarm import SwarmOptions, run_swarm

    world = World(scenario)
    with tempfile.TemporaryDirectory(prefix="swarmpath-sweep-") as tmp:
        path = Path(tmp) / "scenario.json"
        path.write_text(json.dumps(scenario.to_json()))
        per_process = max(1, len(scenario.robots) // 4)  # about one agent process per core, and a few
        run = asyncio.run(
            run_swarm(str(path), world.robot_ids(), Path(tmp) / "run", SwarmOptions(per_process))
        )
    if run.result is None:
        raise RuntimeError(f"the Zenoh run of {scenario.name} produced no result (exit {run.exit_status})")
    return run.result, world


def check_transport(transport: str) -> None:
    """Raise TransportUnavailable now rather than in the middle of a sweep."""
    if transport not in TRANSPORTS:
        raise TransportUnavailable(f"unknown transport {transport!r} (choose from {', '.join(TRANSPORTS)})")


def plan_once(scenario: Scenario, transport: str = "memory") -> tuple[dict[str, Any], World]:
    """Plan on a static scenario (events are not applied) and assemble its result.json dict."""
    check_transport(transport)
    scenario = replace(scenario, events=())
    if transport == "zenoh":
        return _plan_zenoh(scenario)
    world = World(scenario)
    return run_memory(world, scenario.mission).result(world), world


def measure(result: dict[str, Any], world: World, continuous_length: float | None) -> Row:
    """The numbers a sweep records for one plan (the CSV columns shared by both sweeps)."""
    path = result["path"]
    robots = {r["id"]: r for r in result["robots"]}
    planned = result["path_length"]
    if not path:
        psi_c = 0.0
    elif continuous_length is None:
        psi_c = math.nan  # the disk cannot get there, yet the robots found a path (it cuts a corner)
    else:
        psi_c = continuous_length / planned if planned > 0 else 1.0
    return {
        "psi": result["psi"],
        "path_gamma": result["path_gamma"],
        "path_gamma_min": min((robots[i]["gamma"] for i in path), default=0.0),  # the tightest spot
        "path_cost": result["path_cost"],
        "path_length": planned,
        "shortest_length": result["shortest_length"],
        "continuous_length": continuous_length,
        "psi_continuous": psi_c,
        "path_robots": len(path),
        "sm_robots": sum(1 for i in path if robots[i]["class"] == SafetyClass.SM.value),
        "min_clearance": (result.get("carry") or {}).get("min_clearance"),  # the box's, on ground truth
        "connected": int(bool(path)),
        "robots": len(robots),
        "mean_degree": mean_degree(world),
        "rounds": result["rounds"],
        "converged": int(result["converged"]),
    }


@dataclass(frozen=True)
class Job:
    key: Key
    scenario: Scenario
    alpha: float
    transport: str
    continuous_length: float | None
    fields: tuple[tuple[str, Any], ...]  # columns known before planning (scenario, seed, ...)
    count: int | None = None  # random network of this many robots (None: the scenario's own robots)
    seed: int = 0  # its placement seed
    target_degree: float | None = None  # with count: pick the comm range for this mean degree
    keep_path: bool = False  # return the path's coordinates for the paths figure
    tau: float | None = None  # torque constant (None: the scenario's)
    model: str | None = None  # a registered cost model (None: the scenario's)


def run_job(job: Job) -> Done:
    """Build the job's scenario, plan and measure: a pure function of the recipe."""
    scn = job.scenario
    if job.count is not None:
        scn = random_network(scn, job.count, job.seed)
        if job.target_degree is not None:
            scn = replace(scn, comm_range=range_for_degree(scn, job.target_degree))
    tau = scn.cost.torque if job.tau is None else job.tau
    scn = replace(scn, cost=replace(scn.cost, alpha=job.alpha, torque=tau))
    if job.model is not None:
        scn = scn.with_model(job.model)
    result, world = plan_once(scn, job.transport)
    row = dict(job.fields)
    row["alpha"] = job.alpha
    row["tau"] = tau
    row["comm_range"] = scn.comm_range
    row.update(measure(result, world, job.continuous_length))
    drawn = None
    if job.keep_path:
        drawn = {
            "robots": [[r["x"], r["y"], r["class"]] for r in result["robots"]],
            "path": result["path"],
        }
    return job.key, row, drawn


def _worker_init() -> None:
    """Ctrl-C is the parent's to handle: it terminates the pool, the workers do not each print a trace."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def run_jobs(jobs: Sequence[Job], *, n_jobs: int, progress: Callable[[], None] | None = None) -> list[Done]:
    """Run every job (in this process for n_jobs=1, else on a spawn pool); outputs sorted by key."""
    out = []
    if n_jobs <= 1 or len(jobs) <= 1:
        for job in jobs:
            out.append(run_job(job))
            if progress:
                progress()
    else:
        ctx = multiprocessing.get_context("spawn")  # no fork: safe with threads (rich, zenoh) in the parent
        with ctx.Pool(processes=min(n_jobs, len(jobs)), initializer=_worker_init) as pool:
            for item in pool.imap_unordered(run_job, jobs, chunksize=1):
                out.append(item)
                if progress:
                    progress()
    out.sort(key=lambda item: item[0])
    return out


def run_with_progress(jobs: Sequence[Job], n_jobs: int, label: str, quiet: bool) -> list[Done]:
    """run_jobs with a progress bar on stderr unless quiet."""
    if quiet:
        return run_jobs(jobs, n_jobs=n_jobs)
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("plans"),
        TimeElapsedColumn(),
        console=Console(stderr=True),
    ) as bar:
        task = bar.add_task(label, total=len(jobs))
        return run_jobs(jobs, n_jobs=n_jobs, progress=lambda: bar.advance(task))
