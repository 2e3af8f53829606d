"""The in-memory swarm against the centralized reference, robot by robot."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from worlds import random_scenario

from agent.core.geometry import delta
from agent.core.types import CostParams, Metric
from deploy.launch.memory.lockstep import run_memory
from sim_world.reference.paper import compare, plan
from sim_world.scenario import Scenario, load_scenario, parse_scenario, shipped_scenarios
from sim_world.world import World


def memory_result(scn: Scenario) -> tuple[dict, World]:
    world = World(scn)
    return run_memory(world, scn.mission).result(world), world


def assert_matches_reference(scn: Scenario) -> dict:
    res, world = memory_result(scn)
    ref = plan(world, scn.obj, scn.cost, scn.goal)
    assert res["converged"]
    assert compare(res, ref) == []
    assert res["rounds"] <= ref.hop_depth + 2
    start = ref.robots[scn.start]
    if start.cost is None:
        assert res["path"] == [] and res["psi"] == 0.0
    else:
        assert res["path"][0] == scn.start and res["path"][-1] == scn.goal
        # the path is optimal: its summed edge costs equal the reference cost of the start
        path_cost = sum(ref.edge_costs[(a, b)] for a, b in zip(res["path"], res["path"][1:]))
        assert math.isclose(path_cost, start.cost, rel_tol=1e-6, abs_tol=1e-9)
    return res


@pytest.mark.parametrize("name", shipped_scenarios())
def test_shipped_scenarios_match_reference(name):
    res = assert_matches_reference(load_scenario(name))
    assert res["path"], f"{name} ships with a start that reaches the goal"


@pytest.mark.parametrize("alpha", [0.0, 0.5, 4.0])
@pytest.mark.parametrize("metric", [Metric.EUCLIDEAN, Metric.HOPS])
def test_fig6_for_several_cost_models(alpha, metric):
    scn = load_scenario("fig6_complex")
    cost = CostParams(alpha=alpha, force=1.0, torque=0.7, metric=metric)
    assert_matches_reference(dataclasses.replace(scn, cost=cost))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    n=st.integers(2, 120),
    alpha=st.sampled_from([0.0, 0.5, 1.0, 3.0]),
    torque=st.sampled_from([0.0, 0.4]),
    metric=st.sampled_from(["euclidean", "hops"]),
    door_closed=st.booleans(),
)
def test_random_worlds_match_reference(seed, n, alpha, torque, metric, door_closed):
    assert_matches_reference(parse_scenario(random_scenario(seed, n, alpha, torque, metric, door_closed)))


def quarter_turn_and_shift(scn: Scenario, tx: float, ty: float) -> Scenario:
    """The whole world turned by +90 degrees (exactly: (x, y) -> (-y, x)) and shifted."""

    def move(p):
        return (-p[1] + tx, p[0] + ty)

    xmin, ymin, xmax, ymax = scn.bounds
    return dataclasses.replace(
        scn,
        bounds=(-ymax + tx, xmin + ty, -ymin + tx, xmax + ty),
        obstacles=tuple(tuple(move(p) for p in poly) for poly in scn.obstacles),
        doors=tuple(dataclasses.replace(d, polygon=tuple(move(p) for p in d.polygon)) for d in scn.doors),
        robots=tuple((*move((x, y)), h + math.pi / 2) for x, y, h in scn.robots),
    )


@settings(max_examples=5, deadline=None)
@given(seed=st.integers(0, 1000), tx=st.floats(-50, 50), ty=st.floats(-50, 50))
def test_rotating_and_translating_the_world_gives_the_same_tree(seed, tx, ty):
    # Random placement: every robot has its own random heading, so what each senses differs in the
    # two worlds while the tree must not.
    scn = parse_scenario(random_scenario(seed, 100, 0.5, 0.4, "euclidean", False))
    a, _ = memory_result(scn)
    b, _ = memory_result(quarter_turn_and_shift(scn, tx, ty))
    for ra, rb in zip(a["robots"], b["robots"], strict=True):
        assert (ra["class"], ra["next_hop"], ra["neighbors"]) == (
            rb["class"],
            rb["next_hop"],
            rb["neighbors"],
        )
        if ra["cost"] is None:
            assert rb["cost"] is None
        else:
            assert rb["cost"] == pytest.approx(ra["cost"], rel=1e-9)
        if ra["theta_d"] is not None:
            assert delta(ra["theta_d"] + math.pi / 2, rb["theta_d"]) < 1e-6
    assert a["path"] == b["path"]


def cli(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "deploy.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        check=False,
        timeout=120,
    )


@pytest.mark.zenoh
def test_cli_run_writes_result_and_picture(tmp_path):
    proc = cli("run", "fig8_doors", "--transport", "memory", "--out", str(tmp_path), "--verify")
    assert proc.returncode == 0, proc.stderr
    res = json.loads((tmp_path / "result.json").read_text())
    assert res["converged"] and res["path"][0] == res["start"] and res["path"][-1] == res["goal"]
    assert (tmp_path / "network.png").stat().st_size > 10_000
    assert "all 89 robots match" in proc.stdout


@pytest.mark.zenoh
def test_cli_rejects_a_bad_scenario_without_traceback(tmp_path):
    bad = tmp_path / "bad.json"
    data = random_scenario(1, 10, 1.0, 0.0, "euclidean", False)
    data["comm_range"] = -1
    bad.write_text(json.dumps(data))
    proc = cli("run", str(bad), "--transport", "memory", "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    assert "comm_range" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "o").exists()
