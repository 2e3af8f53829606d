"""Issue 26's lies about class and theta_d, replayed in memory (deploy/experiments/insider.py, the
memory runner's liar and its receivers' claim rule and witness): each within the bound of
docs/security.md ("Class and theta_d witnessed"), or refused, and the refusals counted in result.json's
totals."""

from __future__ import annotations

import asyncio
import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pytest

from agent.core.types import SafetyClass
from agent.signing.material import Roster, SigningKey, write_signing_material
from agent.signing.signers import LoneSigner
from deploy.experiments.insider import Outcome, attacks, cheapest_neighbour_cost, reference, replay
from deploy.launch.memory.asyncmem import run_async_memory
from deploy.launch.memory.lockstep import run_memory
from sim_world.events import Rogue
from sim_world.scenario import load_scenario
from sim_world.sensing import default_scan
from sim_world.world import World

ATTACKS = {(a.name, a.world, a.scan): a for a in attacks()}
LIE_ROUNDS = 40  # rounds of the lie: over four times fig8_doors' hop depth (9)
SLACK = 1e-9


def _within_bound(o: Outcome) -> None:
    """No honest robot below its reference by more than one edge out of N plus the most the lie (and
    any claim its receivers' readings admit) lowers an edge into N."""
    assert o.drop <= o.edge_out + o.gain_lie + SLACK, o
    assert o.gain_lie <= o.gain_any + SLACK, o


def test_an_sm_robot_claiming_s_on_fig11b_gains_at_most_the_admitted_edge_and_a_scan_refuses_it() -> None:
    plain = replay(ATTACKS[("SM claims S", "fig11b_rotation_collision", False)])
    _within_bound(plain)
    assert plain.drop > plain.edge_out  # the lie of the issue: more than one edge out of N ...
    assert 0 < plain.admitted_by < plain.receivers  # ... through the receivers that cannot refute it
    assert plain.refused["class_witness"] > 0  # the others refuse it, counted
    scanned = replay(ATTACKS[("SM claims S", "fig11b_rotation_collision", True)])
    assert scanned.admitted_by == 0 and scanned.honest_below == 0 and not scanned.start_path_through
    assert scanned.refused["class_witness"] > plain.refused["class_witness"]


def test_an_sm_robot_claiming_s_on_fig8_is_bounded_by_one_edge() -> None:
    o = replay(ATTACKS[("SM claims S", "fig8_doors", False)])
    _within_bound(o)
    assert o.gain_lie == 0.0 and o.drop <= o.edge_out + SLACK  # alpha 1, tau 0: a class costs nothing


@pytest.mark.parametrize("scan", [False, True])
def test_a_theta_d_lie_gains_at_most_the_rotation_it_hides_and_is_refused_where_a_free_disk_holds_it(
    scan: bool,
) -> None:
    o = replay(ATTACKS[("SM claims theta_d + pi/2", "fig11b_rotation_collision", scan)])
    _within_bound(o)
    scn = load_scenario("fig11b_rotation_collision")
    assert o.gain_any <= scn.cost.torque * math.pi / 2 + SLACK  # tau * theta_delta at most
    assert o.refused["theta_witness"] > 0 and o.admitted_by < o.receivers


def test_a_u_robot_claiming_s_is_refused_by_every_neighbour_with_a_scan_and_the_box_fits() -> None:
    plain = replay(ATTACKS[("U claims S", "fig8_doors", False)])
    assert plain.edge_out == 0.0 and math.isinf(plain.gain_lie)  # no edge in truth: no relative bound
    assert plain.start_path_through and plain.collision_free is False  # what stays open without a scan
    assert plain.refused["class_witness"] > 0
    scanned = replay(ATTACKS[("U claims S", "fig8_doors", True)])
    assert scanned.admitted_by == 0 and scanned.honest_below == 0
    assert not scanned.start_path_through and scanned.collision_free is True


