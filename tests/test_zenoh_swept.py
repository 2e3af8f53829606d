"""The swept model in the lone agent (agent/run/agent.py Agent with SweptNode): in memory with the real
agents and their synchronizers, signed and not; over Zenoh one process per robot, authenticated and
--insecure, against the swept reference, with a door that closes; and what is refused in one line."""

from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NamedTuple

import pytest
from processes import assert_gone, logged_pids

from agent.core.swept.node import SweptReport
from agent.core.swept.place import BINS
from agent.core.types import CostParams, Mission, ObjectSpec, SensorReading
from agent.run.agent import Agent, AgentConfig, UnfitMission
from agent.run.memnet import MemoryBus
from agent.signing.material import Roster, SigningKey, write_signing_material
from agent.signing.swept import SweptSigner
from deploy.launch.memory.asyncmem import run_async_memory
from sim_world.generated_worlds import generated_with_path
from sim_world.reference.swept import SweptReference, follow_states, plan, swept_mismatches
from sim_world.scenario import load_scenario, parse_scenario
from sim_world.world import World

SWARMPATH = [sys.executable, "-m", "deploy.cli"]
PATIENT = ["--timeout", "30"]  # correctness must not depend on how busy the machine is
SWEPT = {"alpha": 2.0, "force": 1.0, "torque": 1.0, "model": "swept"}


def swept_generated(n: int, seed: int) -> dict[str, Any]:
    return generated_with_path(n, seed) | {"cost": SWEPT}


def door_world() -> dict[str, Any]:
    """26 robots either side of a wall with two gaps, the upper one a door that closes at round 20:
    the path goes through the door (9 hops) and then round through the lower gap (10 hops)."""
    robots = [
        [0.125 + 0.25 * ix + (0.05 if ix >= 4 else 0.0), 0.2 + 0.4 * iy, 0.3 * ix - 0.2 * iy]
        for ix in range(8)
        for iy in range(3)
    ]
    robots[12:12] = [[1.025, 0.975, 0.4], [1.025, 0.275, -0.3]]  # in the door and in the gap
    return {
        "name": "door-swept",
        "bounds": [0, 0, 2.1, 1.2],
        "obstacles": [
            [[1.0, 0.0], [1.05, 0.0], [1.05, 0.1], [1.0, 0.1]],
            [[1.0, 0.45], [1.05, 0.45], [1.05, 0.75], [1.0, 0.75]],
        ],
        "doors": [{"name": "upper", "polygon": [[1.0, 0.75], [1.05, 0.75], [1.05, 1.2], [1.0, 1.2]]}],
        "object": {"length": 0.2, "width": 0.1},
        "comm_range": 0.45,
        "robots": robots,
        "goal": len(robots) - 1,
        "start": 2,
        "cost": {"alpha": 1.0, "force": 1.0, "torque": 1.0, "model": "swept"},
        "events": [{"action": "close_door", "door": "upper", "round": 20}],
    }


def reference(world: World) -> SweptReference:
    scn = world.scenario
    return plan(world, scn.obj, scn.cost, scn.goal)


def signers_of(world: World, tmp: Path) -> dict[int, SweptSigner]:
    ids = world.robot_ids()
    roster = Roster.load(write_signing_material(tmp, [(f"robot-{i}", [i]) for i in ids], "sw"))
    goal = world.scenario.goal
    return {i: SweptSigner(i, roster, SigningKey.load(tmp / f"robot-{i}.sign"), goal) for i in ids}


# --- in memory: the real agents ------------------------------------------------------------------------


