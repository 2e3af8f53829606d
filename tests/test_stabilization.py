"""Self-stabilization in the in-memory swarm: doors, robot loss and arrival, lossy links, corrupted state."""

from __future__ import annotations

import random

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from memory_views import inbox_of, nodes_of
from worlds import random_scenario

from agent.core.routes import Feasibility, Rule
from agent.core.types import StateMessage
from deploy.launch.memory.paper import MemorySwarm
from sim_world.events import AddRobots, CloseDoor, Event, OpenDoor, RemoveRobots, SetLoss
from sim_world.reference.paper import compare, plan
from sim_world.result import build_result
from sim_world.scenario import load_scenario, parse_scenario
from sim_world.world import World


def check_against_reference(swarm: MemorySwarm) -> int:
    world, scn = swarm.world, swarm.world.scenario
    ref = plan(world, scn.obj, scn.cost, scn.goal)
    res = build_result(
        world, swarm.reports, converged=True, rounds=0, messages=0, bytes_sent=0, wall_s=0, transport="memory"
    )
    assert compare(res, ref) == []
    return ref.hop_depth


def settle_after(swarm: MemorySwarm, *events: Event) -> int:
    """Fire the events, settle, check every robot; returns the rounds the swarm took to settle."""
    before = check_against_reference(swarm)  # settled: the tree the events break
    for ev in events:
        swarm.fire(ev)
    fired = swarm.round + 1
    converged, last_change, _ = swarm.run_until_settled(max_rounds=400)
    assert converged
    depth = check_against_reference(swarm)
    rounds = last_change - fired + 1
    # One request to the goal and the fresh seq back take about 2 x depth; a route refused under the
    # fresh seq can ask once more (hypothesis found 27 rounds at depth 10 after removing a fifth). The
    # stale routes wash out along the old tree, which can be much deeper than the new one when the
    # events cut most robots off (seed 6266: depth 12 before, 3 after, 15 rounds).
    longest = max(before, depth)
    assert rounds <= 3 * longest + 5, f"{rounds} rounds to reconverge, tree depth {before} -> {depth}"
    return rounds


def settled_swarm(scn, rule=Rule.FEASIBLE) -> MemorySwarm:
    swarm = MemorySwarm(World(scn), scn.mission, rule)
    assert swarm.run_until_settled(max_rounds=400)[0]
    check_against_reference(swarm)
    return swarm


def test_fig8_door_closes_the_path_moves_to_the_other_door_and_back():
    scn = load_scenario("fig8_doors")
    swarm = settled_swarm(scn)
    through_upper, _ = swarm.path_now()
    settle_after(swarm, CloseDoor("upper"))
    through_lower, cost_lower = swarm.path_now()
    assert through_lower and cost_lower > swarm.reports[scn.start].cost - 1e-9
    assert set(through_lower) != set(through_upper)
    settle_after(swarm, OpenDoor("upper"))
    assert swarm.path_now()[0] == through_upper


def test_a_room_cut_off_becomes_unreachable_instead_of_counting():
    swarm = settled_swarm(load_scenario("fig8_doors"))
    settle_after(swarm, CloseDoor("upper"), CloseDoor("lower"))
    assert swarm.reports[swarm.world.scenario.start].cost is None


def test_the_plain_rule_counts_to_infinity_where_the_feasible_one_does_not():
    swarm = settled_swarm(load_scenario("fig8_doors"), Rule.PLAIN)
    swarm.fire(CloseDoor("upper"))
    swarm.fire(CloseDoor("lower"))
    converged, _, _ = swarm.run_until_settled(max_rounds=60)
    assert not converged and swarm.reports[swarm.world.scenario.start].cost is not None


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), alpha=st.sampled_from([0.0, 1.0, 3.0]))
@example(seed=6266, alpha=1.0)  # most of the swarm cut off: the old tree far deeper than the new
def test_removing_a_fifth_of_the_robots(seed, alpha):
    scn = parse_scenario(random_scenario(seed, 150, alpha, 0.3, "euclidean", False))
    swarm = settled_swarm(scn)
    rng = random.Random(seed)
    dead = rng.sample([i for i in range(150) if i != scn.goal], 30)
    settle_after(swarm, RemoveRobots(dead))


