"""Benchmarks that print numbers.

    python -m deploy.experiments.bench memory [--sizes 1000,10000]
    python -m deploy.experiments.bench zenoh [--per-robot 100,300] [--packed 1000,3000,3000:2] [--processes 4]
    python -m deploy.experiments.bench core [--neighbors 12]

zenoh prints "final": when the last report with a change reached the monitor (the tree stood from
then on), and "converge": when the monitor decided it, QUIET_ROUNDS rounds of silence later.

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
    from deploy.launch.memory import run_memory
    from deploy.launch.run import mission_of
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
            [sys.executable, "-m", "deploy.experiments.bench", "_memory-one", str(n)],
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


def reconvergence_cases() -> list[tuple[str, str, list[dict]]]:
    """(label, scenario, events fired together once the swarm has settled)."""
    rng = np.random.default_rng(7)
    cases = [("fig8: close the door on the path", "fig8_doors", [{"action": "close_door", "door": "upper"}])]
    cases.append(
        (
            "fig8: close both doors (room cut off)",
            "fig8_doors",
            [{"action": "close_door", "door": "upper"}, {"action": "close_door", "door": "lower"}],
        )
    )
    for name in ("fig5_simple", "fig6_complex"):
        from sim_world.scenario import load_scenario

        scn = load_scenario(name)
        ids = [i for i in range(len(scn.robots)) if i not in (scn.goal, scn.start)]
        dead = sorted(int(i) for i in rng.choice(ids, size=len(scn.robots) // 5, replace=False))
        cases.append((f"{name}: remove 20% of robots", name, [{"action": "remove_robots", "ids": dead}]))
    scn = load_scenario("fig6_complex")
    xmin, ymin, xmax, ymax = scn.bounds
    new = [
        [float(rng.uniform(xmin + 0.1, xmax - 0.1)), float(rng.uniform(ymin + 0.1, ymax - 0.1)), 0.0]
        for _ in range(40)
    ]
    cases.append(("fig6_complex: add 40 robots", "fig6_complex", [{"action": "add_robots", "robots": new}]))
    return cases


def _reconverge_one(name: str, events: list[dict], rule, max_rounds: int = 300) -> dict:
    from deploy.launch.memory import MemorySwarm
    from deploy.launch.run import mission_of
    from sim_world.events import event_from_json
    from sim_world.reference import compare, plan
    from sim_world.result import build_result
    from sim_world.scenario import load_scenario
    from sim_world.world import World

    scn = load_scenario(name)
    world = World(scn)
    swarm = MemorySwarm(world, mission_of(scn), rule)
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
            if truth.get(i) is None:
                ph += 1
            elif truth[i] > 0:
                overshoot = max(overshoot, rep.cost / truth[i] - 1)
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
    from agent.core.node import Rule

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


def bench_zenoh(per_robot: list[int], packed: list[tuple[int, int]], out: Path) -> int:
    """Each size end to end over Zenoh on loopback (router, world, monitor, agents), verified."""
    import asyncio

    from deploy.launch.swarm import SwarmOptions, run_swarm
    from sim_world.reference import compare, plan
    from sim_world.scenario import load_scenario
    from sim_world.world import World

    print(
        f"{'robots':>7} {'procs':>6} {'rounds':>6} {'depth':>6} {'round [ms]':>10} {'final [s]':>9} {'converge [s]':>12} "
        f"{'start-up [s]':>12} {'msg/s':>9} {'B/msg':>6} {'PSS/robot [MB]':>14}  reference"
    )
    status = 0
    runs = [(n, 1) for n in per_robot] + [(n, max(1, math.ceil(n / procs))) for n, procs in packed]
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
            f"{mon.get('round_ms_median') or float('nan'):>10.1f} {mon.get('final_s', float('nan')):>9.2f} "
            f"{res['wall_s']:>12.2f} "
            f"{run.startup_s:>12.1f} {res['messages'] / wall:>9.0f} {res['bytes'] / msgs:>6.1f} {pss:>14.1f}  "
            + (
                "match"
                if ok
                else f"{len(problems)} mismatches" + ("" if res["converged"] else ", NOT converged")
            )
        )
        sys.stdout.flush()
    return status


def zenoh_reconvergence_cases() -> list[tuple[str, str, list[dict]]]:
    """(label, scenario, events) for the Zenoh benchmark: one event each, fired once settled."""
    from sim_world.scenario import load_scenario

    rng = np.random.default_rng(7)
    cases = [("fig8: close the door on the path", "fig8_doors", [{"action": "close_door", "door": "upper"}])]
    for name in ("fig5_simple", "fig8_doors"):
        scn = load_scenario(name)
        ids = [i for i in range(len(scn.robots)) if i not in (scn.goal, scn.start)]
        dead = sorted(int(i) for i in rng.choice(ids, size=len(scn.robots) // 5, replace=False))
        cases.append((f"{name}: kill 20% of robots", name, [{"action": "remove_robots", "ids": dead}]))
    return cases


def bench_zenoh_reconverge(per_process: int) -> None:
    """Rounds to reconverge over Zenoh (real processes, one router on loopback), vs the new tree's depth."""
    import asyncio
    import tempfile
    from pathlib import Path

    from deploy.launch.swarm import SwarmOptions, run_swarm
    from sim_world.events import event_from_json
    from sim_world.reference import compare, plan
    from sim_world.scenario import load_scenario
    from sim_world.world import World

    print(f"rounds to reconverge over Zenoh ({per_process} robots per agent process), feasibility rule")
    print(f"{'case':36} {'rounds':>7} {'depth':>6} {'2d+5':>5} {'exact':>6} {'wall_s':>7}")
    for k, (label, name, events) in enumerate(zenoh_reconvergence_cases()):
        data = load_scenario(name).to_json()
        data["events"] = events
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / f"{name}.json"
            path.write_text(json.dumps(data))
            opts = SwarmOptions(agents_per_process=per_process, swarm=f"bench{k}", max_wait=120.0)
            scn = load_scenario(path)
            t0 = time.perf_counter()
            run = asyncio.run(run_swarm(str(path), list(range(len(scn.robots))), Path(tmp) / "out", opts))
            wall = time.perf_counter() - t0
        world = World(scn)
        for ev in events:
            event_from_json(ev).apply(world)
        ref = plan(world, scn.obj, scn.cost, scn.goal)
        if run.result is None or not run.result.get("events"):
            print(f"{label:36} {'failed':>7} {ref.hop_depth:>6}")
            continue
        ev = run.result["events"][-1]
        rounds = ev["reconverged_round"] - ev["fired_round"] + 1
        shown = f"{rounds}" if ev["converged"] else f">{rounds}"
        exact = "yes" if not compare(run.result, ref) else "NO"
        print(f"{label:36} {shown:>7} {ref.hop_depth:>6} {2 * ref.hop_depth + 5:>5} {exact:>6} {wall:>7.1f}")
    print("rounds: from the round the event fired (the highest round reported then, + 1) to the last")
    print("round in which any robot's cost, next hop, seq or request changed; depth: hops of the new tree.")


