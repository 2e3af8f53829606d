"""`planner.rule`: the paper's plain Bellman-Ford (docs/reading-notes.md, note 13) as a scenario
option, told to every robot in its mission; the default stays the feasibility rule, byte for byte."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import pytest

from agent.core.models import plan_model
from agent.core.routes import Rule
from agent.protocol.messages import MessageError, decode_mission, encode_mission, unpack_map
from deploy.launch.memory.lockstep import run_memory
from sim_world.outputs import verify
from sim_world.result import build_result
from sim_world.scenario import ScenarioError, load_scenario, parse_scenario
from sim_world.world import World


def _plain(name: str) -> dict:
    return load_scenario(name).to_json() | {"planner": {"rule": "plain"}}


def test_the_rule_reaches_the_mission_and_the_default_payload_is_unchanged() -> None:
    plain = parse_scenario(_plain("fig8_doors"))
    assert plain.rule is Rule.PLAIN and decode_mission(encode_mission(plain.mission)).rule is Rule.PLAIN
    default = load_scenario("fig8_doors")
    assert "rule" not in unpack_map(encode_mission(default.mission), "mission")
    assert decode_mission(encode_mission(default.mission)) == default.mission
    assert parse_scenario(json.loads(json.dumps(plain.to_json()))).rule is Rule.PLAIN
    assert "planner" not in default.to_json()
    for model in ("paper", "swept"):  # every runtime makes its nodes from the mission
        m = plan_model(model)
        assert m.node(3, plain.mission).rule is Rule.PLAIN and m.batch([], plain.mission).rule is Rule.PLAIN
        assert m.node(3, default.mission).rule is Rule.FEASIBLE


def test_a_bad_rule_is_refused_in_a_scenario_and_in_a_mission() -> None:
    with pytest.raises(ScenarioError, match="planner.rule"):
        parse_scenario(load_scenario("fig8_doors").to_json() | {"planner": {"rule": "fast"}})
    with pytest.raises(ScenarioError, match="planner"):
        parse_scenario(load_scenario("fig8_doors").to_json() | {"planner": {"rules": "plain"}})
    import msgpack

    m = unpack_map(encode_mission(load_scenario("fig8_doors").mission), "mission") | {"rule": "fast"}
    with pytest.raises(MessageError, match="rule"):
        decode_mission(msgpack.packb(m))


@pytest.mark.parametrize("name", ["fig5_simple", "fig8_doors", "fig9_arena"])
def test_the_plain_rule_plans_the_reference_in_memory(name: str) -> None:
    data = _plain(name) | {"events": []}
    world = World(parse_scenario(data))
    out = run_memory(world, world.scenario.mission)
    result = build_result(world, out.reports, converged=out.converged, rounds=out.rounds, messages=0,
                          bytes_sent=0, wall_s=0.0, transport="memory")  # fmt: skip
    report = io.StringIO()
    assert out.converged and verify(result, world, report), report.getvalue()


@pytest.mark.zenoh
@pytest.mark.slow
def test_agents_over_zenoh_follow_the_missions_rule(tmp_path: Path) -> None:
    scenario = tmp_path / "plain.json"
    scenario.write_text(json.dumps(_plain("fig8_doors")))
    argv = [sys.executable, "-m", "deploy.cli", "run", str(scenario), "--out", str(tmp_path / "out"),
            "--verify", "--insecure"]  # fmt: skip
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "all 89 robots match" in proc.stdout


def _damped(name: str, every: int) -> dict:
    return load_scenario(name).to_json() | {"planner": {"next_hop_every": every}}


def test_next_hop_every_reaches_the_mission_and_a_model_without_it_refuses_it(monkeypatch) -> None:
    damped = parse_scenario(_damped("fig8_doors", 3))
    assert damped.mission.next_hop_every == 3
    assert decode_mission(encode_mission(damped.mission)).next_hop_every == 3
    assert parse_scenario(json.loads(json.dumps(damped.to_json()))).next_hop_every == 3
    assert "next_hop_every" not in unpack_map(encode_mission(load_scenario("fig8_doors").mission), "mission")
    for bad in (0, 1001, 2.5, "3"):
        with pytest.raises(ScenarioError, match="planner.next_hop_every"):
            parse_scenario(_damped("fig8_doors", bad))  # type: ignore[arg-type]
    swept = _damped("fig8_doors", 3)
    swept["cost"] = {**swept["cost"], "model": "swept"}
    assert parse_scenario(swept).mission.next_hop_every == 3  # its bins keep their next hops too
    assert damped.with_model("swept").mission.next_hop_every == 3
    monkeypatch.setattr(plan_model("swept"), "damped_next_hop", False)  # a model without damping
    with pytest.raises(ScenarioError, match="takes its best route every round"):
        parse_scenario(swept)
    with pytest.raises(ScenarioError, match="takes its best route every round"):
        damped.with_model("swept")


@pytest.mark.parametrize("name", ["fig6_complex", "fig8_doors", "fig9_arena"])
def test_a_damped_next_hop_still_settles_on_the_reference_tree(name: str) -> None:
    """It only delays a switch (reading note 11): the settled tree is the undamped one's."""
    world = World(parse_scenario(_damped(name, 3)))
    out = run_memory(world, world.scenario.mission)
    for ev in world.scenario.events if out.events else ():
        ev.apply(world)
    result = build_result(world, out.reports, converged=out.converged, rounds=out.rounds, messages=0,
                          bytes_sent=0, wall_s=0.0, transport="memory")  # fmt: skip
    report = io.StringIO()
    assert out.converged and verify(result, world, report), report.getvalue()
