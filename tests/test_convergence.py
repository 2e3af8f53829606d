"""The convergence judge (sim_world/convergence.py) on synthetic reports, the one Dijkstra
(sim_world/graph.py), and the judge's groups of robots (sim_world/links.py) against the graph's."""

from __future__ import annotations

import itertools
from typing import NamedTuple

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_world.convergence import QUIET_ROUNDS, Baseline, blockers, converged, quiet, settled
from sim_world.graph import connected_components, dijkstra
from sim_world.scenario import parse_scenario
from sim_world.world import World


class Rep(NamedTuple):
    round: int
    changed: int
    sense_version: int | None = None


def test_quiet_counts_the_rounds_past_the_last_change():
    assert QUIET_ROUNDS == 3
    assert not quiet(12, 10)
    assert quiet(13, 10)
    assert quiet(18, 10, rounds=8) and not quiet(17, 10, rounds=8)


def test_settled_needs_every_live_robot_quiet_past_the_last_change_of_any():
    reps = {1: Rep(20, 5), 2: Rep(20, 17), 3: Rep(19, 2)}
    assert settled(reps, [1, 2, 3]) == (False, 17)  # robot 3 is one round short of 17 + 3
    reps[3] = Rep(20, 2)
    assert settled(reps, [1, 2, 3]) == (True, 17)
    assert settled(reps, [1, 2]) == (True, 17)
    assert settled(reps, [1, 2, 3, 4]) == (False, 0)  # robot 4 has not reported
    assert settled(reps, []) == (False, 0)
    assert settled(reps, {1, 2, 3}, rounds=4) == (False, 17)


def test_converged_needs_a_report_from_every_live_robot_and_someone_live():
    assert not converged({}, [], {})
    assert not converged({1: Rep(10, 0)}, [[1, 2]], {})
    assert converged({1: Rep(10, 0), 2: Rep(10, 0)}, [[1, 2]], {})


def test_converged_counts_rounds_per_connected_group():
    # a robot that arrived alone keeps its own round numbers: its 4 is quiet past its own change 0,
    # though the other group changed at round 30
    reps = {1: Rep(40, 30), 2: Rep(40, 30), 3: Rep(4, 0)}
    assert converged(reps, [[1, 2], [3]], {})
    assert not converged(reps, [[1, 2, 3]], {})  # one group: robot 3 is far from 30 + 3


def test_since_holds_back_a_group_that_reached_it_and_spares_one_that_did_not():
    reps = {1: Rep(52, 10), 2: Rep(52, 10), 3: Rep(8, 0)}
    groups = [[1, 2], [3]]
    assert not converged(reps, groups, {}, since=50)  # 52 < 50 + 3: the event is too recent
    reps = {1: Rep(53, 10), 2: Rep(53, 10), 3: Rep(8, 0)}
    assert converged(reps, groups, {}, since=50)  # group [3] never reached round 50: since ignored
    assert not converged({1: Rep(53, 10), 2: Rep(49, 10)}, [[1, 2]], {}, since=50)  # 2 lags behind


def test_converged_wants_each_report_on_the_current_reading():
    reps = {1: Rep(10, 0, 4), 2: Rep(10, 0, None)}
    assert converged(reps, [[1, 2]], {1: 4})
    assert not converged(reps, [[1, 2]], {1: 5})  # robot 1 still on version 4
    assert not converged(reps, [[1, 2]], {})  # the world knows no reading for robot 1
    # None: the reading did not come from the world service, nothing to compare


def test_blockers_name_each_robot_that_holds_the_swarm_back():
    reps = {1: Rep(10, 8), 2: Rep(20, 8, 3), 3: Rep(20, 2, 1)}
    why = blockers(reps, [1, 2, 3, 4], {2: 3, 3: 2}, since=0)
    assert why == [
        "robot 1: round 10 < 8 + 3",
        "robot 3: reading version 1, world 2",
        "robot 4: no report",
    ]
    assert blockers(reps, [2], {2: 3}, since=18) == ["robot 2: round 20 < 18 + 3"]
    assert blockers(reps, [2], {2: 3}) == []


def test_baseline_waits_for_the_count_and_then_2_quiet_periods():
    b = Baseline(alive=2)
    reps = {1: Rep(10, 0), 2: Rep(10, 0), 3: Rep(10, 0)}
    b.update([1, 2, 3], reps)
    assert not b.passed(reps)  # three live, not two
    b.update([1, 2], reps)
    assert b.start == {1: 10, 2: 10}
    reps = {1: Rep(15, 0), 2: Rep(16, 0)}
    b.update([1, 2], reps)
    assert not b.passed(reps)  # 15 < 10 + 2 * 3
    reps = {1: Rep(16, 0), 2: Rep(16, 0)}
    b.update([1, 2], reps)
    assert b.passed(reps)
    b.update([1], reps)  # the count changes: start again
    assert b.start is None and not b.passed(reps)
    b.update([1, 3], {**reps, 3: Rep(40, 0)})
    assert b.start == {1: 16, 3: 40}  # other robots, a new baseline


