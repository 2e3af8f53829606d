"""The scenario format's sensing and planner blocks (docs/scenario-format.md): the robots' range scan,
how many neighbours a robot senses, and the Bellman-Ford rule of the mission. sim_world/scenario.py
reads the rest."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from agent.core.limits import MAX_BEAMS, MAX_DISTANCE, MAX_ROBOTS
from agent.core.models import plan_model
from agent.core.routes import Rule
from agent.core.types import CostParams, ObjectSpec
from agent.protocol.messages import MAX_NEXT_HOP_EVERY
from sim_world.checks import ScenarioError, integer, natural, non_negative, object_with, positive
from sim_world.fields import describe


@dataclass(frozen=True)
class Scan:
    """The robots' range scan (`sensing.scan`; sim_world/world.py casts it): `beams` beams evenly
    spaced over a full turn in each robot's own frame, each reading the first obstacle point within
    `max_range`, with seeded Gaussian noise on the beams that hit."""

    beams: int
    max_range: float  # [m] R: a beam that saw nothing reads exactly R
    noise: float = 0.0  # [m] sigma
    seed: int = 0  # with the world's epoch and the robot's id, it seeds the noise

    def to_json(self) -> dict[str, Any]:
        return {"beams": self.beams, "max_range": self.max_range, "noise": self.noise, "seed": self.seed}


DEFAULT_BEAMS = 90


def default_scan(comm_range: float, obj: ObjectSpec) -> Scan:
    """The scan a `sensing.scan` block gets for the fields it leaves out: 90 beams that reach every
    neighbour's far side of the object (R = comm_range + MaxDim/2), no noise."""
    return Scan(beams=DEFAULT_BEAMS, max_range=comm_range + obj.max_dim / 2)


SCAN_FIELDS = {"beams", "max_range", "noise", "seed"}
MAX_SEED = 2**63 - 1  # the noise hashes it as a 64-bit word


def parse_planner(value: Any, path: str, cost: CostParams) -> tuple[Rule, int]:
    """The `planner` block: {"rule": "feasible" | "plain", "next_hop_every": rounds} (defaults
    feasible, 1); a model whose node takes its best route every round refuses next_hop_every > 1."""
    object_with(value, path, {"rule", "next_hop_every"}, set())
    rule = value.get("rule", Rule.FEASIBLE.value)
    if rule not in {r.value for r in Rule}:
        raise ScenarioError(
            f"{path}.rule", f"expected one of {sorted(r.value for r in Rule)}, got {describe(rule)}"
        )
    every = integer(value.get("next_hop_every", 1), f"{path}.next_hop_every", 1, MAX_NEXT_HOP_EVERY)
    if every > 1 and not plan_model(cost.model).damped_next_hop:
        raise ScenarioError(
            f"{path}.next_hop_every", f"the {cost.model} model takes its best route every round: only 1"
        )
    return Rule(rule), every


def parse_max_neighbours(value: Any, path: str) -> int | None:
    """`sensing.max_neighbours`: at most this many neighbours per robot (None: no limit)."""
    object_with(value, path, {"scan", "max_neighbours"}, set())
    if "max_neighbours" not in value:
        return None
    return integer(value["max_neighbours"], f"{path}.max_neighbours", 1, MAX_ROBOTS)


def parse_sensing(value: Any, path: str, comm_range: float, obj: ObjectSpec, cost: CostParams) -> Scan | None:
    """The `sensing` block: {"scan": {beams, max_range, noise, seed}}, any subset of the scan's fields
    (or false: none), and "max_neighbours" (`_max_neighbours`). A cost model that plans from the scans (needs_scan) gets the
    default one where the scenario has none."""
    object_with(value, path, {"scan", "max_neighbours"}, set())
    if "scan" not in value:
        return default_scan(comm_range, obj) if plan_model(cost.model).needs_scan else None
    where = f"{path}.scan"
    if value["scan"] is False:  # no scan, and none by default either (deploy/launch/witness_scan.py)
        if plan_model(cost.model).needs_scan:
            raise ScenarioError(where, f"the {cost.model} model plans from a range scan: it cannot be false")
        return None
    scan = object_with(value["scan"], where, SCAN_FIELDS, set())
    default = default_scan(comm_range, obj)
    return Scan(
        beams=integer(scan.get("beams", default.beams), f"{where}.beams", 1, MAX_BEAMS),
        max_range=positive(scan.get("max_range", default.max_range), f"{where}.max_range", MAX_DISTANCE),
        noise=non_negative(scan.get("noise", default.noise), f"{where}.noise", MAX_DISTANCE),
        seed=natural(scan.get("seed", default.seed), f"{where}.seed", MAX_SEED),
    )
