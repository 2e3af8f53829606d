"""`bench zenoh` and `bench zenoh-reconverge`: end to end over Zenoh on loopback (router, world, monitor,
agents as real processes), each run checked against the centralized reference.

zenoh prints "final": when the last report with a change reached the monitor (the tree stood from
then on), and "conv.": when the monitor decided it, QUIET_ROUNDS rounds of silence later; beside them
the floor (../shared/bench/floor.py beside the checkout, or --floor), run as a program on the same world, never copied.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agent.protocol.messages import QUIET_ROUNDS
from deploy.experiments.bench_memory import CLOSE_UPPER, Case, removal_case
from sim_world.events import event_from_json
from sim_world.generated_worlds import generated_with_path
from sim_world.reference.paper import compare, plan
from sim_world.scenario import load_scenario
from sim_world.world import World


@dataclass(frozen=True)
class ZenohBench:
    """Where and how `bench zenoh` runs: its output folder, the floor program (None: not run), waits."""

    out: Path
    floor: Path | None
    max_wait: float = 300.0  # [s]
    ready_timeout: float = 300.0  # [s]


class _Meter:
    """CPU time and memory of a run's processes, read from /proc as the monitor's notes arrive: the
    launcher lists its children in logs/pids, and nothing in the run is changed to be measured."""

    def __init__(self, logs: Path) -> None:
        self.logs = logs
        self.cpu_started = 0.0  # [s] agents' CPU when the swarm started
        self.cpu_converged: float | None = None  # [s] at the monitor's decision
        self.peak_kb = 0  # sum of the peak RSS of every process
        self.pss_kb: dict[str, int] = {}  # "agents" and "all" at convergence
        self.started: dict[str, Any] = {}  # the monitor's start: robots alive, how long it waited

    def _pids(self) -> dict[str, int]:
        try:
            rows = (line.split() for line in (self.logs / "pids").read_text().splitlines())
            return {name: int(pid) for name, pid in rows}
        except (OSError, ValueError):
            return {}

    def __call__(self, kind: str, data: dict[str, Any]) -> None:
        if kind not in ("started", "converged", "gave_up"):
            return
        pids = self._pids()
        agents = [pid for name, pid in pids.items() if name.startswith("agents-")]
        cpu = sum(cpu_seconds(pid) for pid in agents)
        if kind == "started":
            self.cpu_started, self.started = cpu, data
            return
        self.cpu_converged = cpu
        self.peak_kb = sum(proc_kb(pid, "status", "VmHWM") for pid in pids.values())
        pss = {pid: proc_kb(pid, "smaps_rollup", "Pss") for pid in pids.values()}
        self.pss_kb = {"agents": sum(pss[p] for p in agents), "all": sum(pss.values())}


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process [s] (0 if it is gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()  # the name in parentheses may hold spaces
    except (OSError, IndexError):
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def proc_kb(pid: int, file: str, field: str) -> int:
    """A kB field of /proc/<pid>/<file> (status VmHWM: the peak resident set size; smaps_rollup Pss:
    the proportional set size), 0 if the process is gone."""
    try:
        with open(f"/proc/{pid}/{file}") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


FLOOR_NEEDS = ("numpy", "scipy", "shapely", "zenoh")


def floor_unavailable(floor: Path | None) -> str | None:
    """Why the floor cannot run here (a note for the table), or None if it can."""
    if floor is None:
        return "not run (--no-floor)"
    if not floor.is_file():
        return f"not run: no {floor} (--floor PATH)"
    probe = subprocess.run(
        [sys.executable, "-c", f"import {', '.join(FLOOR_NEEDS)}"], capture_output=True, check=False
    )
    if probe.returncode != 0:
        return f"not run: this interpreter lacks one of {', '.join(FLOOR_NEEDS)}"
    return None


def run_floor(floor: Path, scenario: Path, procs: int, timeout: float) -> dict[str, Any]:
    """The floor's one JSON line on this scenario in `procs` processes: final_s, rounds_final, match."""
    try:
        proc = subprocess.run(
            [sys.executable, str(floor), str(scenario), "--procs", str(procs)],
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
        )
        out: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    except (subprocess.TimeoutExpired, json.JSONDecodeError, IndexError) as exc:
        return {"error": f"{type(exc).__name__}"}
    return out


