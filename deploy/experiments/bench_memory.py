"""`bench memory` and `bench reconverge`: the in-memory planner's wall time and peak memory per swarm
size, and the rounds it takes to reconverge after an event, plain rule against feasibility."""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import time
from typing import Any

import numpy as np

from agent.core.models import model_of
from agent.core.routes import Rule
from sim_world.events import event_from_json
from sim_world.generated_worlds import corner_ids, generated_scenario
from sim_world.scenario import load_scenario, parse_scenario
from sim_world.world import World

Case = tuple[str, str, list[dict[str, Any]]]  # label, scenario, events fired together once settled


def one_memory(n: int, model: str = "paper") -> dict[str, Any]:
    """One size in this interpreter, so that the peak memory is its own."""
    from deploy.launch.memory.lockstep import run_memory

    t0 = time.perf_counter()
    data = generated_scenario(n)
    scn = parse_scenario(data)
    data["goal"], data["start"] = corner_ids(scn.robots, data["bounds"][2])
    data["robots"] = [list(p) for p in scn.robots]
    scn = parse_scenario(data).with_model(model)
    world = World(scn)
    world.sense_all()
    setup = time.perf_counter() - t0
    cpu0 = time.process_time()
    t1 = time.perf_counter()
    out = run_memory(world, scn.mission)
    judge = time.perf_counter() - t1 - out.wall_s  # run_memory judges the tree after the rounds
    cpu = time.process_time() - cpu0
    reachable = sum(1 for r in out.reports.values() if model_of(scn.mission).best(r).cost is not None)
    return {
        "robots": n,
        "setup_s": round(setup, 3),
        "plan_s": round(out.wall_s, 3),
        "judge_s": round(judge, 3),
        "cpu_s": round(cpu, 3),
        "rounds": out.rounds,
        "converged": out.converged,
        "reachable": reachable,
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }


def bench_memory(sizes: list[int], model: str = "paper") -> None:
    """Each size in a fresh interpreter (`bench _memory-one N`), one line each."""
    print(f"cost model: {model}")
    print(
        f"{'robots':>7} {'setup [s]':>10} {'plan [s]':>9} {'total [s]':>10} {'rounds':>7} {'reachable':>10} {'peak RSS [MB]':>14}"
        f" {'judge [s]':>10} {'CPU [s]':>8}"
    )
    for n in sizes:
        proc = subprocess.run(
            [sys.executable, "-m", "deploy.experiments.bench", "_memory-one", str(n), "--model", model],
            capture_output=True,
            text=True,
            check=False,
        )
        if proc.returncode != 0:
            print(f"{n:>7} failed: {proc.stderr.strip()[-300:]}")
            continue
        r = json.loads(proc.stdout)
        print(
            f"{r['robots']:>7} {r['setup_s']:>10.2f} {r['plan_s']:>9.2f} {r['setup_s'] + r['plan_s']:>10.2f} "
            f"{r['rounds']:>7} {r['reachable']:>10} {r['peak_rss_mb']:>14.1f} {r['judge_s']:>10.2f} {r['cpu_s']:>8.2f}"
            + ("" if r["converged"] else "  NOT converged")
        )


CLOSE_UPPER: Case = (
    "fig8: close the door on the path",
    "fig8_doors",
    [{"action": "close_door", "door": "upper"}],
)


