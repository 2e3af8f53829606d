"""`sensing.max_neighbours` (the paper's r-one senses at most 10 neighbours; reading note 10): each
robot senses its k nearest neighbours in range and line of sight, so a link may be one-way, and the
swarm still plans the reference's tree of that graph."""

from __future__ import annotations

import io
import json

import pytest

from deploy.launch.memory.lockstep import run_memory
from sim_world.outputs import verify
from sim_world.result import build_result
from sim_world.scenario import ScenarioError, load_scenario, parse_scenario
from sim_world.world import World


def _limited(name: str, k: int | None) -> World:
    data = load_scenario(name).to_json()
    if k is not None:
        data["sensing"] = {**data.get("sensing", {}), "max_neighbours": k}
    return World(parse_scenario(data))


@pytest.mark.parametrize("k", [1, 3, 10])
def test_two_robots_are_neighbours_when_each_is_among_the_others_k_nearest(k: int) -> None:
    full, limited = _limited("fig9_arena", None).sense_all(), _limited("fig9_arena", k)
    got = limited.sense_all()

    def nearest(rid: int) -> set[int]:
        return {nb.id for nb in sorted(full[rid].neighbors, key=lambda nb: (nb.range, nb.id))[:k]}

    for rid, reading in got.items():
        want = {j for j in nearest(rid) if rid in nearest(j)}
        assert {nb.id for nb in reading.neighbors} == want, rid
        assert [nb.id for nb in reading.neighbors] == sorted(want) and len(want) <= k
        assert all(rid in {m.id for m in got[j].neighbors} for j in want)  # two-way
        assert limited.sense(rid) == reading


def test_the_limit_survives_the_scenario_format_and_bad_values_are_refused() -> None:
    world = _limited("fig8_doors", 10)
    assert parse_scenario(json.loads(json.dumps(world.scenario.to_json()))).max_neighbours == 10
    data = load_scenario("fig8_doors").to_json()
    for bad in (0, -1, 2.5, "10"):
        with pytest.raises(ScenarioError, match="sensing.max_neighbours"):
            parse_scenario({**data, "sensing": {"max_neighbours": bad}})


@pytest.mark.parametrize("name", ["fig8_doors", "fig9_arena"])
def test_the_swarm_plans_the_reference_of_the_limited_graph(name: str) -> None:
    world = _limited(name, 10)
    out = run_memory(world, world.scenario.mission)
    result = build_result(world, out.reports, converged=out.converged, rounds=out.rounds, messages=0,
                          bytes_sent=0, wall_s=0.0, transport="memory")  # fmt: skip
    report = io.StringIO()
    assert out.converged and verify(result, world, report), report.getvalue()