def _core_case(k: int, seed: int = 3):
    """A robot with k neighbours, a mix of S and SM around it, all routed under one seq."""
    import random

    from agent.core.types import (
        CostParams,
        Mission,
        NeighborObs,
        ObjectSpec,
        SafetyClass,
        SensorReading,
        StateMessage,
    )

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


def _per_call_us(fn, calls: int, repeat: int = 5) -> float:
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
    from agent.core.node import BellmanFordNode
    from agent.core.synchronizer import AlphaSynchronizer, SyncConfig
    from agent.core.types import SensorReading

    mission, reading, inbox = _core_case(k)
    node = BellmanFordNode(1, mission)
    rnd = iter(range(10**9))
    node.step(next(rnd), reading, inbox)
    steady = _per_call_us(lambda: node.step(next(rnd), reading, inbox), 20_000)
    other = {j: m._replace(cost=m.cost + 0.01) for j, m in inbox.items()}
    both = [inbox, other]
    changed = _per_call_us(lambda: node.step(r := next(rnd), reading, both[r % 2]), 20_000)
    fresh = _per_call_us(  # a new reading object every round: what a changed world costs
        lambda: node.step(next(rnd), SensorReading(reading.neighbors, 0.2, 0.3), inbox), 20_000
    )

    ids = [nb.id for nb in reading.neighbors]
    msgs = [inbox[j] for j in ids]
    sync = AlphaSynchronizer(SyncConfig(timeout=2.0, repeat=0.5))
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


