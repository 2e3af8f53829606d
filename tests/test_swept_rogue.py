"""The adversary in memory in the swept model: a rogue robot's claims per heading bin, checked by every
receiver with the swept claim rule (agent/core/swept/batch_evidence.py).

The bound of docs/security.md ("Swept claims"), round by round: while a rogue robot N lies, every
honest (robot, bin) state s keeps a cost of at least min(ref(s), D(s, N) + floor_N), ref being the
reference cost (the world with N honest), D(s, N) the cheapest way from s into any bin of N, and
floor_N the cheapest bin of N's neighbours plus the least edge to it (least_edge). The issue's attack
(cost 0 in every bin) is refused and counted, and the start's route still reaches the goal.
"""

from __future__ import annotations

import heapq
import math
from collections import Counter

import numpy as np
import pytest

from agent.core.adversary import REFUSED_AS, Move, move
from agent.core.swept.evidence import MAX_HOPS, SweptAdvert, check_bins, least_edge, screened
from agent.core.swept.node import SweptMessage, SweptNode, SweptReport
from agent.core.swept.place import BINS
from deploy.launch.memory.swept import SweptMemorySwarm
from sim_world.events import Rogue, RogueStop
from sim_world.generated_worlds import generated_with_path
from sim_world.reference.swept import SweptReference, follow_states, plan, swept_mismatches
from sim_world.scenario import Scenario, load_scenario, parse_scenario
from sim_world.world import World

LIE_ROUNDS = 30  # rounds the rogue lies for, several of the liar's cycles
SWEPT = {"alpha": 2.0, "force": 1.0, "torque": 1.0, "model": "swept"}
REL = 1e-6  # the swarm's costs equal the reference's within this (sim_world/reference/swept.py COST_REL)


def reference(world: World) -> SweptReference:
    scn = world.scenario
    return plan(world, scn.obj, scn.cost, scn.goal)


def rogue_of(ref: SweptReference, scn: Scenario) -> int:
    """The robot with the most states routed through it (neither the goal nor the start)."""
    below = Counter(nxt[0] for nxt in ref.next.values() if nxt is not None)
    return max((i for i in below if i not in (scn.goal, scn.start)), key=lambda i: (below[i], -i))


def floor_of(world: World, ref: SweptReference, n: int) -> float:
    """The lowest cost the claim rule lets N claim at any bin: a neighbour's bin plus the least edge."""
    poses, adjacency = world.poses(), world.neighbors()
    out = math.inf
    for j in adjacency[n]:
        if n not in adjacency[j]:
            continue
        d = math.dist(poses[n][:2], poses[j][:2])
        for h in range(BINS):
            c = ref.cost.get((j, h))
            if c is not None:
                out = min(out, c + least_edge(world.scenario.cost, d))
    return out


def into_rogue(ref: SweptReference, n: int) -> dict[tuple[int, int], float]:
    """D(s, N) for every state s that reaches a bin of N: Dijkstra backwards over the moves."""
    into: dict[tuple[int, int], list[tuple[tuple[int, int], float]]] = {}
    for (u, v), table in ref.moves.items():
        for h, row in enumerate(table):
            for h2, mv in enumerate(row):
                if mv is not None:
                    into.setdefault((v, h2), []).append(((u, h), mv.cost))
    dist: dict[tuple[int, int], float] = {}
    heap = [(0.0, (n, h)) for h in range(BINS)]
    while heap:
        d, s = heapq.heappop(heap)
        if s in dist:
            continue
        dist[s] = d
        for t, w in into.get(s, ()):
            if t not in dist:
                heapq.heappush(heap, (d + w, t))
    return dist


def check_bound(swarm: SweptMemorySwarm, ref: SweptReference, n: int, floor: float, dist: dict) -> int:
    """Asserts the bound on every honest state; returns how many states are below their reference."""
    below = 0
    for i, r in swarm.reports.items():
        if i == n:
            continue
        for h, c in enumerate(r.costs):
            if c is None:
                continue
            truth = ref.cost.get((i, h), math.inf)
            bound = min(truth, dist.get((i, h), math.inf) + floor)
            assert c >= bound - REL * max(1.0, bound), (i, h, c, truth, bound)
            below += c < truth * (1 - REL)
    return below


