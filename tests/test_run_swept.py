"""`swarmpath run --transport memory` in the swept model: the runner, its result, its judge, --model.

The swept memory runner (deploy/launch/memory/swept.py) must plan what a plain loop of SweptNodes
plans, round by round, settle on the swept reference's tree (sim_world/reference/swept.py) for every
(robot, bin), re-plan after a door, a removal or loss, and leave the paper model's runs as they were.
"""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path
from typing import Any

import pytest
from test_section5 import LEFT, RIGHT, fig11a_like
from test_swept_node import Swarm

from agent.core.swept.node import SweptReport
from agent.protocol.reports import Stats, encode_report
from deploy.cli import build_parser
from deploy.launch import run as run_module
from deploy.launch.memory.lockstep import run_memory
from deploy.launch.memory.swept import SweptMemorySwarm
from deploy.observe.view import SwarmView
from sim_world.carry import carry_block, turn
from sim_world.events import AddRobots, CloseDoor, RemoveRobots
from sim_world.generated_worlds import generated_with_path
from sim_world.reference.swept import (
    SweptReference,
    plan,
    robots_of,
    swept_mismatches,
    swept_poses,
    truth_move,
)
from sim_world.scenario import Scenario, load_scenario, parse_scenario
from sim_world.world import World

DOOR = {"name": "left", "polygon": [[-1.85, 2.45], [-0.8, 2.45], [-0.8, 2.55], [-1.85, 2.55]]}


def two_routes(events: list[dict[str, Any]] | None = None) -> Scenario:
    """test_section5's Fig. 11a-like world (the swept model takes the left route) with a door across
    the left route, between robots 3 and 4."""
    data = fig11a_like("swept").scenario.to_json() | {"doors": [DOOR], "events": events or []}
    return parse_scenario(data)


def reference(world: World) -> SweptReference:
    scn = world.scenario
    return plan(world, scn.obj, scn.cost, scn.goal)


def settle(swarm: SweptMemorySwarm) -> None:
    converged, _, _ = swarm.run_until_settled(max_rounds=100)
    assert converged


def path_of(swarm: SweptMemorySwarm) -> list[int]:
    return swarm.path_now()[0]


def run_cli(tmp_path: Path, scenario: str, *flags: str) -> tuple[int, dict[str, Any]]:
    args = build_parser().parse_args(["run", scenario, "--out", str(tmp_path / "out"), *flags])
    status = run_module.run_command(args)
    return status, json.loads((tmp_path / "out" / "result.json").read_text())


def test_a_memory_run_with_model_swept_converges_on_the_reference_and_carries_collision_free(
    tmp_path, capsys
):
    scenario = tmp_path / "world.json"
    scenario.write_text(json.dumps(generated_with_path(30, 2)))  # a paper scenario: --model overrides it
    status, result = run_cli(tmp_path, str(scenario), "--transport", "memory", "--model", "swept", "--verify")
    out = capsys.readouterr().out
    assert status == 0, out
    assert "swept model" in out.splitlines()[0] and "all 30 robots match the reference planner" in out
    assert result["converged"] and result["cost_params"]["model"] == "swept"
    states = [tuple(s) for s in result["states"]]
    assert states and result["path"] == robots_of(states)
    assert states[0][0] == result["start"] and states[-1][0] == result["goal"]
    world = World(parse_scenario(json.loads(scenario.read_text()) | {"cost": result["cost_params"]}))
    ref = reference(world)
    assert all(ref.move(a, b) is not None for a, b in itertools.pairwise(states))  # ground truth admits each
    assert result["path_cost"] == pytest.approx(ref.cost[states[0]], rel=1e-6)
    carry = result["carry"]
    assert carry["collision_free"] is True and carry["min_clearance"] > 0.0
    assert carry["poses"][0][:2] == pytest.approx(world.pose(result["start"])[:2], abs=1e-6)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [
        "network.png",
        "result.json",
        "transport.gif",
    ]