def bench_reports(k: int) -> None:
    """Per-report CPU on both ends: the agent's statistics and encoding, the monitor's decoding
    (SwarmView.on_report's share), full and short form. Each case in turn, many times over, best of
    each: the machine is shared, and interleaving keeps the ratios fair. (The v1 map these replaced
    cost 10.0 us to build and 21.9 us to decode, measured the same way.)"""
    from agent.core.types import NodeReport, SafetyClass
    from agent.memnet import MemoryBus
    from agent.messages import decode_report, encode_report
    from agent.runtime import Agent

    mission, reading, _ = _core_case(k)
    agent = Agent(1, mission, MemoryBus().transport(1), None)  # only its counters are used
    agent.counters.update(sent=41, repeats=2, rounds=40)
    agent.received, agent.bytes_received = 40 * k, 40 * k * 21
    agent.sync.counters.update(duplicate=3, accepted=40 * k)
    agent._durations_sorted = [0.1] * 64
    nbrs = tuple(nb.id for nb in reading.neighbors)
    node = NodeReport(1, 40, SafetyClass.SM, 0.73, 1.25, 12.5, 11, 9, nbrs)

    full = encode_report(node, changed=30, sense_version=2, stats=agent.statistics())
    short = encode_report(node, changed=30, sense_version=2, stats=agent.statistics(), base=40)
    known = decode_report(full, 1)
    cases = {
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


def _runs(text: str, processes: int) -> list[tuple[int, int]]:
    """'1000,3000:2' -> [(1000, processes), (3000, 2)]: robots and agent processes of each run."""
    runs = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        n, _, procs = part.partition(":")
        if not n.isdigit() or int(n) < 1 or (procs and (not procs.isdigit() or int(procs) < 1)):
            raise ValueError(f"bad run {part!r}: expected robots or robots:processes, e.g. 3000:2")
        runs.append((int(n), int(procs) if procs else processes))
    if processes < 1:
        raise ValueError("--processes must be >= 1")
    return runs


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m deploy.experiments.bench", description=__doc__)
    sub = parser.add_subparsers(dest="what", required=True)
    p = sub.add_parser("memory", help="in-memory planner: wall time and peak memory per swarm size")
    p.add_argument("--sizes", default="1000,10000", help="comma-separated robot counts")
    p = sub.add_parser("reconverge", help="rounds to reconverge after doors close, robots die or arrive")
    p.add_argument("--trace", action="store_true", help="print the start robot's cost round by round")
    one = sub.add_parser("_memory-one")  # internal: one size in this interpreter, JSON on stdout
    one.add_argument("n", type=int)
    p = sub.add_parser(
        "zenoh-reconverge", help="the same over Zenoh, real processes: door closed, 20%% killed"
    )
    p.add_argument("--agents-per-process", type=int, default=30, metavar="K", help="robots per process")
    c = sub.add_parser(
        "core", help="microseconds per node.step, per synchronizer message and round, per report on both ends"
    )
    c.add_argument("--neighbors", type=int, default=12, help="neighbours of the benchmarked robot")
    z = sub.add_parser("zenoh", help="over Zenoh: one process per robot, and packed agents")
    z.add_argument("--per-robot", default="100,300", help="sizes run with one process per robot")
    z.add_argument(
        "--packed",
        default="1000,3000,3000:2",
        help="sizes run packed, N (into --processes processes) or N:P (into P processes); 3,000 robots "
        "run both ways by default: 4 processes as the target names, 2 as there are 2 cores here",
    )
    z.add_argument("--processes", type=int, default=4, help="agent processes of a packed run (default 4)")
    z.add_argument("--out", type=Path, default=Path("out/bench"), help="scenarios, results and logs")
    args = parser.parse_args(argv)
    if args.what == "zenoh":
        try:
            per_robot = [n for n, _ in _runs(args.per_robot, 1)]
            packed = _runs(args.packed, args.processes)
        except ValueError as exc:
            parser.error(str(exc))
        return bench_zenoh(per_robot, packed, args.out)
    if args.what == "core":
        bench_core(args.neighbors)
    elif args.what == "memory":
        bench_memory([int(s) for s in args.sizes.split(",")])
    elif args.what == "reconverge":
        bench_reconverge(args.trace)
    elif args.what == "zenoh-reconverge":
        bench_zenoh_reconverge(args.agents_per_process)
    else:
        print(json.dumps(_one_memory(args.n)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