def test_the_refusals_are_counted_in_the_result_totals() -> None:
    for name, liar, lie in (
        ("fig11b_rotation_collision", 22, {"claim_class": "S"}),
        ("fig11b_rotation_collision", 21, None),
    ):
        scn = load_scenario(name)
        ref = reference(World(scn))
        attack = ATTACKS[("SM claims theta_d + pi/2", name, False)]
        cls = SafetyClass.S if lie else SafetyClass.SM
        theta = None if lie else attack.claim_theta
        events = (Rogue(liar, cheapest_neighbour_cost(ref, liar), cls, theta, round=30),)
        world = World(scn)
        out = run_memory(world, scn.mission, events=events, max_rounds=80)
        reasons = out.result(world)["totals"]["bad_reasons"]
        assert reasons.get("class_witness" if lie else "theta_witness", 0) > 0, reasons


def test_an_honest_swarm_refutes_nothing() -> None:
    for name, scan in sorted({(a.world, a.scan) for a in ATTACKS.values()}):
        scn = load_scenario(name)
        if scan:
            scn = dataclasses.replace(scn, scan=default_scan(scn.comm_range, scn.obj))
        world = World(scn)
        out = run_memory(world, scn.mission, max_rounds=200)
        reasons = (out.result(world).get("totals") or {}).get("bad_reasons", {})
        assert "class_witness" not in reasons and "theta_witness" not in reasons, reasons


def test_the_real_liar_claiming_s_for_a_u_robot_is_refused_by_its_neighbours_readings(tmp_path: Path) -> None:
    """The real agents and their signed wire (in memory): fig8_doors with the default scan, robot 31's
    key (a U robot 0.064 m from a wall) claiming S at its cheapest neighbour's cost. Each of its five
    neighbours refuses and counts it (`class_witness`), and nobody routes through it."""
    scn = load_scenario("fig8_doors")
    scn = dataclasses.replace(scn, scan=default_scan(scn.comm_range, scn.obj))
    world = World(scn)
    ref = reference(world)
    ids = world.robot_ids()
    roster = Roster.load(write_signing_material(tmp_path, [(f"robot-{i}", [i]) for i in ids], "mem"))
    signers = {i: LoneSigner(i, roster, SigningKey.load(tmp_path / f"robot-{i}.sign"), scn.goal) for i in ids}
    lie = Rogue(31, cheapest_neighbour_cost(ref, 31), SafetyClass.S)
    neighbours = ref.robots[31].neighbors

    def lied_long(agents: Mapping[int, Any]) -> bool:
        """Every neighbour has refused the lie, and every robot has run LIE_ROUNDS rounds with it."""
        rounds = [a.report.round if a.report is not None else -1 for a in agents.values()]
        return min(rounds) >= LIE_ROUNDS and all(agents[u].bad["class_witness"] > 0 for u in neighbours)

    out = asyncio.run(
        run_async_memory(world, scn.mission, max_wait=60, signers=signers, liars={31: lie}, until=lied_long)
    )
    assert all(out.agents[u].bad["class_witness"] > 0 for u in neighbours)
    assert all(r.next_hop != 31 for i, r in out.reports.items() if i != 31)
    assert out.reports[31].cls is SafetyClass.S  # it did say so


def test_a_rogue_events_class_and_theta_d_in_a_scenario_file() -> None:
    from sim_world.events import event_from_json

    lie = {"action": "rogue", "id": 4, "claim_cost": 1.0, "claim_class": "SM", "claim_theta": 0.5}
    event = event_from_json(lie)
    assert event == Rogue(4, 1.0, SafetyClass.SM, 0.5) and event.to_json() == lie
    assert "class SM, theta_d 0.5 rad" in event.describe()
    s_lie = event_from_json({"action": "rogue", "id": 4, "claim_cost": 1.0, "claim_class": "S"})
    assert s_lie == Rogue(4, 1.0, SafetyClass.S) and s_lie.claim_theta is None
    for bad, why in [
        ({"claim_class": "U", "claim_theta": 0.5}, "claim_class"),
        ({"claim_theta": 0.5, "claim_class": "S"}, "only then"),
        ({"claim_theta": math.pi}, "claim_theta"),
    ]:
        with pytest.raises(ValueError, match=why):
            event_from_json({**lie, **bad})
    with pytest.raises(ValueError, match="only then"):
        event_from_json({k: v for k, v in lie.items() if k != "claim_theta"})