NOISY = {"sensing": {"scan": {"noise": 0.01, "seed": 7}}}


def test_with_scan_noise_the_swarm_is_judged_on_what_it_sensed(tmp_path, capsys):
    """The robots plan from noisy scans: the judge and --verify plan the reference from the same scans
    (the world's seeded noise), where the noise-free one differs; the carry stays on ground truth."""
    scenario = tmp_path / "noisy.json"
    scenario.write_text(json.dumps(generated_with_path(30, 1) | NOISY))
    status, result = run_cli(tmp_path, str(scenario), "--transport", "memory", "--model", "swept", "--verify")
    out = capsys.readouterr().out
    assert status == 0 and result["converged"], out
    assert "all 30 robots match the reference planner" in out and result["noise_epoch"] == 0
    world = World(parse_scenario(json.loads(scenario.read_text()) | {"cost": result["cost_params"]}))
    bins = {r["id"]: r for r in result["robots"] if r["class"] is not None}
    as_judged = {
        i: SweptReport._make([0] * len(SweptReport._fields))._replace(
            costs=tuple(r["costs"]), next=tuple(None if n is None else tuple(n) for n in r["next"])
        )
        for i, r in bins.items()
    }
    scn = world.scenario
    assert swept_mismatches(as_judged, plan(world, scn.obj, scn.cost, scn.goal, sensed=True)) == []
    assert swept_mismatches(as_judged, reference(world))  # ground truth's tree is another: noise matters
    clean = tmp_path / "clean.json"
    clean.write_text(json.dumps(generated_with_path(30, 1)))
    assert (
        "noise_epoch"
        not in run_cli(tmp_path / "clean", str(clean), "--transport", "memory", "--model", "swept")[1]
    )


@pytest.mark.slow
def test_fig11a_with_model_swept_takes_the_left_route_the_paper_model_penalises(tmp_path, capsys):
    status, result = run_cli(
        tmp_path, "fig11a_rotation_penalty", "--transport", "memory", "--model", "swept", "--verify"
    )
    assert status == 0 and result["converged"], capsys.readouterr().out
    robots = {r["id"]: r for r in result["robots"]}
    middle = result["path"][1:-1]
    assert middle and all(robots[i]["x"] < 0 for i in middle)  # the left route, past the two short walls
    assert result["carry"]["collision_free"] is True and result["carry"]["min_clearance"] > 0.0
    _, paper = run_cli(tmp_path / "paper", "fig11a_rotation_penalty", "--transport", "memory")
    assert all(robots[i]["x"] > 0 for i in paper["path"][1:-1])  # the paper's model goes right


def test_the_runner_says_what_a_loop_of_swept_nodes_says_round_by_round_across_a_door():
    scn = two_routes()
    world, loop_world = World(scn), World(scn)
    swarm, loop = SweptMemorySwarm(world, scn.mission), Swarm(loop_world, scn.mission)
    for r in range(24):
        if r == 12:
            for w in (world, loop_world):
                w.set_door("left", True)
            loop.sense()
        swarm.step()
        loop.run(1)
        assert swarm.reports == loop.reports, f"round {r}"


def test_a_door_closing_re_plans_onto_the_other_route_as_the_reference_does():
    scn = two_routes()
    world = World(scn)
    swarm = SweptMemorySwarm(world, scn.mission)
    settle(swarm)
    assert path_of(swarm) == [0, *LEFT, 1] and swept_mismatches(swarm.reports, reference(world)) == []
    swarm.fire(CloseDoor(door="left"))
    settle(swarm)
    assert path_of(swarm) == [0, *RIGHT, 1] and swept_mismatches(swarm.reports, reference(world)) == []


