"""sim_world's side of a cost model (agent/core/models.py, its `truth` part): what ground truth says.

A model's Truth plans its reference on the world's ground truth, reads its robots' reports into
result.json (the fields every model has, and its own), follows the start's path through them, carries
the object along that path, and judges a run's result against the reference. The result writer, the
verifier and the in-memory runners ask the scenario's model for its Truth (`truth_of`) and nothing else.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, Protocol

from agent.core.models import model_part, plan_model
from agent.core.types import CostParams, NodeReport

if TYPE_CHECKING:
    from sim_world.world import World


class Planned(Protocol):
    """A reference planned on ground truth."""

    @property
    def hop_depth(self) -> int:
        """The deepest robot of the reference tree, in hops from the goal."""
        ...

    @property
    def robots(self) -> Mapping[int, Any]:
        """The robots it planned, by id."""
        ...


class Truth(Protocol):
    def plan(self, world: World, *, sensed: bool = False) -> Planned:
        """The reference on the world as it stands; `sensed`: planned from what the robots sensed
        (noise included) rather than from ground truth."""
        ...

    def robot(self, report: object) -> tuple[NodeReport | None, dict[str, Any]]:
        """A robot's report (None, or one of another model: no report) as one cost and next hop, and
        its model's own fields of result.json (every robot has them, with nulls where it reported none)."""
        ...

    def path(
        self, reports: Mapping[int, Any], robots: Sequence[Mapping[str, Any]], start: int, goal: int
    ) -> tuple[list[int], list[Any] | None]:
        """The start's path to the goal (robot ids), and the model's states along it (None: the model
        plans over robots alone); empty if it breaks or loops."""
        ...

    def carry(
        self, world: World, path: Sequence[int], states: Sequence[Any] | None, reference: Planned | None
    ) -> dict[str, Any]:
        """result.json's carry block: the object's poses along the path and where they collide
        (`reference`, if the caller planned it on this world already)."""
        ...

    def problems(
        self, result: Mapping[str, Any], world: World, reference: Planned | None
    ) -> tuple[list[str], Planned]:
        """Where a run's result.json differs from the reference (planned here unless given), and the
        reference it was judged against."""
        ...

    def guide(self, world: World, reports: Mapping[int, Any]) -> Any:
        """The carried object's guide over the robots' reports (sim_world/transport/guidance.py Guide)."""
        ...


def truth_of(cost: CostParams) -> Truth:
    """The Truth of the cost model that `cost` names."""
    truth: Truth = model_part(plan_model(cost.model), lambda p: p.truth)
    return truth