def _write_generated(n: int, path: Path) -> int:
    """The seeded world of n robots with an explicit robot list (the floor needs one); its robots."""
    path.parent.mkdir(parents=True, exist_ok=True)
    data = generated_with_path(n)
    path.write_text(json.dumps(data))
    return len(data["robots"])


HEADER = (
    f"{'robots':>7} {'procs':>6} {'rounds':>6} {'depth':>5} {'final [s]':>9} {'conv. [s]':>9} "
    f"{'floor [s]':>9} {'ratio':>6} {'start-up [s]':>12} {'CPU [us]':>8} {'peak [MB]':>9} "
    f"{'PSS [MB]':>13}  reference"
)


def bench_zenoh(runs: list[tuple[int, int | None]], bench: ZenohBench) -> int:
    """Each (robots, robots per process or None for the default packing) end to end over Zenoh on
    loopback (router, world, monitor, agents), verified against the reference, the floor beside it."""
    from deploy.launch.layout import this_machine
    from deploy.launch.supervisor import LaunchError
    from deploy.launch.swarm import SwarmOptions, run_swarm

    no_floor = floor_unavailable(bench.floor)
    if no_floor:
        print(f"floor: {no_floor}")
    print(HEADER)
    status = 0
    for n, per_process in runs:
        name = f"zenoh-{n}-{per_process or 'auto'}"
        path = bench.out / f"generated-{n}.json"
        robots = _write_generated(n, path)
        opts = SwarmOptions(
            agents_per_process=per_process,
            force=per_process is not None,
            swarm=f"bench{n}",
            max_wait=bench.max_wait,
            ready_timeout=bench.ready_timeout,
        )
        meter = _Meter(bench.out / name / "logs")
        try:
            run = asyncio.run(
                run_swarm(str(path), list(range(robots)), bench.out / name, opts, on_progress=meter)
            )
        except LaunchError as exc:  # refused by the layout, or a process that could not start
            print(f"{robots:>7} failed: {str(exc).splitlines()[0]}", flush=True)
            status = 1
            continue
        res, mon = run.result, run.monitor
        if res is None or not mon:
            print(f"{n:>7} {run.processes:>6} failed (logs in {bench.out / name / 'logs'})", flush=True)
            status = 1
            continue
        world = World(load_scenario(path))
        scn = world.scenario
        ref = plan(world, scn.obj, scn.cost, scn.goal)
        problems = compare(res, ref)
        del world
        ok = res["converged"] and not problems
        status |= not ok
        floor_s, ratio = "-", "-"
        if bench.floor is not None and not no_floor:
            procs = min(run.processes, this_machine().cores)
            fl = run_floor(bench.floor, path, procs, timeout=max(120.0, bench.max_wait))
            if "final_s" in fl:
                floor_s = f"{fl['final_s']:.3f}" + ("" if fl.get("match") else "!")
                ratio = f"{res['wall_s'] / max(fl['final_s'], 1e-9):.1f}"
            else:
                floor_s = fl.get("error", "failed")[:9]
        rounds_run = res["rounds"] + QUIET_ROUNDS
        cpu = "-"
        if meter.cpu_converged is not None:
            cpu = f"{1e6 * (meter.cpu_converged - meter.cpu_started) / (robots * max(rounds_run, 1)):.1f}"
        pss = f"{meter.pss_kb.get('agents', 0) / 1024:.0f}/{meter.pss_kb.get('all', 0) / 1024:.0f}"
        verdict = (
            "match" if ok else f"{len(problems)} mismatches" + ("" if res["converged"] else ", NOT converged")
        )
        alive = meter.started.get("alive", robots)
        if alive < robots:  # the monitor gave up waiting for the rest (its --start-timeout)
            verdict += f", started with {alive}/{robots} alive after {meter.started.get('waited_s', 0):.0f} s"
        print(
            f"{robots:>7} {run.processes:>6} {res['rounds']:>6} {ref.hop_depth:>5} "
            f"{mon.get('final_s', math.nan):>9.2f} {res['wall_s']:>9.2f} {floor_s:>9} {ratio:>6} "
            f"{run.startup_s:>12.1f} {cpu:>8} {meter.peak_kb / 1024:>9.0f} {pss:>13}  {verdict}",
            flush=True,
        )
    print("floor: '!' marks a floor run that did not match its own reference; ratio: conv. / floor")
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
