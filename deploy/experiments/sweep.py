"""`swarmpath sweep alpha|degree`: the paper's experiments (section 4, Fig. 7 and Fig. 10) as batches of plans.

Every plan goes through plan_once(scenario, transport), so a sweep runs on any transport that can plan
one scenario. A sweep is a list of independent jobs, each a pure function of its recipe (scenario,
alpha, placement seed, range), run in order or on a spawn-started process pool; rows are sorted by
their key before they are written, so the CSV is byte-for-byte the same for a seed whatever --jobs is.
Wall times go to sweep.json, never to the CSV.

Random networks keep the scenario's start and goal robots where they are (ids 0 and 1) and scatter the
others uniformly (the scenario format's seeded placement, min_separation 0): the mission stays the same,
only the sampling changes, and the continuous reference is the same for all of them.
"""

from __future__ import annotations

import csv
import json
import math
import multiprocessing
import signal
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from agent.core.types import SafetyClass
from deploy.launch.memory import run_memory
from sim_world.continuous import ContinuousPath, continuous_shortest_path
from sim_world.result import mission_of
from sim_world.scenario import Scenario, parse_scenario
from sim_world.world import World

TRANSPORTS = ("memory", "zenoh")
CALIBRATION_DEGREE = 40.0  # the count-mode calibration places robots for about this mean degree...
CALIBRATION_PLACEMENTS = 4  # ...this many times, and averages

ALPHA_COLUMNS = (
    "scenario", "seed", "alpha", "psi", "path_gamma", "path_gamma_min", "path_cost", "path_length", "shortest_length",
    "continuous_length", "psi_continuous", "path_robots", "sm_robots", "connected", "robots",
    "mean_degree", "rounds", "converged",
)  # fmt: skip
DEGREE_COLUMNS = (
    "scenario", "target_degree", "network", "seed", "alpha", "robots", "comm_range", "mean_degree",
    "connected", "psi", "psi_continuous", "path_gamma", "path_gamma_min", "path_length", "shortest_length",
    "continuous_length", "path_robots", "sm_robots", "rounds", "converged",
)  # fmt: skip
DEGREE_SUMMARY_COLUMNS = (
    "scenario", "target_degree", "networks", "mean_degree", "robots", "comm_range", "psi_mean", "psi_std",
    "psi_continuous_mean", "psi_continuous_std", "psi_connected_mean", "disconnected_fraction",
)  # fmt: skip


class TransportUnavailable(RuntimeError):
    """The transport was asked for but this installation cannot plan with it."""


# ---------------------------------------------------------------------------------------------------------
# One plan.


def _plan_zenoh(scenario: Scenario) -> tuple[dict, World]:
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


def plan_once(scenario: Scenario, transport: str = "memory") -> tuple[dict, World]:
    """Plan on a static scenario (events are not applied) and assemble its result.json dict."""
    check_transport(transport)
    scenario = replace(scenario, events=())
    if transport == "zenoh":
        return _plan_zenoh(scenario)
    world = World(scenario)
    return run_memory(world, mission_of(scenario)).result(world), world


def measure(result: dict, world: World, continuous_length: float | None) -> dict[str, Any]:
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
    neighbors = world.neighbors()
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
        "connected": int(bool(path)),
        "robots": len(robots),
        "mean_degree": sum(len(v) for v in neighbors.values()) / max(len(neighbors), 1),
        "rounds": result["rounds"],
        "converged": int(result["converged"]),
    }


# ---------------------------------------------------------------------------------------------------------
# Random networks.


def derived_seed(*parts: int) -> int:
    """A placement seed from (base seed, sweep, index...): independent streams, stable across runs."""
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1)[0])


def random_network(scenario: Scenario, count: int, seed: int, comm_range: float | None = None) -> Scenario:
    """The scenario with `count` robots: its start (id 0) and goal (id 1) kept, the others at random."""
    if count < 2:
        raise ValueError(f"a network needs at least the start and the goal robot, got count={count}")
    data = scenario.to_json()
    data["events"] = []
    data["robots"] = {"count": max(count - 2, 1), "seed": seed}
    data["start"] = data["goal"] = 0  # the real ones are prepended below
    placed = parse_scenario(data, where=scenario.name).robots[: count - 2]
    robots = (scenario.robots[scenario.start], scenario.robots[scenario.goal], *placed)
    return replace(
        scenario,
        robots=robots,
        start=0,
        goal=1,
        events=(),
        comm_range=scenario.comm_range if comm_range is None else comm_range,
    )


