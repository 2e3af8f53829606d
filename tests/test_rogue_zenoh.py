"""The adversary on real processes, authenticated (per-run credentials, signed state): a rogue robot
replaced by a liar with its own real credentials, one process per robot and with the others packed.

While the rogue lies, no honest robot's settled cost is below its reference cost (the world with the
rogue honest) minus the costliest edge out of the rogue; once it has left (and the world removed it),
the tree is the reference of the world without it within 2 x depth + 5 rounds of the round its liar
was seen gone; its seq tries and its replays of a neighbour's envelope, which its log says it made,
are refused (counted).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from processes import assert_gone, logged_pids
from test_rogue import costliest_edge_out, reference, rogue_of, strongest_lie

from sim_world.generated_worlds import generated_with_path
from sim_world.scenario import parse_scenario
from sim_world.world import World

SWARMPATH = [sys.executable, "-m", "deploy.cli"]


@pytest.mark.slow
@pytest.mark.zenoh
@pytest.mark.parametrize("per_process", [1, 10])
def test_a_rogue_is_bounded_by_one_edge_and_the_swarm_heals_once_it_left(tmp_path, per_process):
    data = generated_with_path(30, seed=3)
    scn = parse_scenario(data)
    ref = reference(World(scn))
    n = rogue_of(ref, scn)
    claim = strongest_lie(ref, n)
    slack = costliest_edge_out(ref, n)
    data["events"] = [{"action": "rogue", "id": n, "claim_cost": claim}, {"action": "rogue_stop", "id": n}]
    path = tmp_path / "rogue.json"
    path.write_text(json.dumps(data))
    out = tmp_path / "run"
    proc = subprocess.run(
        [*SWARMPATH, "run", str(path), "--out", str(out), "--swarm", f"rogue{per_process}",
         "--agents-per-process", str(per_process)],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert_gone(logged_pids(out))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    pids = (out / "logs" / "pids").read_text()
    assert f"liar-{n} " in pids
    assert pids.count("agents-") == (30 if per_process == 1 else 4)  # three packed, the rogue alone
    result = json.loads((out / "result.json").read_text())
    lied, left = result["events"]

    drawn = 0
    for i, cost, nxt in lied["snapshot"]:
        if i == n or cost is None:
            continue
        floor = ref.robots[i].cost
        assert floor is not None and cost >= floor - slack - 1e-9 * max(1.0, floor), (i, cost, floor)
        drawn += nxt == n
    assert drawn, "the lie is within the bound, so it is admitted and draws its neighbours"

    healed = World(scn)
    for event in parse_scenario(data).events:
        event.apply(healed)
    after = reference(healed)
    assert [row[0] for row in left["snapshot"]] == sorted(after.robots)
    for i, cost, nxt in left["snapshot"]:
        truth = after.robots[i]
        assert (cost is None) == (truth.cost is None), i
        if truth.cost is not None:
            assert math.isclose(cost, truth.cost, rel_tol=1e-6) and after.argmin_ok(i, nxt), i
    assert left["fired_round"] <= left["gone_round"] <= left["reconverged_round"]
    assert left["reconverged_round"] - left["gone_round"] <= 2 * after.hop_depth + 5

    # the moves whose refusals are asserted were made (a move it cannot make yet it tries again), each
    # put twice (agent/run/liar.py COPY_AFTER: a router drops a put right behind another of its key)
    said = (out / "logs" / f"liar-{n}.log").read_text()
    for what in ("seq", "seq_signed", "replay_other"):
        assert f"liar: robot {n} made {what} in round " in said, said
    refused = result["totals"]["bad_reasons"]
    assert refused.get("seq_token", 0) > 0, refused  # its seq + 5, without a token and with one of its own
    assert refused.get("signer", 0) > 0, refused  # a neighbour's old envelope, put on its own key


@pytest.mark.slow
@pytest.mark.zenoh
def test_inject_rogue_against_a_running_swarm_then_it_heals(tmp_path):
    data = generated_with_path(20, seed=3)
    scn = parse_scenario(data)
    ref = reference(World(scn))
    n = rogue_of(ref, scn)
    # an event far ahead keeps the run going while the rogue is injected by hand
    data["events"] = [{"action": "set_loss", "probability": 0.0, "round": 400}]
    path = tmp_path / "live.json"
    path.write_text(json.dumps(data))
    out = tmp_path / "run"
    run = subprocess.Popen(
        [*SWARMPATH, "run", str(path), "--out", str(out), "--swarm", "rogueinj", "--agents-per-process", "1",
         "--period", "0.05", "--max-wait", "200"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        assert run.stdout is not None
        for line in run.stdout:
            if "swarm started" in line:
                break
        inject = [*SWARMPATH, "inject", "--run", str(out)]
        lie = subprocess.run(
            [*inject, "rogue", str(n), str(strongest_lie(ref, n)), "--claim-class", "SM", "--claim-theta", "0",
             "--for", "3"],
            capture_output=True, text=True, timeout=120, check=False,
        )  # fmt: skip
        assert lie.returncode == 0, lie.stdout + lie.stderr
        assert f"robot {n} is a rogue for 3 s" in lie.stdout and ", class SM, theta_d 0 rad" in lie.stdout
        assert f"robot {n}'s liar stopped, and the world removed the robot" in lie.stdout
        again = subprocess.run(
            [*inject, "rogue_stop", str(n)], capture_output=True, text=True, timeout=60, check=False
        )
        assert again.returncode == 0, again.stderr  # stopping it again is no error
        rest, _ = run.communicate(timeout=240)
        assert run.returncode == 0, rest
    finally:
        if run.poll() is None:
            run.terminate()
            run.wait(30)
    assert_gone(logged_pids(out))
    result = json.loads((out / "result.json").read_text())
    healed = World(scn)
    healed.remove_robot(n)
    from sim_world.reference.paper import compare

    assert compare(result, reference(healed)) == []


def _run_lie(tmp_path, data: dict, swarm: str) -> tuple[dict, Path]:
    """`swarmpath run --verify` of the scenario `data` (its events a rogue's lie and its end), authenticated:
    its result.json and its out folder."""
    path = tmp_path / f"{swarm}.json"
    path.write_text(json.dumps(data))
    out = tmp_path / "run"
    proc = subprocess.run(
        [*SWARMPATH, "run", str(path), "--out", str(out), "--swarm", swarm, "--verify", "--timeout", "30"],
        check=False, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return json.loads((out / "result.json").read_text()), out


@pytest.mark.slow
@pytest.mark.zenoh
def test_over_authenticated_zenoh_a_u_robots_claim_of_s_is_refused_where_its_neighbours_scan(tmp_path):
    """fig8_doors as shipped (no scan in its file): robot 31 (a U robot 0.064 m from a wall) turns rogue
    with its own credentials and claims S at its cheapest neighbour's cost (docs/security.md "Class and
    theta_d witnessed"). A robot speaks alone, so the run senses the default scan (one line says so);
    the neighbours' scans refute the claim: nobody routes through it while it lies, the refusals are
    counted in result.json's totals, and the run ends with the honest tree of the world without it."""
    from sim_world.scenario import load_scenario

    data = load_scenario("fig8_doors").to_json()
    data.pop("sensing", None)
    ref = reference(World(parse_scenario(data)))
    assert ref.robots[31].cls.value == "U"
    claim = strongest_lie(ref, 31)
    data["events"] = [
        {"action": "rogue", "id": 31, "claim_cost": claim, "claim_class": "S"},
        {"action": "rogue_stop", "id": 31},
    ]
    result, out = _run_lie(tmp_path, data, "uclaims")
    assert json.loads((out / "model-scenario.json").read_text())["sensing"]["scan"]["beams"] == 90
    assert result["totals"]["bad_reasons"].get("class_witness", 0) > 0, result["totals"]
    lied = result["events"][0]
    assert lied["converged"] and lied["path"] and 31 not in lied["path"], lied["path"]
    assert all(hop != 31 for i, _, hop in lied["snapshot"] if i != 31)
    assert_gone(logged_pids(out))


@pytest.mark.slow
@pytest.mark.zenoh
def test_over_authenticated_zenoh_a_theta_d_lie_gains_at_most_one_edge_and_the_rotation_it_hides(tmp_path):
    """fig11b: SM robot 21 turns rogue with its own credentials and claims its cheapest neighbour's
    cost with a theta_d a quarter turn from its true one (issue 26's lie: a drop of 1.696 where the
    costliest edge out of it is 1.280). docs/security.md "Class and theta_d witnessed": no honest
    robot settles below its reference by more than the costliest edge out of the liar plus tau pi/2
    (the most a theta_d lie lowers an edge into it), and the receivers whose free disk holds the
    lie refuse it, counted in result.json's totals."""
    from deploy.experiments.insider import perpendicular_theta
    from sim_world.scenario import load_scenario

    scn = load_scenario("fig11b_rotation_collision")
    ref = reference(World(scn))
    n = 21
    assert ref.robots[n].cls.value == "SM"
    data = scn.to_json()
    data["events"] = [
        {"action": "rogue", "id": n, "claim_cost": strongest_lie(ref, n), "claim_class": "SM",
         "claim_theta": perpendicular_theta(scn, n)},
        {"action": "rogue_stop", "id": n},
    ]  # fmt: skip
    result, out = _run_lie(tmp_path, data, "thetalie")
    assert result["totals"]["bad_reasons"].get("theta_witness", 0) > 0, result["totals"]
    lied = result["events"][0]
    assert lied["converged"], lied
    bound = costliest_edge_out(ref, n) + scn.cost.torque * math.pi / 2
    drops = [
        ref.robots[i].cost - cost
        for i, cost, _ in lied["snapshot"]
        if i != n and cost is not None and ref.robots[i].cost is not None
    ]
    assert drops and max(drops) <= bound + 1e-9, (max(drops), bound)
    assert_gone(logged_pids(out))


@pytest.mark.slow
@pytest.mark.zenoh
def test_over_authenticated_zenoh_an_sm_robots_claim_of_s_is_refused_by_its_neighbours_scans(tmp_path):
    """fig11b as shipped: SM robot 22 turns rogue with its own credentials and claims S at its cheapest
    neighbour's cost (issue 26's lie: 24 robots below their reference, a drop of 1.253). A robot speaks
    alone, so the run senses the default scan, and every neighbour's scan refutes the S
    (docs/security.md "Class and theta_d witnessed", the table's row with the default scan): nobody
    routes through it, no honest robot settles below its reference, the refusals are counted."""
    from sim_world.scenario import load_scenario

    scn = load_scenario("fig11b_rotation_collision")
    ref = reference(World(scn))
    n = 22
    assert ref.robots[n].cls.value == "SM" and scn.scan is None
    data = scn.to_json()
    data["events"] = [
        {"action": "rogue", "id": n, "claim_cost": strongest_lie(ref, n), "claim_class": "S"},
        {"action": "rogue_stop", "id": n},
    ]
    result, out = _run_lie(tmp_path, data, "smlie")
    assert result["totals"]["bad_reasons"].get("class_witness", 0) > 0, result["totals"]
    lied = result["events"][0]
    assert lied["converged"], lied
    assert all(hop != n for i, _, hop in lied["snapshot"] if i != n)
    for i, cost, _ in lied["snapshot"]:
        truth = ref.robots[i].cost
        if i != n and cost is not None and truth is not None:
            assert cost >= truth * (1 - 1e-9), (i, cost, truth)
    assert_gone(logged_pids(out))