def removal_case(name: str, rng: np.random.Generator, verb: str) -> Case:
    """Remove a random 20% of the scenario's robots (never its goal or start) at once."""
    scn = load_scenario(name)
    ids = [i for i in range(len(scn.robots)) if i not in (scn.goal, scn.start)]
    dead = sorted(int(i) for i in rng.choice(ids, size=len(scn.robots) // 5, replace=False))
    return f"{name}: {verb} 20% of robots", name, [{"action": "remove_robots", "ids": dead}]


def reconvergence_cases() -> list[Case]:
    """(label, scenario, events fired together once the swarm has settled)."""
    rng = np.random.default_rng(7)
    cases = [CLOSE_UPPER]
    cases.append(
        (
            "fig8: close both doors (room cut off)",
            "fig8_doors",
            [{"action": "close_door", "door": "upper"}, {"action": "close_door", "door": "lower"}],
        )
    )
    cases += [removal_case(name, rng, "remove") for name in ("fig5_simple", "fig6_complex")]
    scn = load_scenario("fig6_complex")
    xmin, ymin, xmax, ymax = scn.bounds
    new = [
        [float(rng.uniform(xmin + 0.1, xmax - 0.1)), float(rng.uniform(ymin + 0.1, ymax - 0.1)), 0.0]
        for _ in range(40)
    ]
    cases.append(("fig6_complex: add 40 robots", "fig6_complex", [{"action": "add_robots", "robots": new}]))
    return cases


def _reconverge_one(
    name: str, events: list[dict[str, Any]], rule: Rule, max_rounds: int = 300
) -> dict[str, Any]:
    from deploy.launch.memory.paper import MemorySwarm
    from sim_world.reference.paper import compare, plan
    from sim_world.result import build_result

    scn = load_scenario(name)
    world = World(scn)
    swarm = MemorySwarm(world, scn.mission, rule)
    swarm.run_until_settled(max_rounds=max_rounds)
    for ev in events:
        swarm.fire(event_from_json(ev))
    fired = swarm.round + 1
    ref = plan(world, scn.obj, scn.cost, scn.goal)
    truth = {i: r.cost for i, r in ref.robots.items()}
    overshoot = 0.0  # worst cost / true new cost - 1 over all robots and rounds
    phantom = 0  # most robots in one round claiming a route to a goal they cannot reach
    start_trace = []
    last_change, quiet = fired - 1, 0
    while swarm.round - fired < max_rounds and quiet < 3:
        stats = swarm.step()
        if stats.changed:
            last_change, quiet = stats.round, 0
        else:
            quiet += 1
        ph = 0
        for i, rep in swarm.reports.items():
            if rep.cost is None:
                continue
            true_cost = truth.get(i)
            if true_cost is None:
                ph += 1
            elif true_cost > 0:
                overshoot = max(overshoot, rep.cost / true_cost - 1)
        phantom = max(phantom, ph)
        start = swarm.reports.get(scn.start)
        start_trace.append(None if start is None or start.cost is None else round(start.cost, 3))
    result = build_result(
        world,
        swarm.reports,
        converged=quiet >= 3,
        rounds=last_change,
        messages=0,
        bytes_sent=0,
        wall_s=0.0,
        transport="memory",
    )
    return {
        "settled": quiet >= 3,
        "rounds": last_change - fired + 1,
        "depth": ref.hop_depth,
        "exact": not compare(result, ref),
        "overshoot": overshoot,
        "phantom": phantom,
        "start_trace": start_trace,
    }


def bench_reconverge(show_trace: bool) -> None:
    print("rounds to reconverge after an event, plain recompute rule vs feasibility + sequence numbers")
    print(
        f"{'case':40} {'rule':9} {'rounds':>7} {'depth':>6} {'2d+5':>5} {'exact':>6} {'overshoot':>10} {'phantom':>8}"
    )
    for label, name, events in reconvergence_cases():
        for rule in (Rule.PLAIN, Rule.FEASIBLE):
            r = _reconverge_one(name, events, rule)
            rounds = f"{r['rounds']}" if r["settled"] else f">{r['rounds']}"
            print(
                f"{label:40} {rule.value:9} {rounds:>7} {r['depth']:>6} {2 * r['depth'] + 5:>5} "
                f"{'yes' if r['exact'] else 'NO':>6} {100 * r['overshoot']:>9.1f}% {r['phantom']:>8}"
            )
            if show_trace:
                print(f"    start robot's cost per round: {r['start_trace'][:60]}")
    print("overshoot: the highest cost any robot held above its true new cost; phantom: the most robots")
    print("holding a cost while cut off from the goal (counting to infinity).")
