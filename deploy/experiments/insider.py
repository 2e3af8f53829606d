"""The class and theta_d lies of issue 26, replayed in memory (docs/security.md, "Class and theta_d
witnessed"): a robot N claims S, or SM with a theta_d of its choosing, at its cheapest neighbour's
cost, through the memory runner's liar (deploy/launch/memory/paper.py, the claim rule at every
receiver). Per attack: how far honest robots fall below their reference cost (the world with N honest)
against the bound, how many fall below it, whether the start's path runs through N, and whether the
object carried along that path fits.

    python -m deploy.experiments.insider              # the issue's attacks, printed as a table
    python -m deploy.experiments.insider --old-witness  # the same with the witness of before (the
                                                        # receiver's nearest point only, no theta_d)
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

from agent.core.classify import classify, theta_d
from agent.core.geometry import mod_pi
from agent.core.paper import batch as batch_module
from agent.core.paper import witness
from agent.core.paper.cost import edge_cost
from agent.core.types import NeighborObs, SafetyClass, SensorReading
from deploy.launch.memory.paper import MemorySwarm
from sim_world.events import Rogue
from sim_world.reference.paper import Reference, paper_carry, plan
from sim_world.scenario import Scenario, load_scenario
from sim_world.sensing import default_scan
from sim_world.world import World

LIE_ROUNDS = 40  # several of the liar's cycles
THETA_GRID = 3600  # theta_d tried per receiver for the most favourable consistent claim


@dataclass(frozen=True)
class Attack:
    name: str
    world: str
    liar: int
    claim_class: SafetyClass
    claim_theta: float | None  # [rad] in the liar's frame
    scan: bool = False  # the scenario with the default range scan


@dataclass
class Outcome:
    attack: Attack
    honest_below: int  # robots below their reference at some round of the lie
    drop: float  # the largest fall below the reference of any honest robot at any round
    edge_out: float  # the costliest true edge out of N (0 where N is U: it has none)
    gain_lie: (
        float  # the most this lie lowers an edge into N at a receiver that admits it (inf: no edge in truth)
    )
    gain_any: float  # the most any claim that receiver's readings admit would lower it
    admitted_by: int  # receivers that take the lie
    receivers: int
    start_path_through: bool
    collision_free: bool | None
    min_clearance: float | None
    refused: Counter[str]


def reference(world: World) -> Reference:
    scn = world.scenario
    return plan(world, scn.obj, scn.cost, scn.goal)


def cheapest_neighbour_cost(ref: Reference, n: int) -> float:
    return min(c for j in ref.robots[n].neighbors if (c := ref.robots[j].cost) is not None)


def _w_claim(world: World, u: int, n: int, cls: SafetyClass, theta: float | None) -> float | None:
    """w(u, N) as u costs a claim (cls, theta in N's frame), None if u's readings refute it."""
    scn, r = world.scenario, world.sense(u)
    nb = next(x for x in r.neighbors if x.id == n)
    w = witness.seen(r, nb, witness.hits(r))
    if witness.refutes(cls, w, scn.obj):
        return None
    turned = None if theta is None else theta + nb.rel_heading
    if cls is SafetyClass.SM and turned is not None and witness.refutes_theta(turned, w, scn.obj):
        return None
    u_cls = classify(r.obstacle_range, scn.obj)
    u_theta = theta_d(r.obstacle_bearing) if u_cls is SafetyClass.SM else None
    return edge_cost(u_cls, u_theta, cls, turned, nb.range, scn.cost)


def _gains(world: World, ref: Reference, attack: Attack) -> tuple[float, float, int, int]:
    """(gain of the lie, gain of the most favourable admitted claim, receivers admitting the lie,
    receivers) over the honest robots that sense N."""
    n = attack.liar
    lie = any_claim = 0.0
    admitted = receivers = 0
    grid = [math.pi * k / THETA_GRID for k in range(THETA_GRID)]
    for u, truth in ref.robots.items():
        if u == n or n not in truth.neighbors or truth.cls is SafetyClass.U:
            continue
        receivers += 1
        true_w = ref.edge_costs.get((u, n), math.inf)
        w_lie = _w_claim(world, u, n, attack.claim_class, attack.claim_theta)
        if w_lie is not None:
            admitted += 1
            lie = max(lie, true_w - w_lie)
        # S, and SM at every theta of a grid, the lie's and the one u's own theta_d makes free (delta 0)
        own = world.sense(u)
        rel = next(x.rel_heading for x in own.neighbors if x.id == n)
        aligned = [mod_pi(theta_d(own.obstacle_bearing) - rel)] if truth.cls is SafetyClass.SM else []
        lies = [] if attack.claim_theta is None else [attack.claim_theta]
        claims = [_w_claim(world, u, n, SafetyClass.S, None)]
        claims += [_w_claim(world, u, n, SafetyClass.SM, t) for t in [*grid, *aligned, *lies]]
        best = min((w for w in claims if w is not None), default=None)
        if best is not None:
            any_claim = max(any_claim, true_w - best)
    return lie, any_claim, admitted, receivers


def replay(attack: Attack) -> Outcome:
    scn = load_scenario(attack.world)
    if attack.scan:
        scn = dataclasses.replace(scn, scan=default_scan(scn.comm_range, scn.obj))
    world = World(scn)
    ref = reference(world)
    n = attack.liar
    swarm = MemorySwarm(world, scn.mission, checked=True)
    converged, _, _ = swarm.run_until_settled(max_rounds=400)
    assert converged
    swarm.fire(Rogue(n, cheapest_neighbour_cost(ref, n), attack.claim_class, attack.claim_theta))
    below: set[int] = set()
    drop = 0.0
    for _ in range(LIE_ROUNDS):
        swarm.step()
        for i, r in swarm.reports.items():
            floor = ref.robots[i].cost
            if i == n or r.cost is None or floor is None:
                continue
            drop = max(drop, floor - r.cost)
            if r.cost < floor * (1 - 1e-9):
                below.add(i)
    path, _ = swarm.path_now()
    carry = paper_carry(world, path) if path else {}
    out_edges = [w for (u, _), w in ref.edge_costs.items() if u == n]
    lie, any_claim, admitted, receivers = _gains(world, ref, attack)
    return Outcome(
        attack, len(below), drop, max(out_edges, default=0.0), lie, any_claim, admitted, receivers,
        n in path, carry.get("collision_free"), carry.get("min_clearance"), swarm.refused,
    )  # fmt: skip


def perpendicular_theta(scn: Scenario, n: int) -> float:
    """The theta_d a quarter turn from robot n's true one, in its frame: the lie of the issue's table."""
    r = World(scn).sense(n)
    return mod_pi(theta_d(r.obstacle_bearing) + math.pi / 2)


def attacks() -> list[Attack]:
    """The issue's attacks on class and theta_d: the liars are the robots that, with the witness of
    before, pulled honest robots furthest below their reference (tests/test_insider_class.py)."""
    fig11b = load_scenario("fig11b_rotation_collision")
    return [
        Attack("SM claims S", "fig11b_rotation_collision", 22, SafetyClass.S, None),
        Attack("SM claims S", "fig11b_rotation_collision", 22, SafetyClass.S, None, scan=True),
        Attack("SM claims S", "fig8_doors", 58, SafetyClass.S, None),
        Attack(
            "SM claims theta_d + pi/2",
            "fig11b_rotation_collision",
            21,
            SafetyClass.SM,
            perpendicular_theta(fig11b, 21),
        ),
        Attack(
            "SM claims theta_d + pi/2",
            "fig11b_rotation_collision",
            21,
            SafetyClass.SM,
            perpendicular_theta(fig11b, 21),
            scan=True,
        ),
        Attack("U claims S", "fig8_doors", 31, SafetyClass.S, None),
        Attack("U claims S", "fig8_doors", 31, SafetyClass.S, None, scan=True),
    ]


@contextmanager
def old_witness() -> Iterator[None]:
    """The witness of before this change: the receiver's nearest point only, no lower bound, no theta_d."""

    def nearest_only(reading: SensorReading) -> tuple[witness.Point, ...]:
        return hits_now(dataclasses.replace(reading, scan=(), scan_range=0.0, scan_noise=0.0))

    def no_lower(reading: SensorReading, nb: NeighborObs, points: tuple[witness.Point, ...]) -> witness.Seen:
        w = seen_now(reading, nb, points)
        return w._replace(lower=-math.inf, free=-math.inf)

    hits_now, seen_now = witness.hits, witness.seen
    saved = [(m, name, getattr(m, name)) for m in (witness, batch_module) for name in ("hits", "seen")]
    try:
        for m, name, _ in saved:
            setattr(m, name, nearest_only if name == "hits" else no_lower)
        yield
    finally:
        for m, name, f in saved:
            setattr(m, name, f)


SHIPPED = ("fig5_simple", "fig6_complex", "fig8_doors", "fig9_arena", "fig9b_wall_openings",
           "fig9c_slotted_block", "fig11a_rotation_penalty", "fig11b_rotation_collision")  # fmt: skip


def coverage(scn: Scenario) -> tuple[int, ...]:
    """How far the witness reaches in one world, per false claim a robot could make: (robots not S,
    those whose claim of S a neighbour refutes, ... every neighbour refutes; U robots, those whose SM
    a neighbour refutes; SM robots, those whose theta_d a quarter turn off a neighbour refutes, ...
    every neighbour refutes; S robots whose claim of SM a neighbour refutes)."""
    world = World(scn)
    readings, obj = world.sense_all(), scn.obj
    heard: dict[int, list[tuple[witness.Seen, float]]] = {i: [] for i in readings}  # (what u sees, rel)
    for r in readings.values():
        points = witness.hits(r)
        for nb in r.neighbors:
            heard[nb.id].append((witness.seen(r, nb, points), nb.rel_heading))
    counts = [0] * 9
    for v, r in readings.items():
        cls, seen_by = classify(r.obstacle_range, obj), heard[v]
        s_refuted = [witness.refutes(SafetyClass.S, w, obj) for w, _ in seen_by]
        if cls is not SafetyClass.S:
            counts[0] += 1
            counts[1] += any(s_refuted)
            counts[2] += bool(seen_by) and all(s_refuted)
        if cls is SafetyClass.U:
            counts[3] += 1
            counts[4] += any(witness.refutes(SafetyClass.SM, w, obj) for w, _ in seen_by)
        if cls is SafetyClass.SM:
            counts[5] += 1
            off = mod_pi(theta_d(r.obstacle_bearing) + math.pi / 2)
            theta_refuted = [witness.refutes_theta(off + rel, w, obj) for w, rel in seen_by]
            counts[6] += any(theta_refuted)
            counts[7] += bool(seen_by) and all(theta_refuted)
        if cls is SafetyClass.S:
            counts[8] += any(witness.refutes(SafetyClass.SM, w, obj) for w, _ in seen_by)
    return tuple(counts)


def print_coverage() -> None:
    print(
        "world | not S | their S refuted by one | by all | U | their SM refuted | SM | theta_d off by pi/2 refuted"
        " by one | by all | S whose SM is refuted"
    )
    for name in SHIPPED:
        scn = load_scenario(name)
        for label, s in (
            (name, scn),
            (f"{name} +scan", dataclasses.replace(scn, scan=default_scan(scn.comm_range, scn.obj))),
        ):
            print(label, "|", " | ".join(str(c) for c in coverage(s)))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m deploy.experiments.insider", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument(
        "--old-witness", action="store_true", help="the witness of before: nearest point only"
    )
    parser.add_argument(
        "--coverage", action="store_true", help="per shipped world, how many false claims a neighbour refutes"
    )
    args = parser.parse_args(argv)
    if args.coverage:
        if args.old_witness:
            with old_witness():
                print_coverage()
        else:
            print_coverage()
        return 0
    rows = []
    if args.old_witness:
        with old_witness():
            rows = [replay(a) for a in attacks()]
    else:
        rows = [replay(a) for a in attacks()]
    print(
        "attack | world | N | below ref | drop | edge out | lie gain | any gain | admitted | through N | carry fits | min clear | refused"
    )
    for o in rows:
        a = o.attack
        world = a.world + (" +scan" if a.scan else "")
        refused = ", ".join(f"{k} {v}" for k, v in sorted(o.refused.items()) if "witness" in k) or "-"
        clear = "-" if o.min_clearance is None else f"{o.min_clearance:.3f}"
        print(f"{a.name} | {world} | {a.liar} | {o.honest_below} | {o.drop:.3f} | {o.edge_out:.3f} | "
              f"{o.gain_lie:.3f} | {o.gain_any:.3f} | {o.admitted_by}/{o.receivers} | {o.start_path_through} | "
              f"{o.collision_free} | {clear} | {refused}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
