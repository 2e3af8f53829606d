"""The adversary in memory: rogue and rogue_stop events, the claim rule at every receiver, snapshots.

The guarantee of docs/security.md, on generated worlds: while a rogue robot N lies, every honest
robot's cost stays at or above its reference cost (the world with N honest) minus the costliest edge
out of N; once it has left (and N with it), the tree is the reference of the world without N within
2 x depth + 5 rounds. And the claim rule changes nothing where nobody lies.
"""

from __future__ import annotations

import asyncio
import math
import random
from collections import Counter
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pytest
from worlds import random_scenario

from agent.core.adversary import CYCLE, REFUSED_AS, Move, move
from agent.core.routes import Rule
from agent.run.agent import AgentConfig
from agent.run.liar import Liar
from agent.run.memnet import MemoryBus
from agent.signing.material import Roster, SigningKey, write_signing_material
from agent.signing.signers import LoneSigner
from deploy.launch.memory.asyncmem import run_async_memory
from deploy.launch.memory.lockstep import run_memory
from deploy.launch.memory.paper import MemorySwarm
from sim_world.events import (
    CloseDoor,
    Event,
    OpenDoor,
    RemoveRobots,
    Rogue,
    RogueStop,
    SetLoss,
    event_from_json,
    event_from_record,
)
from sim_world.generated_worlds import generated_with_path
from sim_world.local_sensors import WorldSensors
from sim_world.reference.paper import Reference, plan
from sim_world.scenario import Scenario, parse_scenario
from sim_world.world import World

LIE_ROUNDS = 40  # rounds the rogue lies for, several of the liar's cycles


def reference(world: World) -> Reference:
    scn = world.scenario
    return plan(world, scn.obj, scn.cost, scn.goal)


def rogue_of(ref: Reference, scn: Scenario) -> int:
    """The robot with the most robots routed through it (neither the goal nor the start)."""
    below = Counter(r.next_hop for r in ref.robots.values() if r.next_hop is not None)
    return max((i for i in below if i not in (scn.goal, scn.start)), key=lambda i: (below[i], -i))


def strongest_lie(ref: Reference, n: int) -> float:
    """The lowest cost the claim rule lets N claim: its cheapest neighbour's."""
    return min(c for j in ref.robots[n].neighbors if (c := ref.robots[j].cost) is not None)


def costliest_edge_out(ref: Reference, n: int) -> float:
    return max(w for (u, _), w in ref.edge_costs.items() if u == n)


def tree_is(swarm: MemorySwarm, ref: Reference) -> bool:
    reports = swarm.reports
    if set(reports) != set(ref.robots):
        return False
    for i, truth in ref.robots.items():
        cost = reports[i].cost
        if (cost is None) != (truth.cost is None):
            return False
        if truth.cost is not None and not math.isclose(cost, truth.cost, rel_tol=1e-6, abs_tol=1e-9):  # type: ignore[arg-type]
            return False
        if truth.cost is not None and not ref.argmin_ok(i, reports[i].next_hop):
            return False
    return True


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5])
@pytest.mark.parametrize("lie", ["strongest", "zero", "truth"])
def test_a_rogue_pulls_no_honest_robot_below_one_edge_and_the_tree_heals(seed: int, lie: str) -> None:
    scn = parse_scenario(generated_with_path(150, seed=seed))
    world = World(scn)
    ref = reference(world)
    n = rogue_of(ref, scn)
    claim = {"strongest": strongest_lie(ref, n), "zero": 0.0, "truth": ref.robots[n].cost}[lie]
    assert claim is not None
    slack = costliest_edge_out(ref, n)
    swarm = MemorySwarm(world, scn.mission, checked=True)
    converged, _, _ = swarm.run_until_settled(max_rounds=400)
    assert converged and tree_is(swarm, ref)

    swarm.fire(Rogue(n, claim))
    pulled = False
    for _ in range(LIE_ROUNDS):
        swarm.step()
        for i, r in swarm.reports.items():
            if i == n or r.cost is None:
                continue
            floor = ref.robots[i].cost
            assert floor is not None
            assert r.cost >= floor - slack - 1e-9 * max(1.0, floor), (i, r.cost, floor, slack)
            pulled |= r.next_hop == n and r.cost < floor * (1 - 1e-9)
    if lie == "strongest":
        assert pulled  # the lie is admitted, and it does draw robots: the bound is what holds them
    refused = swarm.refused
    assert refused["seq_token"] > 0 and refused["stale"] > 0 and refused["signer"] > 0
    assert (refused["below_proof"] > 0) == (lie == "zero")

    swarm.fire(RogueStop(n))
    assert n not in world.robot_ids()
    healed = reference(world)
    bound = 2 * healed.hop_depth + 5
    for _ in range(bound):
        swarm.step()
        if tree_is(swarm, healed):
            break
    else:
        pytest.fail(f"the tree without robot {n} is not the reference after {bound} rounds")