def _link_lengths(scenario: Scenario) -> np.ndarray:
    """Sorted lengths [m] of every line-of-sight pair, up to a range that covers the longest asked."""
    world = World(scenario)
    poses = world.poses()
    out = []
    for u, nbs in world.neighbors().items():
        x, y, _ = poses[u]
        out.extend(math.hypot(poses[v][0] - x, poses[v][1] - y) for v in nbs if v > u)
    return np.sort(np.array(out))


def range_for_degree(scenario: Scenario, degree: float) -> float:
    """The comm range [m] that gives this swarm the mean degree closest to `degree` (LOS links only)."""
    n = len(scenario.robots)
    links = round(degree * n / 2)  # mean degree = 2 * links / n
    if links < 1:
        return scenario.comm_range * 1e-6
    xmin, ymin, xmax, ymax = scenario.bounds
    r = 2.0 * math.sqrt(degree * (xmax - xmin) * (ymax - ymin) / (math.pi * n))
    diag = math.hypot(xmax - xmin, ymax - ymin)
    while True:
        lengths = _link_lengths(replace(scenario, comm_range=r))
        if len(lengths) >= links or r >= diag:
            return float(lengths[min(links, len(lengths)) - 1]) if len(lengths) else r
        r = min(2 * r, diag)


def degree_per_robot(scenario: Scenario, seed: int) -> float:
    """Mean degree / (count - 1) at the scenario's range: the chance that two robots are linked.

    Measured on a few seeded placements dense enough (mean degree ~40) to count many links; uniform
    placement makes the mean degree (count - 1) times this chance, whatever the count.
    """
    xmin, ymin, xmax, ymax = scenario.bounds
    guess = min(1.0, math.pi * scenario.comm_range**2 / ((xmax - xmin) * (ymax - ymin)))
    n = int(min(3000, max(200, round(CALIBRATION_DEGREE / guess) + 1)))
    links = 0
    for k in range(CALIBRATION_PLACEMENTS):
        nbs = World(random_network(scenario, n, derived_seed(seed, k))).neighbors()
        links += sum(len(v) for v in nbs.values())
    return links / (CALIBRATION_PLACEMENTS * n) / (n - 1)


# ---------------------------------------------------------------------------------------------------------
# Jobs: each a picklable recipe; the worker builds the scenario, plans and measures.


@dataclass(frozen=True)
class Job:
    key: tuple  # sort key of the row
    scenario: Scenario
    alpha: float
    transport: str
    continuous_length: float | None
    fields: tuple[tuple[str, Any], ...]  # columns known before planning (scenario, seed, ...)
    count: int | None = None  # random network of this many robots (None: the scenario's own robots)
    seed: int = 0  # its placement seed
    target_degree: float | None = None  # with count: pick the comm range for this mean degree
    keep_path: bool = False  # return the path's coordinates for the paths figure


def run_job(job: Job) -> tuple[tuple, dict[str, Any], dict | None]:
    scn = job.scenario
    if job.count is not None:
        scn = random_network(scn, job.count, job.seed)
        if job.target_degree is not None:
            scn = replace(scn, comm_range=range_for_degree(scn, job.target_degree))
    scn = replace(scn, cost=replace(scn.cost, alpha=job.alpha))
    result, world = plan_once(scn, job.transport)
    row = dict(job.fields)
    row["alpha"] = job.alpha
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


def run_jobs(
    jobs: Sequence[Job], *, n_jobs: int, progress: Callable[[], None] | None = None
) -> list[tuple[tuple, dict[str, Any], dict | None]]:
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


def _with_progress(jobs: Sequence[Job], n_jobs: int, label: str, quiet: bool):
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


# ---------------------------------------------------------------------------------------------------------
# Output.


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return "nan" if math.isnan(value) else repr(value)
    return str(value)