@pytest.mark.parametrize("signed", [False, True])
def test_swept_agents_in_memory_plan_the_swept_reference(signed: bool, tmp_path: Path) -> None:
    world = World(parse_scenario(swept_generated(24, 4)))
    signers = signers_of(world, tmp_path) if signed else None
    out = asyncio.run(run_async_memory(world, world.scenario.mission, max_wait=30, signers=signers))
    assert out.converged
    swept = {i: a.plan_report for i, a in out.agents.items()}
    assert all(type(r) is SweptReport for r in swept.values())
    ref = reference(world)
    assert ref.cost and swept_mismatches(swept, ref) == []
    # what an observer decodes is the same tree, and its best bin stands for the robot
    observed = {i: r.plan for i, r in out.observed.items()}
    assert swept_mismatches(observed, ref) == []
    assert all(
        r.node == r.plan.node_report()._replace(seq=0, request=False) for r in out.observed.values() if r.plan
    )
    assert sum(sum(a.bad.values()) for a in out.agents.values()) == 0
    assert not any(a.signer.counters for a in out.agents.values() if a.signer is not None)  # none refused
    per_message = sum(a.bytes_received for a in out.agents.values()) / sum(
        a.received for a in out.agents.values()
    )
    # 90 beams: half a byte or more each where they saw something, the message at most 260 bytes
    # bare; signed, the core with its next states and ranges and the proofs besides
    assert (150 if signed else 20) < per_message < (1000 if signed else 260), per_message


# --- refused in one line -----------------------------------------------------------------------------


class _NoScan:
    version = None

    def __init__(self, reading: SensorReading) -> None:
        self._reading = reading

    async def wait_ready(self) -> None:
        return None

    def reading(self, round_no: int) -> SensorReading:
        return self._reading

    def bind(self, on_change: object) -> None:
        pass

    def close(self) -> None:
        pass


def test_a_swept_robot_without_a_scan_stops_at_start_saying_why() -> None:
    mission = Mission(ObjectSpec(0.2, 0.1), CostParams(model="swept"), 0)
    agent = Agent(1, mission, MemoryBus().transport(1), _NoScan(SensorReading((), 1.0, 0.0)), AgentConfig())
    with pytest.raises(UnfitMission, match="swept model, which needs a range scan"):
        asyncio.run(agent.run())


def test_the_signed_swept_liar_in_memory_is_refused_and_held_to_the_bound(tmp_path: Path) -> None:
    """The issue's attack on the real agents' signed wire: robot N's key claims cost 0 in every bin,
    its cycle of seq tries and replays with it; every honest receiver refuses and counts it, no honest
    state goes below the bound, and the start's route reaches the goal."""
    from test_swept_rogue import floor_of, into_rogue, rogue_of

    world = World(parse_scenario(swept_generated(24, 4)))
    scn, ref = world.scenario, reference(world)
    n = rogue_of(ref, scn)
    floor, dist = floor_of(world, ref, n), into_rogue(ref, n)
    signers = signers_of(world, tmp_path)
    out = asyncio.run(run_async_memory(world, scn.mission, max_wait=8, signers=signers, liars={n: 0.0}))
    bad: Counter[str] = Counter()
    for i, a in out.agents.items():
        if i != n:
            bad.update(a.bad)
            bad.update(a.signer.counters if a.signer is not None else {})
    assert bad["below_proof"] + bad["below_edge"] > 0 and bad["seq_token"] > 0 and bad["signer"] > 0
    reports = {i: a.plan_report for i, a in out.agents.items() if a.plan_report is not None}
    for i, r in reports.items():
        for h, c in enumerate(r.costs if i != n else ()):
            bound = min(ref.cost.get((i, h), math.inf), dist.get((i, h), math.inf) + floor)
            assert c is None or c >= bound - 1e-6 * max(1.0, bound), (i, h, c, bound)
    states = follow_states(reports, scn.start, scn.goal)
    assert states and states[-1][0] == scn.goal


# --- over Zenoh: one process per robot ---------------------------------------------------------------


class _Bins(NamedTuple):
    costs: tuple[float | None, ...]
    next: tuple[tuple[int, int] | None, ...]


def _bins(result: dict[str, Any]) -> dict[int, _Bins]:
    """The robots' per-bin costs and next states of result.json, as the judge reads them."""
    return {
        r["id"]: _Bins(tuple(r["costs"]), tuple(None if n is None else (n[0], n[1]) for n in r["next"]))
        for r in result["robots"]
        if r["class"] is not None
    }