def test_baseline_does_not_take_a_first_report_after_a_heal_as_quiet():
    # Right after a partition heals, robot 2 had no report when the count was reached: its first
    # one can still show the state from before, so its baseline is that first report's round.
    b = Baseline(alive=2)
    b.update([1, 2], {1: Rep(30, 0)})
    assert b.start == {1: 30, 2: None}
    reps = {1: Rep(40, 0), 2: Rep(90, 0)}  # robot 2's own round numbers are far ahead
    b.update([1, 2], reps)
    assert b.start == {1: 30, 2: 90}
    assert not b.passed(reps)
    reps = {1: Rep(40, 0), 2: Rep(96, 0)}
    b.update([1, 2], reps)
    assert b.passed(reps)
    assert b.start == {1: 30, 2: 90}  # a baseline, once taken, stays


# --- graph -------------------------------------------------------------------------------------------


def test_dijkstra_prefers_fewer_hops_among_equal_costs_then_the_lower_id():
    # 0 -> 1 -> 3 costs 2 over 2 hops; 0 -> 2 -> 4 -> 3 costs 2 over 3 hops; 0 -> 5 -> 3 costs 2 as well
    edges = {(0, 1): 1.0, (1, 3): 1.0, (0, 2): 0.5, (2, 4): 0.5, (4, 3): 1.0, (0, 5): 1.0, (5, 3): 1.0}
    adj: dict[int, list[int]] = {}
    for u, v in edges:
        adj.setdefault(u, []).append(v)
        adj.setdefault(v, [])
    dist, hops = dijkstra(0, adj.__getitem__, lambda u, v: edges.get((u, v)))
    assert dist == {0: 0.0, 1: 1.0, 2: 0.5, 3: 2.0, 4: 1.0, 5: 1.0}
    assert hops[3] == 2 and hops[4] == 2


def test_dijkstra_skips_hidden_edges_and_stops_at_the_target():
    adj = {0: [1, 2], 1: [0, 2], 2: [0, 1]}
    dist, _ = dijkstra(0, adj.__getitem__, lambda u, v: None if {u, v} == {0, 2} else 1.0)
    assert dist == {0: 0.0, 1: 1.0, 2: 2.0}
    dist, _ = dijkstra(0, adj.__getitem__, lambda u, v: 1.0, target=1)
    assert dist == {0: 0.0, 1: 1.0}  # robot 2, as far, was never settled
    assert dijkstra(0, adj.__getitem__, lambda u, v: None) == ({0: 0.0}, {0: 0})


def test_connected_components_of_the_live_robots_only():
    nbrs = {1: (2,), 2: (1, 3), 3: (2, 4), 4: (3,), 5: ()}
    assert connected_components([1, 2, 4, 5], nbrs) == [[1, 2], [4], [5]]  # 3 is not live
    assert connected_components([], nbrs) == []


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(0, 40),
    r=st.floats(0.5, 4.0),
    seed=st.integers(0, 2**31),
    gone=st.lists(st.integers(0, 45), max_size=10),
)
def test_the_links_groups_are_connected_components_of_the_live_robots(n, r, seed, gone):
    """Links.groups (the judge's, over columns) against connected_components, its specification: the
    same groups on random worlds, robots not live (or not in the world) left out or alone."""
    rng = np.random.default_rng(seed)
    robots = [[float(x), float(y), 0.0] for x, y in rng.uniform(0.5, 9.5, (n, 2))]
    world = World(parse_scenario({
        "name": "groups", "bounds": [0, 0, 10, 10], "comm_range": r, "goal": 0, "start": 0,
        "object": {"length": 0.2, "width": 0.1}, "obstacles": [[[4, 4], [6, 4], [6, 6], [4, 6]]],
        "robots": robots or [[1.0, 1.0, 0.0]],
    }))  # fmt: skip
    live = sorted(set(world.robot_ids()) - set(gone) | {i for i in gone if i >= n + 1})
    ids, sizes = world.links().groups(np.array(live, np.int64))
    starts = np.concatenate([[0], np.cumsum(sizes)]).tolist()
    fast = {frozenset(ids[a:b].tolist()) for a, b in itertools.pairwise(starts)}
    spec = {frozenset(g) for g in connected_components(live, world.neighbors())}
    assert fast == spec and sum(sizes) == len(live)
