"""`swarmpath sweep alpha|degree`: the paper's experiments (section 4, Fig. 7 and Fig. 10) as batches of plans.

A sweep is a list of independent jobs (deploy.experiments.jobs), each a pure function of its recipe,
run in order or on a process pool; rows are sorted by their key before they are written, so the CSV is
byte-for-byte the same for a seed whatever --jobs is. Wall times go to sweep.json, never to the CSV.

Random networks (sim_world.random_networks) keep the scenario's start and goal robots, so the mission
stays the same and the continuous reference is the same for all of them.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import sys
import time
from collections.abc import Iterable, Sequence
from functools import partial
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from deploy.experiments.jobs import Job, Row, check_transport, run_with_progress
from sim_world.continuous import ContinuousPath, continuous_shortest_path
from sim_world.random_networks import count_for_degree, degree_per_robot, derived_seed
from sim_world.scenario import Scenario

ALPHA_COLUMNS = (
    "scenario", "seed", "alpha", "tau", "psi", "path_gamma", "path_gamma_min", "path_cost", "path_length", "shortest_length",
    "continuous_length", "psi_continuous", "path_robots", "sm_robots", "min_clearance", "connected", "robots",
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


# ---------------------------------------------------------------------------------------------------------
# Output.


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return "nan" if math.isnan(value) else repr(value)
    return str(value)


def write_csv(path: Path, columns: Sequence[str], rows: Iterable[Row]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(columns)
        for row in rows:
            w.writerow([_cell(row.get(c)) for c in columns])
    return path


def _write_info(
    out_dir: Path,
    sweep: str,
    scenarios: Sequence[Scenario],
    asked: dict[str, Any],
    base_seed: int,
    transport: str,
    model: str | None,
    n_jobs: int,
    plans: int,
    wall: float,
) -> Path:
    """sweep.json: what was asked and how long it took [s]."""
    info = out_dir / "sweep.json"
    head = {"sweep": sweep, "scenarios": [s.name for s in scenarios], **asked}
    run = {"base_seed": base_seed, "transport": transport, "model": model, "jobs": n_jobs, "plans": plans}
    info.write_text(json.dumps({**head, **run, "wall_s": round(wall, 3)}, indent=1))
    return info


def _continuous(scenario: Scenario) -> ContinuousPath | None:
    start = scenario.robots[scenario.start][:2]
    goal = scenario.robots[scenario.goal][:2]
    return continuous_shortest_path(scenario, (start[0], start[1]), (goal[0], goal[1]))


# ---------------------------------------------------------------------------------------------------------
# The two sweeps.


def sweep_alpha(
    scenarios: Sequence[Scenario],
    values: Sequence[float],
    out_dir: Path,
    *,
    seeds: int = 1,
    robots: int | None = None,
    taus: Sequence[float] | None = None,
    base_seed: int = 0,
    transport: str = "memory",
    model: str | None = None,
    n_jobs: int = 1,
    quiet: bool = False,
) -> dict[str, Path]:
    """Fig. 7 (left) / Fig. 10: psi and gamma for each alpha (and each tau), over environments and seeds.

    seeds=1 and robots=None plan on the scenario's own robots (seed -1 in the CSV); otherwise each of
    `seeds` placements scatters `robots` robots (default: as many as the scenario has). taus=None plans
    at each scenario's own tau; a list plans every alpha at every tau (Table 1's rotation column).
    """
    check_transport(transport)
    t0 = time.perf_counter()
    own = seeds <= 1 and robots is None
    jobs = []
    continuous = {}
    for s_idx, scn in enumerate(scenarios):
        found = continuous[scn.name] = _continuous(scn)
        job = partial(
            Job,
            scenario=scn,
            transport=transport,
            model=model,
            continuous_length=None if found is None else found.length,
        )
        for k in [-1] if own else range(seeds):
            for tau, alpha in itertools.product(taus or [scn.cost.torque], values):
                jobs.append(
                    job(
                        key=(s_idx, k, tau, alpha),
                        alpha=alpha,
                        tau=tau,
                        fields=(("scenario", scn.name), ("seed", k)),
                        count=None if k < 0 else (robots or len(scn.robots)),
                        seed=0 if k < 0 else derived_seed(base_seed, 0, k),
                        keep_path=k == (-1 if own else 0),
                    )
                )
    done = run_with_progress(jobs, n_jobs, f"sweep alpha ({len(jobs)} plans)", quiet)
    csv_path = write_csv(out_dir / "alpha.csv", ALPHA_COLUMNS, [row for _, row, _ in done])
    paths = {
        "scenarios": [
            {
                "scenario": scn.name,
                "seed": -1 if own else 0,
                "tau": tau,
                "continuous_path": None if (found := continuous[scn.name]) is None else found.points,
                "runs": [
                    {"alpha": row["alpha"], "psi": row["psi"], "path_gamma": row["path_gamma"], **drawn}
                    for (s_idx, _, t, _), row, drawn in done
                    if drawn is not None and s_idx == idx and t == tau
                ],
            }
            for idx, scn in enumerate(scenarios)
            for tau in taus or [scn.cost.torque]
        ]
    }
    paths_json = out_dir / "alpha_paths.json"
    paths_json.write_text(json.dumps(paths))
    wall = time.perf_counter() - t0
    from deploy.experiments.sweep_plot import draw_alpha, draw_alpha_paths

    png = draw_alpha(csv_path, out_dir / "alpha.png")
    paths_png = draw_alpha_paths(paths_json, scenarios, out_dir / "alpha_paths.png")
    asked = {
        "values": list(values),
        "taus": None if taus is None else list(taus),
        "seeds": seeds,
        "robots": robots,
    }
    info = _write_info(
        out_dir, "alpha", scenarios, asked, base_seed, transport, model, n_jobs, len(jobs), wall
    )
    return {"csv": csv_path, "png": png, "paths_png": paths_png, "paths_json": paths_json, "info": info}


def summarize_degree(rows: Sequence[Row]) -> list[Row]:
    """One row per (scenario, target degree): means over the networks, psi counted 0 when disconnected."""
    groups: dict[tuple[str, float], list[Row]] = {}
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
    model: str | None = None,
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
        found = _continuous(scn)
        job = partial(
            Job,
            scenario=scn,
            alpha=scn.cost.alpha if alpha is None else alpha,
            transport=transport,
            model=model,
            continuous_length=None if found is None else found.length,
        )
        per_robot = degree_per_robot(scn, derived_seed(base_seed, 2)) if vary == "count" else 0.0
        for degree in degrees:
            for k in range(networks):
                seed = derived_seed(base_seed, 1, round(degree * 1000), k)
                jobs.append(
                    job(
                        key=(s_idx, degree, k),
                        fields=(
                            ("scenario", scn.name),
                            ("target_degree", degree),
                            ("network", k),
                            ("seed", seed),
                        ),
                        count=count_for_degree(per_robot, degree) if vary == "count" else len(scn.robots),
                        seed=seed,
                        target_degree=None if vary == "count" else degree,
                    )
                )
    done = run_with_progress(jobs, n_jobs, f"sweep degree ({len(jobs)} plans)", quiet)
    rows = [row for _, row, _ in done]
    csv_path = write_csv(out_dir / "degree.csv", DEGREE_COLUMNS, rows)
    summary = write_csv(out_dir / "degree_summary.csv", DEGREE_SUMMARY_COLUMNS, summarize_degree(rows))
    wall = time.perf_counter() - t0
    from deploy.experiments.sweep_plot import draw_degree

    png = draw_degree(summary, out_dir / "degree.png")
    asked = {"degrees": list(degrees), "networks": networks, "vary": vary, "alpha": alpha}
    info = _write_info(
        out_dir, "degree", scenarios, asked, base_seed, transport, model, n_jobs, len(jobs), wall
    )
    return {"csv": csv_path, "summary": summary, "png": png, "info": info}


def print_done(paths: dict[str, Path], out: TextIO | None = None) -> None:
    print("wrote " + ", ".join(str(p) for p in paths.values()), file=out or sys.stdout)