@pytest.mark.slow
@pytest.mark.zenoh
@pytest.mark.parametrize(
    ("world", "insecure"),
    [("door", False), ("generated", True)],
    ids=["authenticated-door", "insecure"],
)
def test_a_swept_swarm_one_process_per_robot_plans_the_swept_reference(
    world: str, insecure: bool, tmp_path: Path
) -> None:
    data = door_world() if world == "door" else swept_generated(20, 3)
    path = tmp_path / "swept.json"
    path.write_text(json.dumps(data))
    out = tmp_path / "run"
    flags = [
        "--agents-per-process",
        "1",
        "--swarm",
        f"sw-{world}",
        *PATIENT,
        *(["--insecure"] if insecure else []),
    ]
    proc = subprocess.run(
        [*SWARMPATH, "run", str(path), "--out", str(out), *flags],
        check=False,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    result = json.loads((out / "result.json").read_text())
    assert result["converged"] and result["transport"] == "zenoh"
    assert result["totals"]["bad"] == 0 and not result["totals"]["refused_reports"]
    truth = World(load_scenario(path))
    if world == "door":  # the door closed after the first tree settled: the tree is the new world's
        assert [e["converged"] for e in result["events"]] == [True]
        before = reference(truth).path(truth.scenario.start)
        truth.set_door("upper", True)
        assert reference(truth).path(truth.scenario.start) != before  # it re-planned, round the wall
    ref = reference(truth)
    assert ref.hop_depth >= 3 and swept_mismatches(_bins(result), ref) == []
    assert [s[0] for s in result["states"]][:1] == [truth.scenario.start] and result["states"][-1][
        0
    ] == truth.scenario.goal
    assert result["carry"]["collision_free"] and result["carry"]["min_clearance"] >= 0
    assert_gone(logged_pids(out))


@pytest.mark.zenoh
def test_with_scan_noise_a_zenoh_run_is_verified_on_the_scans_its_world_service_drew(tmp_path: Path) -> None:
    """The world service draws the scans' noise with its own epoch: result.json keeps it, and --verify
    plans the reference from the very scans the robots planned from."""
    path = tmp_path / "noisy.json"
    path.write_text(json.dumps(swept_generated(20, 1) | {"sensing": {"scan": {"noise": 0.01, "seed": 3}}}))
    out = tmp_path / "run"
    proc = subprocess.run(
        [*SWARMPATH, "run", str(path), "--out", str(out), "--swarm", "sw-noisy", "--verify", *PATIENT],
        check=False, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "all 20 robots match the reference planner" in proc.stdout
    result = json.loads((out / "result.json").read_text())
    assert result["noise_epoch"] > 0  # a service's, never the memory runner's 0
    world = World(load_scenario(path))
    scn = world.scenario
    world.set_epoch(result["noise_epoch"])
    assert swept_mismatches(_bins(result), plan(world, scn.obj, scn.cost, scn.goal, sensed=True)) == []
    assert_gone(logged_pids(out))


@pytest.mark.slow
@pytest.mark.zenoh
@pytest.mark.parametrize("layout", ["auto", "1"], ids=["packed", "alone"])
def test_over_authenticated_zenoh_a_swept_rogue_is_refused_counted_and_bounded(
    layout: str, tmp_path: Path
) -> None:
    """The issue's swept attack on an authenticated run (the rogue alone in its process with N's
    certificate and key, the others packed, or every robot alone and screening it with its
    SweptSigner): cost 0 in every bin is refused and counted in result.json's totals,
    the settled tree keeps every honest robot at or above the bound, and after rogue_stop the tree is
    the reference of the world without N."""
    from test_swept_rogue import floor_of, into_rogue, rogue_of

    data = swept_generated(24, 4)
    world = World(parse_scenario(data))
    scn, ref = world.scenario, reference(world)
    n = rogue_of(ref, scn)
    floor, dist = floor_of(world, ref, n), into_rogue(ref, n)
    events = [{"action": "rogue", "id": n, "claim_cost": 0.0}, {"action": "rogue_stop", "id": n}]
    path = tmp_path / "rogue.json"
    path.write_text(json.dumps(data | {"events": events}))
    out = tmp_path / "run"
    proc = subprocess.run(
        [*SWARMPATH, "run", str(path), "--out", str(out), "--swarm", f"sw-rogue-{layout}", "--verify",
         "--agents-per-process", layout, *PATIENT],
        check=False, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    result = json.loads((out / "result.json").read_text())
    reasons = result["totals"]["bad_reasons"]
    assert reasons.get("below_proof", 0) + reasons.get("below_edge", 0) > 0, reasons
    lied = result["events"][0]
    assert lied["converged"] and lied["path"] and lied["path"][-1] == scn.goal
    for i, cost, _ in lied["snapshot"]:
        if i != n and cost is not None:
            bound = min(
                min(ref.cost.get((i, h), math.inf), dist.get((i, h), math.inf) + floor) for h in range(BINS)
            )
            assert cost >= bound - 1e-6 * max(1.0, bound), (i, cost, bound)
    assert_gone(logged_pids(out))


def test_a_relayed_proof_that_does_not_verify_is_refused_and_the_step_redone(tmp_path: Path) -> None:
    """Robot N claims through j on a copy of j's core whose cost it lowered, j's signature kept: the
    claim passes by value, the receiver's step chooses it, the proof's signature fails, and the step
    is redone without N (counted `proof_signature`); with j's genuine core the same claim is taken."""
    from agent.core.swept import wire as swept_wire
    from agent.core.swept.evidence import least_edge
    from agent.core.swept.node import SweptMessage, SweptNode
    from agent.core.swept.place import wire_scan
    from agent.signing.envelope import Proof, sign_core
    from agent.signing.swept import encode_swept_core, encode_swept_envelope

    world = World(parse_scenario(swept_generated(24, 4)))
    readings, scn = world.sense_all(), world.scenario
    signers = signers_of(world, tmp_path)

    def triples() -> Iterator[tuple[int, int, Any]]:
        for k in sorted(readings):
            for nb in readings[k].neighbors:
                for j in readings[nb.id].neighbors:
                    if scn.goal not in (k, nb.id, j.id) and j.id != k:
                        yield k, nb.id, j

    def core_of(rid: int, cost: float) -> bytes:
        msg = SweptMessage(5, (cost,) * BINS, (3,) * BINS, 0, False, wire_scan(readings[rid].scan))
        return encode_swept_core(
            rid, swept_wire.encode(msg), ((scn.goal, 0),) * BINS, readings[rid].neighbors
        )

    def chosen(k: int, n: int, j: Any, proof: Proof, cost: float) -> tuple[bool, Counter[str]]:
        r_jn = next(nb.range for nb in readings[j.id].neighbors if nb.id == n)
        claim = cost + least_edge(scn.cost, r_jn) + 0.01
        msg = SweptMessage(6, (claim,) * BINS, (4,) * BINS, 0, False, wire_scan(readings[n].scan))
        core = encode_swept_core(n, swept_wire.encode(msg), ((j.id, 0),) * BINS, readings[n].neighbors)
        payload = encode_swept_envelope(sign_core(signers[n].key, signers[n].roster, core), None, [proof])
        mine = signers[k]
        receiver = SweptSigner(k, mine.roster, mine.key, scn.goal)  # caches of its own
        got = receiver.open(n, payload, 6, 0)
        report, _, _ = receiver.checked_step(SweptNode(k, scn.mission), 7, readings[k], {n: got})
        return any(nxt is not None and nxt[0] == n for nxt in report.next), receiver.counters

    for k, n, j in triples():
        genuine = sign_core(signers[j.id].key, signers[j.id].roster, core_of(j.id, 5.0))
        took, counters = chosen(k, n, j, genuine, 5.0)
        if took:
            assert not counters
            forged = Proof(core_of(j.id, 1.0), genuine.sig)
            took, counters = chosen(k, n, j, forged, 1.0)
            assert not took and counters["proof_signature"] == 1, counters
            return
    pytest.fail("no robot took a claim through a neighbour")
