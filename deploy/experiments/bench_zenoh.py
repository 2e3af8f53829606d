"""`bench zenoh` and `bench zenoh-reconverge`: end to end over Zenoh on loopback (router, world, monitor,
agents as real processes), each run checked against the centralized reference.

zenoh prints "final": when the last report with a change reached the monitor (the tree stood from
then on), and "converge": when the monitor decided it, QUIET_ROUNDS rounds of silence later.
"""

from __future__ import annotations

import asyncio
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from deploy.experiments.bench_memory import CLOSE_UPPER, Case, removal_case
from sim_world.events import event_from_json
from sim_world.generated_worlds import generated_with_path
from sim_world.reference import compare, plan
from sim_world.scenario import load_scenario
from sim_world.world import World


def _write_generated(n: int, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(generated_with_path(n)))


def bench_zenoh(per_robot: list[int], packed: list[tuple[int, int]], out: Path) -> int:
    """Each size end to end over Zenoh on loopback (router, world, monitor, agents), verified."""
    from deploy.launch.swarm import SwarmOptions, run_swarm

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
        opts = SwarmOptions(
            agents_per_process=k, force=True, measure_pss=True, swarm=f"bench{n}", max_wait=120.0
        )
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


def zenoh_reconvergence_cases() -> list[Case]:
    """(label, scenario, events) for the Zenoh benchmark: one event each, fired once settled."""
    rng = np.random.default_rng(7)
    return [CLOSE_UPPER] + [removal_case(name, rng, "kill") for name in ("fig5_simple", "fig8_doors")]


def bench_zenoh_reconverge(per_process: int) -> None:
    """Rounds to reconverge over Zenoh (real processes, one router on loopback), vs the new tree's depth."""
    from deploy.launch.swarm import SwarmOptions, run_swarm

    print(f"rounds to reconverge over Zenoh ({per_process} robots per agent process), feasibility rule")
    print(f"{'case':36} {'rounds':>7} {'depth':>6} {'2d+5':>5} {'exact':>6} {'wall_s':>7}")
    for k, (label, name, events) in enumerate(zenoh_reconvergence_cases()):
        data = load_scenario(name).to_json()
        data["events"] = events
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / f"{name}.json"
            path.write_text(json.dumps(data))
            opts = SwarmOptions(agents_per_process=per_process, force=True, swarm=f"bench{k}", max_wait=120.0)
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
