"""A cost model registered from tests/ alone (tests/toy_model.py) runs through every runtime: the
in-memory runner, robots alone in their processes and packed processes over Zenoh, each judged
against the model's own reference (its edge cost in the centralized planner)."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import toy_model

from agent.core.models import model_names, plan_model
from deploy.launch.memory.lockstep import run_memory
from sim_world.generated_worlds import generated_with_path
from sim_world.outputs import verify
from sim_world.reference.paper import plan
from sim_world.scenario import Scenario, parse_scenario
from sim_world.world import World

SWARMPATH = [sys.executable, "-m", "deploy.cli"]
PATIENT = ["--timeout", "30"]  # correctness must not depend on how busy the machine is


def toy_world(n: int = 40, seed: int = 3) -> Scenario:
    return parse_scenario(generated_with_path(n, seed)).with_model(toy_model.NAME)


def squared_length(world: World, path: list[int]) -> float:
    poses = world.poses()
    return sum(
        math.hypot(poses[b][0] - poses[a][0], poses[b][1] - poses[a][1]) ** 2
        for a, b in itertools.pairwise(path)
    )


def test_the_toy_model_is_registered_beside_the_shipped_ones() -> None:
    assert model_names()[:2] == ("paper", "swept") and toy_model.NAME in model_names()
    assert plan_model(toy_model.NAME) is toy_model.TOY


def test_the_in_memory_runner_plans_the_toy_models_own_tree() -> None:
    scn = toy_world()
    world = World(scn)
    done = run_memory(world, scn.mission)
    result = done.result(world)
    assert result["converged"] and result["cost_params"]["model"] == toy_model.NAME
    assert verify(result, world)
    path = result["path"]
    assert path[0] == scn.start and path[-1] == scn.goal
    assert result["path_cost"] == pytest.approx(squared_length(world, path), rel=1e-9)
    # another tree than Table 1's on the same world: the model is in effect, not the paper's
    paper = plan(world, scn.obj, dataclasses.replace(scn.cost, model="paper"), scn.goal)
    ours = plan(world, scn.obj, scn.cost, scn.goal)
    assert {i: r.next_hop for i, r in paper.robots.items()} != {i: r.next_hop for i, r in ours.robots.items()}


def _zenoh_run(tmp_path: Path, *flags: str) -> tuple[subprocess.CompletedProcess[str], dict[str, Any]]:
    path = tmp_path / "toy.json"
    path.write_text(json.dumps(toy_world(20, 1).to_json()))
    out = tmp_path / "run"
    env = {
        **os.environ,
        "SWARMPATH_MODELS": "toy_model",
        "PYTHONPATH": os.pathsep.join(
            filter(None, [str(Path(__file__).parent), os.environ.get("PYTHONPATH")])
        ),
    }
    proc = subprocess.run(
        [*SWARMPATH, "run", str(path), "--out", str(out), "--verify", *PATIENT, *flags],
        check=False, capture_output=True, text=True, timeout=300, env=env,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc, json.loads((out / "result.json").read_text())


@pytest.mark.zenoh
def test_robots_alone_in_their_processes_plan_the_toy_models_reference(tmp_path: Path) -> None:
    proc, result = _zenoh_run(tmp_path, "--agents-per-process", "1", "--swarm", "toy-lone")
    assert "all 20 robots match the reference planner" in proc.stdout
    assert result["converged"] and result["transport"] == "zenoh"
    assert result["cost_params"]["model"] == toy_model.NAME and result["totals"]["bad"] == 0
    world = World(toy_world(20, 1))
    assert result["path_cost"] == pytest.approx(squared_length(world, result["path"]), rel=1e-9)


@pytest.mark.zenoh
def test_packed_processes_plan_the_toy_models_reference(tmp_path: Path) -> None:
    proc, result = _zenoh_run(tmp_path, "--agents-per-process", "10", "--swarm", "toy-packed")
    assert "all 20 robots match the reference planner" in proc.stdout
    assert result["converged"] and result["cost_params"]["model"] == toy_model.NAME
    world = World(toy_world(20, 1))
    assert result["path_cost"] == pytest.approx(squared_length(world, result["path"]), rel=1e-9)