def test_removing_a_robot_of_the_route_re_plans_and_one_added_in_its_place_brings_it_back():
    scn = two_routes()
    world = World(scn)
    swarm = SweptMemorySwarm(world, scn.mission)
    settle(swarm)
    gone = LEFT[1]
    swarm.fire(RemoveRobots(ids=(gone,)))
    settle(swarm)
    assert path_of(swarm) == [0, *RIGHT, 1] and swept_mismatches(swarm.reports, reference(world)) == []
    swarm.fire(AddRobots(robots=(world.scenario.robots[gone],)))
    settle(swarm)
    new = max(world.robot_ids())
    assert path_of(swarm) == [0, LEFT[0], new, *LEFT[2:], 1]
    assert swept_mismatches(swarm.reports, reference(world)) == []


def test_scenario_events_with_loss_settle_and_are_recorded_like_the_paper_runners():
    events = [
        {"action": "set_loss", "probability": 0.3},
        {"action": "close_door", "door": "left", "round": 30},
        {"action": "open_door", "door": "left"},
    ]
    scn = two_routes(events)
    world = World(scn)
    out = run_memory(world, scn.mission, events=scn.events)
    assert out.converged and out.mismatches == [] and out.reference is not None
    assert [e["action"] for e in out.events] == ["set_loss", "close_door", "open_door"]
    assert out.events[1]["fired_round"] == 30 and out.events[1]["path"] == [0, *RIGHT, 1]
    assert out.events[2]["path"] == [0, *LEFT, 1]
    assert out.messages > 0 and out.bytes_sent > 90 * out.messages  # the 90 beams go in every message
    result = out.result(world)
    assert result["states"] == [[rid, s[1]] for rid, s in zip(result["path"], result["states"], strict=True)]


def test_the_judge_finds_a_wrong_cost_and_a_next_state_that_is_not_optimal():
    scn = two_routes()
    world = World(scn)
    swarm = SweptMemorySwarm(world, scn.mission)
    settle(swarm)
    ref = reference(world)
    reports = dict(swarm.reports)
    start = reports[0]
    k = next(k for k, c in enumerate(start.costs) if c is not None)
    costs = list(start.costs)
    costs[k] = costs[k] * (1 + 1e-4)
    assert swept_mismatches(reports | {0: start._replace(costs=tuple(costs))}, ref) == [
        f"(0, {k}): cost {costs[k]}, reference {ref.cost[(0, k)]}"
    ]
    wrong = next(
        (j, h)
        for j in world.robot_ids()
        for h in range(12)
        if (j, h) in ref.cost and not ref.argmin_ok((0, k), (j, h))
    )
    nxt = list(start.next)
    nxt[k] = wrong
    assert len(swept_mismatches(reports | {0: start._replace(next=tuple(nxt))}, ref)) == 1
    assert swept_mismatches({i: r for i, r in reports.items() if i != 3}, ref) == ["robot 3: no report"]


def test_the_observers_view_gives_the_memory_runs_result_from_swept_reports():
    scn = two_routes()
    world = World(scn)
    swarm = SweptMemorySwarm(world, scn.mission)
    settle(swarm)
    truth = {"v": 1, "scenario": scn.to_json(), "ops": [], "version": 0, "sv": {}, "started": True}
    view = SwarmView(truth)
    stats = Stats(41, 2, 0, 480, 9000, 1, 3, 1, 0, 2, 0, 1, 12.5, {"undecodable": 1})
    for rid, rep in swarm.reports.items():
        view.on_report(rid, encode_report(rep, changed=0, sense_version=None, stats=stats), 0.0)
        view.on_alive(f"swarmpath/alive/{rid}", True)
    held = view.plan_reports(set(world.robot_ids()))
    assert set(held) == set(world.robot_ids()) and all(isinstance(r, SweptReport) for r in held.values())
    assert swept_mismatches(held, plan(view.world, scn.obj, scn.cost, scn.goal, sensed=True)) == []
    mine = run_memory(World(scn), scn.mission).result(World(scn))
    seen = view.result(converged=True, wall_s=0.0)
    assert seen["states"] == mine["states"] and seen["carry"] == mine["carry"]
    assert seen["robots"] == mine["robots"]


