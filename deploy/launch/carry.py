"""`swarmpath run --carry`: plan, then carry the object along the tree and write result.json's `carried`
block beside the rest (deploy/launch/memory/carry.py runs it; docs/transport.md).

Over Zenoh the monitor carries it (deploy/observe/carrier.py) and the launcher prints its line.
"""

from __future__ import annotations

import argparse
from typing import Any

from deploy.launch.memory.carry import carry_memory
from deploy.launch.phases import Phases
from sim_world.checks import ScenarioError
from sim_world.outputs import finish, summary, verify
from sim_world.scenario import Scenario
from sim_world.transport.spec import check_fits, spec_of
from sim_world.world import World


def refusal(args: argparse.Namespace, scenario: Scenario) -> str | None:
    """Why this `run --carry` cannot go ahead (one line), or None."""
    try:
        check_fits(scenario.obj, scenario.bounds, "object")
    except ScenarioError as exc:
        return str(exc)
    return None


def carried_line(block: dict[str, Any]) -> str:
    """The transport's one line of the run's output."""
    if block["status"] == "arrived":
        ratio = block["ratio"]
        return (
            f"carried: arrived at round {block['arrival_round']} after {block['travelled']:.3f} m"
            + (f" ({ratio:.3f} x the planned {block['planned_length']:.3f} m)" if ratio is not None else "")
            + f", min clearance {block['min_clearance']:.4f} m"
        )
    return f"carried: STOPPED: {block['reason']}"


def run_carry(args: argparse.Namespace, scenario: Scenario, world: World, phases: Phases) -> int:
    """Plan and carry in memory; 0 if the object arrived (and --verify agrees), else 1. With --mcap, a
    recording of every round (deploy/ros/mcap.py)."""
    recorder = None
    if getattr(args, "mcap", None) is not None:
        from deploy.ros.mcap import LiveRecorder

        recorder = LiveRecorder(args.mcap, world, args.round_time)
    try:
        outcome, carrying = carry_memory(
            world,
            scenario.mission,
            spec_of(scenario),
            events=scenario.events,
            max_rounds=args.max_rounds,
            watch=None if recorder is None else recorder.watch_carried,
        )
    except BaseException:
        if recorder is not None:
            recorder.recording.abort()
        raise
    if recorder is not None:
        recorder.finish(world, outcome.reports, outcome.rounds, carrying)
    phases.add("ready", outcome.ready_s)
    phases.add("converged", outcome.wall_s - outcome.ready_s)
    result = outcome.result(world)
    result["carried"] = carrying.block()
    if not result["converged"]:
        result["reason"] = "the swarm had not settled when the run ended"
    res_path, png = finish(result, world, args.out, phases.seconds)
    print(summary(result))
    print(carried_line(result["carried"]))
    print(f"wrote {res_path} and {png}")
    ok = result["converged"] and result["carried"]["status"] == "arrived"
    if args.verify:
        with phases.timed("verify"):
            ok = verify(result, world, reference=outcome.reference) and ok
    return 0 if ok else 1
