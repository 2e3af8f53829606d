"""The Truth (sim_world/truth.py) of the models over robots (agent/core/paper/model.py EdgeModel):
the reference is Dijkstra with the model's own edge cost (sim_world/reference.py), the path follows
each robot's next hop, and the object is carried by the paper's headings (sim_world/carry.py)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from agent.core.types import NodeReport
from sim_world.carry import paper_carry
from sim_world.reference import Reference, compare, plan
from sim_world.result import follow_path
from sim_world.truth import Planned
from sim_world.world import World


class PaperTruth:
    def plan(self, world: World, *, sensed: bool = False) -> Reference:
        scn = world.scenario  # the robots classify from their obstacle distance, which has no noise
        return plan(world, scn.obj, scn.cost, scn.goal)

    def robot(self, report: object) -> tuple[NodeReport | None, dict[str, Any]]:
        return (report if isinstance(report, NodeReport) else None), {}

    def path(
        self, reports: Mapping[int, Any], robots: Sequence[Mapping[str, Any]], start: int, goal: int
    ) -> tuple[list[int], None]:
        return follow_path({r["id"]: r["next_hop"] for r in robots}, start, goal), None

    def carry(
        self, world: World, path: Sequence[int], states: Sequence[Any] | None, reference: Planned | None
    ) -> dict[str, Any]:
        return paper_carry(world, path)

    def problems(
        self, result: Mapping[str, Any], world: World, reference: Planned | None
    ) -> tuple[list[str], Reference]:
        ref = reference if isinstance(reference, Reference) else self.plan(world)
        return compare(dict(result), ref), ref


PAPER_TRUTH = PaperTruth()