def write_csv(path: Path, columns: Sequence[str], rows: Iterable[dict[str, Any]]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(columns)
        for row in rows:
            w.writerow([_cell(row.get(c)) for c in columns])
    return path


def read_csv(path: Path) -> list[dict[str, str]]:
    with Path(path).open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _continuous(scenario: Scenario) -> ContinuousPath | None:
    start = scenario.robots[scenario.start][:2]
    goal = scenario.robots[scenario.goal][:2]
    return continuous_shortest_path(scenario, (start[0], start[1]), (goal[0], goal[1]))


def _continuous_length(scenario: Scenario) -> float | None:
    found = _continuous(scenario)
    return None if found is None else found.length


# ---------------------------------------------------------------------------------------------------------
# The two sweeps.


def sweep_alpha(
    scenarios: Sequence[Scenario],
    values: Sequence[float],
    out_dir: Path,
    *,
    seeds: int = 1,
    robots: int | None = None,
    base_seed: int = 0,
    transport: str = "memory",
    n_jobs: int = 1,
    quiet: bool = False,
) -> dict[str, Path]:
    """Fig. 7 (left) / Fig. 10: psi and gamma for each alpha, over environments and seeds.

    seeds=1 and robots=None plan on the scenario's own robots (seed -1 in the CSV); otherwise each of
    `seeds` placements scatters `robots` robots (default: as many as the scenario has).
    """
    check_transport(transport)
    t0 = time.perf_counter()
    jobs = []
    continuous = {}
    for s_idx, scn in enumerate(scenarios):
        found = _continuous(scn)
        continuous[scn.name] = found
        cont = None if found is None else found.length
        own = seeds <= 1 and robots is None
        for k in [-1] if own else range(seeds):
            for alpha in values:
                fields = (("scenario", scn.name), ("seed", k))
                jobs.append(
                    Job(
                        key=(s_idx, k, alpha),
                        scenario=scn,
                        alpha=alpha,
                        transport=transport,
                        continuous_length=cont,
                        fields=fields,
                        count=None if k < 0 else (robots or len(scn.robots)),
                        seed=0 if k < 0 else derived_seed(base_seed, 0, k),
                        keep_path=k == (-1 if own else 0),
                    )
                )
    done = _with_progress(jobs, n_jobs, f"sweep alpha ({len(jobs)} plans)", quiet)
    rows = [row for _, row, _ in done]
    csv_path = write_csv(out_dir / "alpha.csv", ALPHA_COLUMNS, rows)
    paths = {
        "scenarios": [
            {
                "scenario": scn.name,
                "seed": -1 if seeds <= 1 and robots is None else 0,
                "continuous_path": None if continuous[scn.name] is None else continuous[scn.name].points,
                "runs": [
                    {"alpha": row["alpha"], "psi": row["psi"], "path_gamma": row["path_gamma"], **drawn}
                    for (s_idx, _, _), row, drawn in done
                    if drawn is not None and s_idx == idx
                ],
            }
            for idx, scn in enumerate(scenarios)
        ]
    }
    paths_json = out_dir / "alpha_paths.json"
    paths_json.write_text(json.dumps(paths))
    wall = time.perf_counter() - t0
    from deploy.experiments.sweep_plot import draw_alpha, draw_alpha_paths

    png = draw_alpha(csv_path, out_dir / "alpha.png")
    paths_png = draw_alpha_paths(paths_json, scenarios, out_dir / "alpha_paths.png")
    info = out_dir / "sweep.json"
    info.write_text(
        json.dumps(
            {
                "sweep": "alpha",
                "scenarios": [s.name for s in scenarios],
                "values": list(values),
                "seeds": seeds,
                "robots": robots,
                "base_seed": base_seed,
                "transport": transport,
                "jobs": n_jobs,
                "plans": len(jobs),
                "wall_s": round(wall, 3),
            },
            indent=1,
        )
    )
    return {"csv": csv_path, "png": png, "paths_png": paths_png, "paths_json": paths_json, "info": info}


def summarize_degree(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (scenario, target degree): means over the networks, psi counted 0 when disconnected."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault((row["scenario"], row["target_degree"]), []).append(row)
    out = []
    for (name, degree), group in groups.items():
        psi = np.array([r["psi"] for r in group], dtype=float)
        psi_c = np.array([r["psi_continuous"] for r in group], dtype=float)
        connected = np.array([r["connected"] for r in group], dtype=bool)
        out.append(
            {
                "scenario": name,
                "target_degree": degree,
                "networks": len(group),
                "mean_degree": float(np.mean([r["mean_degree"] for r in group])),
                "robots": float(np.mean([r["robots"] for r in group])),
                "comm_range": float(np.mean([r["comm_range"] for r in group])),
                "psi_mean": float(psi.mean()),
                "psi_std": float(psi.std()),
                "psi_continuous_mean": float(np.nanmean(psi_c)) if np.isfinite(psi_c).any() else math.nan,
                "psi_continuous_std": float(np.nanstd(psi_c)) if np.isfinite(psi_c).any() else math.nan,
                "psi_connected_mean": float(psi[connected].mean()) if connected.any() else math.nan,
                "disconnected_fraction": float(1.0 - connected.mean()),
            }
        )
    return out


def sweep_degree(
    scenarios: Sequence[Scenario],
    degrees: Sequence[float],
    out_dir: Path,
    *,
    networks: int = 10,
    vary: str = "count",
    alpha: float | None = None,
    base_seed: int = 0,
    transport: str = "memory",
    n_jobs: int = 1,
    quiet: bool = False,
) -> dict[str, Path]:
    """Fig. 7 (right): mean psi and the fraction of disconnected networks for each target mean degree.

    vary="count": the scenario's comm range, as many robots as give the degree on average (the paper:
    "the degree of the network, which implies network size"); vary="range": the scenario's robot count,
    each network's range set so that its mean degree is the target.
    """
    check_transport(transport)
    if vary not in ("count", "range"):
        raise ValueError(f"vary must be 'count' or 'range', got {vary!r}")
    t0 = time.perf_counter()
    jobs = []
    for s_idx, scn in enumerate(scenarios):
        cont = _continuous_length(scn)
        a = scn.cost.alpha if alpha is None else alpha
        per_robot = degree_per_robot(scn, derived_seed(base_seed, 2)) if vary == "count" else 0.0
        for degree in degrees:
            for k in range(networks):
                if vary == "count":
                    count = max(2, round(degree / per_robot) + 1)
                    target = None
                else:
                    count = len(scn.robots)
                    target = degree
                seed = derived_seed(base_seed, 1, round(degree * 1000), k)
                jobs.append(
                    Job(
                        key=(s_idx, degree, k),
                        scenario=scn,
                        alpha=a,
                        transport=transport,
                        continuous_length=cont,
                        fields=(
                            ("scenario", scn.name),
                            ("target_degree", degree),
                            ("network", k),
                            ("seed", seed),
                        ),
                        count=count,
                        seed=seed,
                        target_degree=target,
                    )
                )
    done = _with_progress(jobs, n_jobs, f"sweep degree ({len(jobs)} plans)", quiet)
    rows = [row for _, row, _ in done]
    csv_path = write_csv(out_dir / "degree.csv", DEGREE_COLUMNS, rows)
    summary = write_csv(out_dir / "degree_summary.csv", DEGREE_SUMMARY_COLUMNS, summarize_degree(rows))
    wall = time.perf_counter() - t0
    from deploy.experiments.sweep_plot import draw_degree

    png = draw_degree(summary, out_dir / "degree.png")
    info = out_dir / "sweep.json"
    info.write_text(
        json.dumps(
            {
                "sweep": "degree",
                "scenarios": [s.name for s in scenarios],
                "degrees": list(degrees),
                "networks": networks,
                "vary": vary,
                "alpha": alpha,
                "base_seed": base_seed,
                "transport": transport,
                "jobs": n_jobs,
                "plans": len(jobs),
                "wall_s": round(wall, 3),
            },
            indent=1,
        )
    )
    return {"csv": csv_path, "summary": summary, "png": png, "info": info}


def print_done(paths: dict[str, Path], out=None) -> None:
    print("wrote " + ", ".join(str(p) for p in paths.values()), file=out or sys.stdout)