def test_the_paper_model_is_as_it_was_with_model_paper_or_without(tmp_path):
    _, plain = run_cli(tmp_path / "a", "fig11b_rotation_collision", "--transport", "memory")
    _, flagged = run_cli(
        tmp_path / "b", "fig11b_rotation_collision", "--transport", "memory", "--model", "paper"
    )
    for r in (plain, flagged):
        r.pop("wall_s")
        r.pop("phases")  # times too
    assert plain == flagged
    assert "states" not in plain and "model" not in plain["cost_params"]
    assert not any({"costs", "next", "hops"} & set(r) for r in plain["robots"])
    assert plain["path"] and plain["carry"]["collision_free"] is False  # the paper's path still hits


@pytest.mark.slow
def test_the_swept_model_of_a_paper_scenario_finds_no_path_where_the_box_cannot_turn(tmp_path):
    status, result = run_cli(
        tmp_path, "fig11b_rotation_collision", "--transport", "memory", "--model", "swept"
    )
    assert status == 0 and result["converged"]
    assert result["path"] == [] and result["states"] == [] and result["psi"] == 0.0
    assert result["carry"] == {"poses": [], "collision_free": True, "min_clearance": None}


def test_a_swept_scenario_with_a_rogue_runs_and_its_lie_is_refused_and_counted(tmp_path):
    scenario = tmp_path / "rogue.json"
    events = [{"action": "rogue", "id": 3, "claim_cost": 0.0, "round": 30}, {"action": "rogue_stop", "id": 3}]
    data = two_routes().to_json() | {"events": events}
    scenario.write_text(json.dumps(data))
    status, result = run_cli(tmp_path, str(scenario), "--transport", "memory")
    assert status == 0
    reasons = result["totals"]["bad_reasons"]
    assert reasons.get("below_proof", 0) + reasons.get("below_edge", 0) > 0 and reasons["seq_token"] > 0
    assert [e["action"] for e in result["events"]] == ["rogue", "rogue_stop"]
    assert result["converged"]  # on the reference of the world without robot 3


def test_a_zenoh_run_with_model_serves_the_scenario_with_that_model(tmp_path, monkeypatch):
    served: list[str] = []

    def fake_run_zenoh(args: Any, scenario_arg: Any, scenario: Scenario, world: World, phases: Any) -> int:
        served.append(str(scenario_arg))
        return 0

    monkeypatch.setattr(run_module, "_run_zenoh", fake_run_zenoh)
    monkeypatch.setattr(run_module, "_layout_refusal", lambda args, scenario: None)
    args = build_parser().parse_args(["run", "fig5_simple", "--out", str(tmp_path), "--model", "swept"])
    assert run_module.run_command(args) == 0
    data = json.loads(Path(served[0]).read_text())
    assert Path(served[0]).parent == tmp_path and data["cost"]["model"] == "swept"
    assert data["cost"]["alpha"] == load_scenario("fig5_simple").cost.alpha and "scan" in data["sensing"]


def test_a_move_ground_truth_refuses_is_carried_straight_and_shows_as_a_collision():
    world = World(two_routes())
    world.set_door("left", True)  # robot 3's move up to robot 4 now goes through the door
    ref = reference(world)
    a = (LEFT[1], next(k for k in range(12) if ref.move((LEFT[1], k), (LEFT[2], k)) is None))
    b = (LEFT[2], a[1])
    move = truth_move(ref)(a, b)
    assert (
        math.isnan(move.cost)
        and move.option == "A"
        and move.turn == pytest.approx(turn(ref.heading(a), ref.heading(b)))
    )
    carried = carry_block(swept_poses(world, [a, b], truth_move(ref), ref.heading), world.scenario.obj, world)
    assert carried["collision_free"] is False and carried["min_clearance"] == 0.0
