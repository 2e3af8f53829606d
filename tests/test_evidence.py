"""The claim rule (agent/core/paper/evidence.py): every rule refuses its forgery, and honest claims always pass."""

from __future__ import annotations

import random

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from worlds import random_scenario

from agent.core.paper.evidence import PROOF_WINDOW, Advert, check_claim, refused
from agent.core.paper.node import BellmanFordNode
from agent.core.paper.wire import MAX_HOPS
from agent.core.types import SafetyClass, StateMessage
from sim_world.scenario import parse_scenario
from sim_world.world import World

S = SafetyClass.S
GOAL = 0


def _proof(cost: float | None = 2.0, rnd: int = 9, seq: int = 3, hops: int = 4) -> Advert:
    return Advert(7, StateMessage(rnd, S, cost, hops=hops, seq=seq), 5, frozenset({1, 2}))


def _claim(
    cost: float | None = 2.5, rnd: int = 10, seq: int = 3, hops: int = 5, next_hop: int | None = 7
) -> Advert:
    return Advert(1, StateMessage(rnd, S, cost, hops=hops, seq=seq), next_hop, frozenset({7}))


def test_an_honest_claim_passes():
    assert check_claim(_claim(), _proof(), GOAL) is None
    assert check_claim(_claim(cost=2.0), _proof(), GOAL) is None  # a zero-cost edge
    assert check_claim(_claim(rnd=9 + PROOF_WINDOW), _proof(), GOAL) is None  # the oldest proof taken
    assert check_claim(_claim(rnd=9), _proof(), GOAL) is None  # a proof of the claim's own round
    # a next hop that ran ahead: the synchronizer hands over its oldest later message
    assert check_claim(_claim(rnd=9 - PROOF_WINDOW), _proof(), GOAL) is None


def test_no_cost_claims_nothing():
    assert check_claim(_claim(cost=None, next_hop=None), None, GOAL) is None


def test_the_goal_claims_zero_with_no_hops_and_no_next_hop():
    goal = Advert(GOAL, StateMessage(3, S, 0.0), None, frozenset({1}))
    assert check_claim(goal, None, GOAL) is None
    assert check_claim(goal._replace(msg=goal.msg._replace(cost=0.5)), None, GOAL) == "goal_claim"
    assert check_claim(goal._replace(msg=goal.msg._replace(hops=1)), None, GOAL) == "goal_claim"
    assert check_claim(goal._replace(next_hop=4), None, GOAL) == "goal_claim"


@pytest.mark.parametrize(
    ("claim", "proof", "reason"),
    [
        (_claim(next_hop=None), _proof(), "no_next_hop"),
        (_claim(), None, "no_proof"),
        (_claim(next_hop=8), _proof(), "proof_sender"),  # a proof of someone else than the next hop
        (_claim()._replace(sender=3), _proof(), "not_heard"),  # a robot two hops away relayed
        (_claim(rnd=10 + PROOF_WINDOW), _proof(), "proof_round"),  # a replayed old proof
        (_claim(rnd=8 - PROOF_WINDOW), _proof(), "proof_round"),  # a proof from past the window ahead
        (_claim(), _proof(cost=None), "proof_no_cost"),
        (_claim(seq=4), _proof(), "proof_seq"),  # a seq the next hop does not have
        (_claim(seq=2), _proof(), "proof_seq"),
        (_claim(cost=1.9), _proof(), "below_proof"),  # the lie: cheaper than its next hop
        (_claim(hops=4), _proof(), "hops"),
        (_claim(hops=6), _proof(), "hops"),
    ],
)
def test_each_forgery_is_refused(claim: Advert, proof: Advert | None, reason: str):
    assert check_claim(claim, proof, GOAL) == reason


def test_hops_saturate_like_the_wire():
    proof = _proof(hops=MAX_HOPS)
    assert check_claim(_claim(hops=MAX_HOPS), proof, GOAL) is None


def test_a_refused_claim_offers_no_route_but_keeps_the_rest():
    msg = StateMessage(4, SafetyClass.SM, 3.0, 1.2, hops=5, seq=9, request=True)
    assert refused(msg) == StateMessage(4, SafetyClass.SM, None, 1.2, hops=0, seq=9, request=True)


def _lock_step(world: World, rounds: int, rng: random.Random) -> int:
    """Run the nodes in lock step (each on its neighbours' previous messages), removing a robot now and
    then so that seqs move; check every claim against its next hop's advert. Returns claims checked."""
    goal = world.scenario.goal
    mission = world.scenario.mission
    nodes = {i: BellmanFordNode(i, mission) for i in world.robot_ids()}
    said: dict[int, tuple[StateMessage, int | None, frozenset[int]]] = {}
    checked = 0
    for r in range(rounds):
        if r in (rounds // 3, 2 * rounds // 3):
            victims = [i for i in world.robot_ids() if i != goal]
            gone = rng.choice(victims)
            world.remove_robot(gone)
            del nodes[gone]
        readings = world.sense_all()
        now: dict[int, tuple[StateMessage, int | None, frozenset[int]]] = {}
        for i, node in nodes.items():
            reading = readings[i]
            ids = frozenset(nb.id for nb in reading.neighbors)
            inbox = {j: said[j][0] for j in ids if j in said}
            report, msg = node.step(r, reading, inbox)
            now[i] = (msg, report.next_hop, ids)
            if msg.cost is None:
                continue
            j = report.next_hop
            proof = None if j is None else Advert(j, *said[j])
            assert check_claim(Advert(i, msg, j, ids), proof, goal) is None, (r, i, msg, proof)
            checked += 1
        said = now
    return checked


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    alpha=st.sampled_from([0.0, 1.0, 3.0]),
    torque=st.sampled_from([0.0, 0.5]),
    metric=st.sampled_from(["euclidean", "hops"]),
)
def test_honest_robots_always_pass(seed: int, alpha: float, torque: float, metric: str):
    scn = parse_scenario(random_scenario(seed, 30, alpha, torque, metric, door_closed=seed % 2 == 0))
    _lock_step(World(scn), 20, random.Random(seed))  # some draws put the goal where it is U: no claims


def test_the_honest_property_checks_many_claims():
    scn = parse_scenario(random_scenario(7, 40, 1.0, 0.5, "euclidean", door_closed=False))
    assert _lock_step(World(scn), 30, random.Random(7)) > 300