def _random_case(seed: int) -> tuple[Scenario, list[Event]]:
    rng = random.Random(seed)
    data = random_scenario(
        seed,
        rng.randint(5, 30),
        alpha=rng.choice([0.0, 0.5, 1.0]),
        torque=rng.choice([0.0, 1.0]),
        metric=rng.choice(["euclidean", "hops"]),
        door_closed=rng.random() < 0.5,
    )
    scn = parse_scenario(data)
    events: list[Event] = []
    for _ in range(4):
        kind = rng.choice(["door", "loss", "remove"])
        if kind == "door":
            events.append(CloseDoor("d") if rng.random() < 0.5 else OpenDoor("d"))
        elif kind == "loss":
            events.append(SetLoss(rng.choice([0.0, 0.2, 0.5])))
        else:
            others = [i for i in range(len(scn.robots)) if i != scn.goal]
            events.append(RemoveRobots((rng.choice(others),)))
    return scn, events


@pytest.mark.parametrize("seed", range(12))
def test_the_claim_rule_changes_nothing_where_nobody_lies(seed: int) -> None:
    scn, events = _random_case(seed)
    rule = Rule.PLAIN if seed % 4 == 3 else Rule.FEASIBLE
    plain = MemorySwarm(World(scn), scn.mission, rule, seed=seed)
    checked = MemorySwarm(World(scn), scn.mission, rule, seed=seed, checked=True)
    for k in range(len(events) + 1):
        for _ in range(60):
            assert plain.step() == checked.step()
            assert plain.reports == checked.reports
            assert (plain.messages, plain.bytes_sent) == (checked.messages, checked.bytes_sent)
        if k < len(events):
            plain.fire(events[k])
            checked.fire(events[k])
    assert checked.refused == Counter()


def test_run_memory_records_a_snapshot_per_event_and_the_rogue_leaves() -> None:
    data = generated_with_path(80, seed=6)
    scn = parse_scenario(data)
    ref = reference(World(scn))
    n = rogue_of(ref, scn)
    data["events"] = [
        {"action": "rogue", "id": n, "claim_cost": strongest_lie(ref, n)},
        {"action": "rogue_stop", "id": n},
    ]
    scn = parse_scenario(data)
    world = World(scn)
    out = run_memory(world, scn.mission, events=scn.events)
    assert out.converged
    lied, left = out.events
    assert [row[0] for row in lied["snapshot"]] == sorted(ref.robots)
    assert [row[0] for row in left["snapshot"]] == sorted(set(ref.robots) - {n})
    final = {i: (r.cost, r.next_hop) for i, r in out.reports.items()}
    assert left["snapshot"] == [[i, *final[i]] for i in sorted(final)]
    healed = reference(world)
    for i, cost, nxt in left["snapshot"]:
        assert cost == pytest.approx(healed.robots[i].cost) and healed.argmin_ok(i, nxt)
    assert event_from_record(lied) == scn.events[0]
    result = out.result(world)
    assert [e["action"] for e in result["events"]] == ["rogue", "rogue_stop"]


