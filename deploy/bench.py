"""Benchmarks that print numbers.

    python -m deploy.bench memory [--sizes 1000,10000]
    python -m deploy.bench zenoh [--per-robot 100,300] [--packed 1000,3000] [--processes 4]

Each size runs in a fresh interpreter so its peak memory is its own. Worlds are generated (seeded):
a square field at ~4 robots/m^2 with scattered square obstacles, the range set for a mean degree ~12.
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

DENSITY = 4.0  # [robots / m^2]
TARGET_DEGREE = 12.0


def generated_scenario(n: int, seed: int = 1) -> dict:
    """A scenario dict with n robots placed at random in a square field with square obstacles."""
    side = math.sqrt(n / DENSITY)  # [m]
    rng = np.random.default_rng(seed)
    obstacles = []
    for _ in range(max(1, int(side * side / 40))):
        cx, cy = rng.uniform(0.15 * side, 0.85 * side, size=2)
        h = rng.uniform(0.3, 1.0)  # half size [m]
        obstacles.append([[cx - h, cy - h], [cx + h, cy - h], [cx + h, cy + h], [cx - h, cy + h]])
    return {
        "name": f"generated-{n}",
        "bounds": [0.0, 0.0, side, side],
        "obstacles": obstacles,
        "object": {"length": 0.6, "width": 0.25},
        "comm_range": math.sqrt(TARGET_DEGREE / (math.pi * DENSITY)),
        "robots": {"count": n, "seed": seed, "min_separation": 0.05},
        "goal": 0,
        "start": 1,
    }


def corner_ids(poses: list[tuple[float, float, float]], side: float) -> tuple[int, int]:
    """Robots nearest the two opposite corners: a long path for the benchmark."""
    xy = np.array([(x, y) for x, y, _ in poses])
    goal = int(np.argmin(np.hypot(xy[:, 0] - side, xy[:, 1] - side)))
    start = int(np.argmin(np.hypot(xy[:, 0], xy[:, 1])))
    return goal, start


def _one_memory(n: int) -> dict:
    from deploy.memory import run_memory
    from deploy.run import mission_of
    from sim_world.scenario import parse_scenario
    from sim_world.world import World

    t0 = time.perf_counter()
    data = generated_scenario(n)
    scn = parse_scenario(data)
    data["goal"], data["start"] = corner_ids(list(scn.robots), data["bounds"][2])
    data["robots"] = [list(p) for p in scn.robots]
    scn = parse_scenario(data)
    world = World(scn)
    world.sense_all()
    setup = time.perf_counter() - t0
    out = run_memory(world, mission_of(scn))
    reachable = sum(1 for r in out.reports.values() if r.cost is not None)
    return {
        "robots": n,
        "setup_s": round(setup, 3),
        "plan_s": round(out.wall_s, 3),
        "rounds": out.rounds,
        "converged": out.converged,
        "reachable": reachable,
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }


def bench_memory(sizes: list[int]) -> None:
    print(
        f"{'robots':>7} {'setup [s]':>10} {'plan [s]':>9} {'total [s]':>10} {'rounds':>7} {'reachable':>10} {'peak RSS [MB]':>14}"
    )
    for n in sizes:
        proc = subprocess.run(
            [sys.executable, "-m", "deploy.bench", "_memory-one", str(n)],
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
            f"{r['rounds']:>7} {r['reachable']:>10} {r['peak_rss_mb']:>14.1f}"
            + ("" if r["converged"] else "  NOT converged")
        )


def generated_with_path(n: int, seed: int = 1) -> dict:
    """generated_scenario(n) with explicit robots, goal and start near opposite corners, both of class
    S (a robot right in a corner is often U, next to two walls, and would leave nothing to plan)."""
    from agent.core.classify import classify
    from agent.core.types import SafetyClass
    from sim_world.reference import plan
    from sim_world.scenario import parse_scenario
    from sim_world.world import World

    data = generated_scenario(n, seed)
    scn = parse_scenario(data)
    world = World(scn)
    side = data["bounds"][2]
    xy = np.array([(x, y) for x, y, _ in scn.robots])

    def nearest_s(px: float, py: float, among=None) -> int:
        for i in np.argsort(np.hypot(xy[:, 0] - px, xy[:, 1] - py)).tolist():
            if (among is None or i in among) and classify(
                world.nearest_obstacle(i)[0], scn.obj
            ) is SafetyClass.S:
                return i
        raise ValueError("no S robot")

    goal = nearest_s(side, side)
    ref = plan(world, scn.obj, scn.cost, goal)
    data["goal"] = goal
    data["start"] = nearest_s(0.0, 0.0, {i for i, r in ref.robots.items() if r.cost is not None})
    data["robots"] = [list(p) for p in scn.robots]
    return data


def _write_generated(n: int, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(generated_with_path(n)))


def bench_zenoh(per_robot: list[int], packed: list[int], processes: int, out: Path) -> int:
    """Each size end to end over Zenoh on loopback (router, world, monitor, agents), verified."""
    import asyncio

    from deploy.swarm import SwarmOptions, run_swarm
    from sim_world.reference import compare, plan
    from sim_world.scenario import load_scenario
    from sim_world.world import World

    print(
        f"{'robots':>7} {'procs':>6} {'rounds':>6} {'depth':>6} {'round [ms]':>10} {'converge [s]':>12} "
        f"{'start-up [s]':>12} {'msg/s':>9} {'B/msg':>6} {'PSS/robot [MB]':>14}  reference"
    )
    status = 0
    runs = [(n, 1) for n in per_robot] + [(n, max(1, math.ceil(n / processes))) for n in packed]
    for n, k in runs:
        path = out / f"generated-{n}.json"
        _write_generated(n, path)
        world = World(load_scenario(path))
        scn = world.scenario
        ref = plan(world, scn.obj, scn.cost, scn.goal)
        opts = SwarmOptions(agents_per_process=k, measure_pss=True, swarm=f"bench{n}", max_wait=120.0)
        run = asyncio.run(run_swarm(str(path), world.robot_ids(), out / f"zenoh-{n}-{k}", opts))
        res, mon = run.result, run.monitor
        if res is None or not mon:
            print(f"{n:>7} {run.processes:>6} failed (logs in {out / f'zenoh-{n}-{k}' / 'logs'})")
            status = 1
            continue
        problems = compare(res, ref)
        ok = res["converged"] and not problems
        status |= not ok
        msgs, wall = max(res["messages"], 1), max(res["wall_s"], 1e-9)
        pss = run.pss_kb.get("agents", 0) / 1024 / n
        print(
            f"{n:>7} {run.processes:>6} {res['rounds']:>6} {ref.hop_depth:>6} "
            f"{mon.get('round_ms_median') or float('nan'):>10.1f} {res['wall_s']:>12.2f} "
            f"{run.startup_s:>12.1f} {res['messages'] / wall:>9.0f} {res['bytes'] / msgs:>6.1f} {pss:>14.1f}  "
            + (
                "match"
                if ok
                else f"{len(problems)} mismatches" + ("" if res["converged"] else ", NOT converged")
            )
        )
        sys.stdout.flush()
    return status


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m deploy.bench", description=__doc__)
    sub = parser.add_subparsers(dest="what", required=True)
    p = sub.add_parser("memory", help="in-memory planner: wall time and peak memory per swarm size")
    p.add_argument("--sizes", default="1000,10000", help="comma-separated robot counts")
    one = sub.add_parser("_memory-one")  # internal: one size in this interpreter, JSON on stdout
    one.add_argument("n", type=int)
    z = sub.add_parser("zenoh", help="over Zenoh: one process per robot, and packed agents")
    z.add_argument("--per-robot", default="100,300", help="sizes run with one process per robot")
    z.add_argument("--packed", default="1000,3000", help="sizes run packed into --processes processes")
    z.add_argument("--processes", type=int, default=4, help="agent processes of a packed run (default 4)")
    z.add_argument("--out", type=Path, default=Path("out/bench"), help="scenarios, results and logs")
    args = parser.parse_args(argv)
    sizes = lambda text: [int(x) for x in text.split(",") if x.strip()]
    if args.what == "zenoh":
        return bench_zenoh(sizes(args.per_robot), sizes(args.packed), args.processes, args.out)
    if args.what == "memory":
        bench_memory([int(s) for s in args.sizes.split(",")])
    else:
        print(json.dumps(_one_memory(args.n)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
