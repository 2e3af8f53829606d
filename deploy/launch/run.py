"""`swarmpath run` and `swarmpath demo`: plan on one scenario, write the result and the picture, verify."""

from __future__ import annotations

import argparse
import sys

from deploy.launch.memory import run_memory
from sim_world.events import event_from_record
from sim_world.outputs import finish, summary, verify
from sim_world.scenario import Scenario, load_scenario
from sim_world.world import World


def run_command(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    world = World(scenario)
    if args.transport == "zenoh":
        return _run_zenoh(args, args.scenario, scenario, world)
    outcome = run_memory(world, scenario.mission, events=scenario.events, max_rounds=args.max_rounds)
    result = outcome.result(world)
    res_path, png = finish(result, world, args.out)
    print(summary(result))
    print(f"wrote {res_path} and {png}")
    ok = result["converged"]
    if args.verify:
        ok = verify(result, world) and ok
    return 0 if ok else 1


def _run_zenoh(args: argparse.Namespace, scenario_arg: str, scenario: Scenario, world: World) -> int:
    import asyncio

    from deploy.launch.progress import Progress
    from deploy.launch.supervisor import LaunchError
    from deploy.launch.swarm import SwarmOptions, run_swarm

    opts = SwarmOptions(
        agents_per_process=args.agents_per_process,
        force=args.force,
        ready_timeout=args.ready_timeout,
        period=args.period,
        timeout=args.timeout,
        repeat=args.repeat,
        max_wait=args.max_wait,
        swarm=args.swarm,
        session_per_agent=args.session_per_agent,
        **({} if args.nice is None else {"nice": args.nice}),
    )
    progress = Progress(len(scenario.robots))
    try:
        run = asyncio.run(
            run_swarm(
                str(scenario_arg), list(range(len(scenario.robots))), args.out, opts, on_progress=progress
            )
        )
    except LaunchError as exc:
        print(f"swarmpath: {exc}", file=sys.stderr)
        return exc.exit_status
    finally:
        progress.close()
    result = run.result
    if result is None:
        print(f"swarmpath: the monitor wrote no result (logs in {args.out / 'logs'})", file=sys.stderr)
        return 1
    print(summary(result))
    print(
        f"zenoh: {run.processes} agent processes ready {run.startup_s:.1f} s after launch; "
        f"converged {result['wall_s']:.2f} s after the start; "
        f"{run.monitor.get('bad', 0)} bad messages counted"
    )
    for ev in result.get("events", []):
        print(
            f"event {event_from_record(ev).describe()}: fired at round {ev['fired_round']}, settled at round "
            f"{ev['reconverged_round']}, path cost {ev['path_cost']}"
        )
    print(f"wrote {args.out / 'result.json'} and {args.out / 'network.png'}")
    ok = result["converged"]
    if args.verify:
        for ev in scenario.events if result.get("events") else ():  # the world after the events
            ev.apply(world)
        ok = verify(result, world) and ok
    return 0 if ok else 1


def demo_command(args: argparse.Namespace) -> int:
    """The embedded demo: deploy/launch/demo.py's scenario, one Zenoh agent process per robot, verified."""
    import json

    from deploy.launch.demo import demo_scenario
    from deploy.launch.layout import READY_TIMEOUT
    from sim_world.scenario import parse_scenario

    data = demo_scenario()
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "scenario.json"
    path.write_text(json.dumps(data, indent=1))
    scenario = parse_scenario(data)
    demo_args = argparse.Namespace(
        out=args.out,
        transport="zenoh",
        verify=True,
        agents_per_process=1,
        force=False,
        ready_timeout=READY_TIMEOUT,
        period=0.0,
        timeout=None,
        repeat=0.5,
        max_wait=120.0,
        swarm="demo",
        session_per_agent=False,
        nice=None,
    )
    import time

    t0 = time.perf_counter()
    status = _run_zenoh(demo_args, str(path), scenario, World(scenario))
    result = (
        json.loads((args.out / "result.json").read_text()) if (args.out / "result.json").exists() else None
    )
    if result is not None:
        print(
            f"demo: {len(scenario.robots)} robots, one process each: rounds {result['rounds']}, "
            f"psi {result['psi']:.3f}, gamma {result['path_gamma']:.2f}, "
            f"convergence {result['wall_s']:.2f} s, total {time.perf_counter() - t0:.1f} s wall; "
            f"picture: {args.out / 'network.png'}"
        )
    return status