def settled(scn: Scenario) -> tuple[World, SweptMemorySwarm, SweptReference]:
    world = World(scn)
    ref = reference(world)
    swarm = SweptMemorySwarm(world, scn.mission, checked=True)
    converged, _, _ = swarm.run_until_settled(max_rounds=400)
    assert converged and not swept_mismatches(swarm.reports, ref)
    assert not swarm.refused  # the rule costs honest swarms nothing
    return world, swarm, ref


def fig8_swept() -> Scenario:
    data = load_scenario("fig8_doors").to_json()
    return parse_scenario(data | {"cost": dict(data.get("cost", {}), model="swept")})


def test_the_issues_attack_cost_zero_in_every_bin_is_refused_and_the_route_reaches_the_goal() -> None:
    scn = fig8_swept()
    world, swarm, ref = settled(scn)
    n = rogue_of(ref, scn)
    floor, dist = floor_of(world, ref, n), into_rogue(ref, n)
    swarm.fire(Rogue(n, 0.0))
    for _ in range(LIE_ROUNDS):
        swarm.step()
        assert check_bound(swarm, ref, n, floor, dist) == 0  # cost 0 buys nothing here
        states = follow_states(swarm.reports, scn.start, scn.goal)
        assert states and states[-1][0] == scn.goal
    refused = swarm.refused
    assert refused["below_proof"] + refused["below_edge"] > 0
    assert refused["seq_token"] > 0 and refused["stale"] > 0 and refused["signer"] > 0
    path, cost = swarm.path_now()
    assert path[-1] == scn.goal and cost is not None
    start = min(ref.cost[(scn.start, h)] for h in range(BINS) if (scn.start, h) in ref.cost)
    assert cost >= start * (1 - REL)  # the liar's refused rounds may route it round the rogue


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5])
@pytest.mark.parametrize("lie", ["strongest", "zero", "truth"])
def test_a_swept_rogue_is_held_to_the_bound_round_by_round_and_the_tree_heals(seed: int, lie: str) -> None:
    scn = parse_scenario(generated_with_path(60, seed=seed) | {"cost": SWEPT})
    world, swarm, ref = settled(scn)
    n = rogue_of(ref, scn)
    floor, dist = floor_of(world, ref, n), into_rogue(ref, n)
    true_cost = min(ref.cost.get((n, h), math.inf) for h in range(BINS))
    claim = {"strongest": floor, "zero": 0.0, "truth": true_cost}[lie]
    swarm.fire(Rogue(n, claim))
    pulled = 0
    for _ in range(LIE_ROUNDS):
        swarm.step()
        pulled = max(pulled, check_bound(swarm, ref, n, floor, dist))
    if lie == "strongest" and floor < true_cost * (1 - REL):
        assert pulled  # the lie is admitted and draws states below their reference: the bound holds them
    refused = swarm.refused
    assert refused["seq_token"] > 0 and refused["stale"] > 0 and refused["signer"] > 0
    if lie == "zero":
        assert refused["below_proof"] + refused["below_edge"] > 0

    swarm.fire(RogueStop(n))
    healed = reference(world)
    bound = 2 * healed.hop_depth + 5
    for _ in range(bound):
        swarm.step()
        if not swept_mismatches(swarm.reports, healed):
            break
    else:
        pytest.fail(f"the tree without robot {n} is not the reference after {bound} rounds")