def test_rogue_events_in_a_scenario_file() -> None:
    rogue = event_from_json({"action": "rogue", "id": 4, "claim_cost": 1, "round": 9})
    assert rogue == Rogue(4, 1.0, round=9) and rogue.to_json() == {
        "action": "rogue",
        "id": 4,
        "claim_cost": 1.0,
        "round": 9,
    }
    assert rogue.ops() == () and "robot 4" in rogue.describe()
    stop = event_from_json({"action": "rogue_stop", "id": 4})
    assert stop.ops() == ({"op": "remove", "id": 4},) and stop.to_json() == {"action": "rogue_stop", "id": 4}
    data = random_scenario(0, 6, 1.0, 0.0, "euclidean", False)
    for bad, why in [
        ({"action": "rogue", "id": 0, "claim_cost": 1.0}, "the goal"),
        ({"action": "rogue", "id": 2, "claim_cost": -1.0}, "claim_cost"),
        ({"action": "rogue", "id": 2, "claim_cost": 1e300}, "claim_cost"),
        ({"action": "rogue", "id": -2, "claim_cost": 1.0}, "robot id >= 0"),
        ({"action": "rogue", "id": 2}, "claim_cost"),
        ({"action": "rogue_stop", "id": 2, "cost": 1}, "unknown field"),
    ]:
        with pytest.raises(ValueError, match=why):
            parse_scenario({**data, "events": [bad]})


def _signers(world: World, tmp_path: Path) -> dict[int, LoneSigner]:
    ids = world.robot_ids()
    roster = Roster.load(write_signing_material(tmp_path, [(f"robot-{i}", [i]) for i in ids], "mem"))
    goal = world.scenario.goal
    return {i: LoneSigner(i, roster, SigningKey.load(tmp_path / f"robot-{i}.sign"), goal) for i in ids}


def test_a_move_the_real_liar_cannot_make_yet_leaves_a_claim_and_is_tried_again(
    tmp_path: Path, capsys
) -> None:
    """agent/run/liar.py's bookkeeping: its cycle goes on once a move is made (or after a cycle's length
    of rounds it could not be), and the first of each refused move is a line on stderr (what the tests
    over Zenoh read)."""
    world = World(parse_scenario(generated_with_path(12, seed=1)))
    n = next(i for i in world.robot_ids() if i != world.scenario.goal)
    liar = Liar(
        n, world.scenario.mission, MemoryBus().transport(n), WorldSensors(world, n), AgentConfig(),
        signer=_signers(world, tmp_path)[n], claim_cost=1.0,
    )  # fmt: skip
    assert move(0) is Move.CLAIM and move(1) is Move.REPLAY_OTHER
    liar.liar.said = Move.CLAIM
    liar._said(Move.CLAIM, 0)
    liar._said(Move.REPLAY_OTHER, 1)  # it held no neighbour's envelope: it claimed
    assert liar.rounds_lied == 1 and liar.made == Counter({Move.CLAIM: 2})
    assert "made" not in capsys.readouterr().err
    liar.liar.said = Move.REPLAY_OTHER
    liar._said(Move.REPLAY_OTHER, 2)  # tried again, and made
    assert liar.rounds_lied == 2 and liar.made[Move.REPLAY_OTHER] == 1
    assert f"liar: robot {n} made replay_other in round 2" in capsys.readouterr().err
    liar.liar.said = Move.CLAIM
    liar._said(Move.CLAIM, 3)
    for rnd in range(4, 4 + len(CYCLE)):  # a move it never can make holds up the cycle for so long
        assert liar.rounds_lied == 3
        liar._said(move(3), rnd)
    assert liar.rounds_lied == 4 and liar.made[move(3)] == 0


def test_the_real_liar_makes_every_move_and_its_neighbours_refuse_each_put_of_it(tmp_path: Path) -> None:
    """The real agents and their signed wire in memory: the liar makes every move of its cycle, and
    every neighbour refuses each refused move, counted by the reason the adversary names."""
    world = World(parse_scenario(generated_with_path(24, seed=3)))
    ref = reference(world)
    n = rogue_of(ref, world.scenario)
    nbrs = ref.robots[n].neighbors
    refused = {m for m in CYCLE if m is not Move.CLAIM}

    def made_all(agents: Mapping[int, Any]) -> bool:
        liar = agents[n]
        return all(liar.made[m] >= 2 for m in refused)  # each twice: the first is a cycle behind, heard

    out = asyncio.run(
        run_async_memory(
            world, world.scenario.mission, max_wait=20, signers=_signers(world, tmp_path),
            liars={n: strongest_lie(ref, n)}, until=made_all,
        )
    )  # fmt: skip
    assert made_all(out.agents), out.agents[n].made
    for u in nbrs:
        a = out.agents[u]
        counted = a.bad | Counter(stale=a.sync.counters["stale"])  # a stale round is the synchronizer's
        assert all(counted[REFUSED_AS[m]] > 0 for m in refused), (u, counted)