def test_arriving_robots_are_integrated():
    scn = load_scenario("fig6_complex")
    swarm = settled_swarm(scn)
    rng = random.Random(3)
    xmin, ymin, xmax, ymax = scn.bounds
    new = [[rng.uniform(xmin + 0.1, xmax - 0.1), rng.uniform(ymin + 0.1, ymax - 0.1), 0.0] for _ in range(30)]
    settle_after(swarm, AddRobots(new))
    assert len(swarm.reports) == len(scn.robots) + 30


@pytest.mark.parametrize("loss", [0.2, 0.5])
def test_lossy_links_still_reach_the_exact_optimum(loss):
    scn = load_scenario("fig6_complex")
    swarm = MemorySwarm(World(scn), scn.mission, seed=11)
    swarm.fire(SetLoss(loss))
    assert swarm.run_until_settled(max_rounds=400, quiet_rounds=8)[0]
    check_against_reference(swarm)
    swarm.fire(RemoveRobots((5, 6, 7)))
    assert swarm.run_until_settled(max_rounds=400, quiet_rounds=8)[0]
    check_against_reference(swarm)


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000))
def test_corrupted_state_washes_out(seed):
    """Whatever the nodes believe and whatever is in flight, the swarm ends at the true tree."""
    scn = load_scenario("fig9_arena")
    swarm = settled_swarm(scn)
    rng = random.Random(seed)
    for node in nodes_of(swarm).values():
        node.seq = rng.randrange(-20, 60)
        node.fd = rng.choice(
            [None, Feasibility(rng.randrange(-20, 60), rng.uniform(0, 5), rng.randrange(30))]
        )
    for i, msg in list(inbox_of(swarm).items()):
        cost = None if msg.cost is None or rng.random() < 0.3 else rng.uniform(0, 20)
        inbox_of(swarm)[i] = StateMessage(
            msg.round,
            msg.cls,
            cost,
            msg.theta_d,
            rng.randrange(40),
            rng.randrange(-20, 60),
            rng.random() < 0.3,
        )
    swarm._dirty = set(nodes_of(swarm))
    assert swarm.run_until_settled(max_rounds=600)[0]
    check_against_reference(swarm)


def test_idle_rounds_up_to_an_events_round_are_counted_not_run_and_match_stepping():
    import time

    from deploy.launch.memory.lockstep import run_memory

    scn = load_scenario("fig8_doors")
    stepped, jumped = MemorySwarm(World(scn), scn.mission), MemorySwarm(World(scn), scn.mission)
    trace = [stepped.step() for _ in range(300)]  # from the start: planning, then idle rounds
    assert jumped.advance_to(299) == trace
    assert (stepped.round, stepped.messages, stepped.bytes_sent) == (
        jumped.round,
        jumped.messages,
        jumped.bytes_sent,
    )
    assert stepped.reports == jumped.reports and inbox_of(stepped) == inbox_of(jumped)
    settled = [swarm.run_until_settled(max_rounds=400)[:2] for swarm in (stepped, jumped)]
    for swarm in (stepped, jumped):  # and both go on alike after an event
        swarm.fire(CloseDoor("upper"))
        settled.append(swarm.run_until_settled(max_rounds=400)[:2])
    assert settled[0] == settled[1] and settled[2] == settled[3] and settled[2][0]
    assert stepped.reports == jumped.reports and stepped.bytes_sent == jumped.bytes_sent

    t0 = time.perf_counter()
    far = run_memory(World(scn), scn.mission, events=(CloseDoor("upper", round=10_000),))
    assert time.perf_counter() - t0 < 2.0  # stepping every round takes seconds
    assert far.events[0]["fired_round"] == 10_000 and far.converged