class SpecSwept:
    """The specification of the swept runner's adversary: one SweptNode per robot in lock step, each
    sender's claims screened with check_bins (the scalar rule) on the proofs it held, the rogue's row
    said as agent/run/liar.py says it, written out plainly."""

    def __init__(self, world: World, rogue: tuple[int, float] | None = None) -> None:
        scn = world.scenario
        self.mission = scn.mission
        self.readings = world.sense_all()
        self.nodes = {i: SweptNode(i, scn.mission, scn.mission.rule) for i in self.readings}
        self.held: dict[int, dict[int, SweptMessage]] = {i: {} for i in self.readings}
        self.reports: dict[int, SweptReport] = {}
        self.refused: Counter[str] = Counter()
        self.rogue = rogue
        self.since = 0
        self.round = -1

    def turn(self, rid: int, claim: float) -> None:
        self.rogue, self.since = (rid, claim), self.round + 1

    def _range(self, of: int, to: int) -> float | None:
        for nb in self.readings[of].neighbors:
            if nb.id == to:
                return float(np.float32(nb.range))
        return None

    def _lie(
        self, rid: int, claim: float, report: SweptReport, honest: SweptMessage
    ) -> tuple[SweptReport, SweptMessage]:
        held, best = self.held[rid], None
        for nb in self.readings[rid].neighbors:
            m = held.get(nb.id)
            for h2, c in enumerate(() if m is None else m.costs):
                if c is not None:
                    key = c + least_edge(self.mission.cost, float(np.float32(nb.range)))
                    if best is None or key < best[0]:
                        best = (key, nb.id, h2)
        if best is None:
            msg = honest._replace(costs=(claim,) * BINS, hops=(0,) * BINS, request=False)
            return report._replace(costs=msg.costs, next=(None,) * BINS, hops=msg.hops, request=False), msg
        _, j, h2 = best
        m = held[j]
        hops = (min(m.hops[h2] + 1, MAX_HOPS),) * BINS
        msg = honest._replace(costs=(claim,) * BINS, hops=hops, seq=m.seq, request=False)
        said = report._replace(costs=msg.costs, next=((j, h2),) * BINS, hops=hops, seq=m.seq, request=False)
        return said, msg

    def step(self) -> None:
        self.round += 1
        said: dict[int, tuple[SweptReport, SweptMessage]] = {}
        for i, node in self.nodes.items():
            said[i] = node.step(self.round, self.readings[i], self.held[i])
        blocked: set[int] = set()
        if self.rogue is not None:
            rid, claim = self.rogue
            what = move(self.round - self.since)
            if what is Move.CLAIM:
                report, msg = said[rid]
                said[rid] = self._lie(rid, claim, report, msg)
            else:
                blocked.add(rid)
                self.refused[REFUSED_AS[what]] += len(self.readings[rid].neighbors)
                said[rid] = (self.reports[rid]._replace(round=self.round), said[rid][1])
        sent: dict[int, SweptMessage] = {}
        for i, (report, msg) in said.items():
            if i in blocked:
                continue
            proofs = {}
            for nxt in report.next:
                if nxt is not None and nxt[0] in self.held[i]:
                    j = nxt[0]
                    heard = {i: d} if (d := self._range(j, i)) is not None else {}
                    proofs[j] = SweptAdvert(j, self.held[i][j]._replace(round=self.round - 1), (), heard)
            claim = SweptAdvert(i, msg._replace(round=self.round), report.next, {})
            verdicts = check_bins(claim, proofs, self.mission.goal, self.mission.cost)
            for v in verdicts:
                if v is not None:
                    self.refused[v] += len(self.readings[i].neighbors)
            sent[i] = screened(msg, verdicts)
        self.reports = {i: r for i, (r, _) in said.items()}
        for i, msg in sent.items():
            for nb in self.readings[i].neighbors:
                self.held[nb.id][i] = msg


@pytest.mark.parametrize("seed", [4, 5])
def test_the_runners_adversary_is_the_scalar_nodes_with_the_scalar_rule(seed: int) -> None:
    scn = parse_scenario(generated_with_path(40, seed=seed) | {"cost": SWEPT})
    world = World(scn)
    fast, spec = SweptMemorySwarm(world, scn.mission, checked=True), SpecSwept(world)
    ref = reference(world)
    n = rogue_of(ref, scn)
    for r in range(60):
        if r == 20:
            claim = 0.0 if seed % 2 else floor_of(world, ref, n)
            fast.fire(Rogue(n, claim))
            spec.turn(n, claim)
        fast.step()
        spec.step()
        assert fast.reports == spec.reports, r
        assert fast.refused == spec.refused, r
    assert spec.refused["seq_token"] > 0
    if seed % 2:
        assert spec.refused["below_proof"] + spec.refused["below_edge"] > 0
