"""The paper's cost model: the tree over robots, with Table 1's edge cost (agent/core/paper/cost.py).

Its node is BellmanFordNode (the specification), its batch node BatchNodes, its message the <= 24-byte
StateMessage (agent/core/paper/wire.py), and signed mode checks its claims (agent/core/paper/evidence.py).

`EdgeModel` is the family: a model over the same robots, classes and messages whose edge cost is
another (a scalar EdgeCost and the same as columns) is one instance more, registered under its name.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from agent.core.models import Parts, ReportForm, plan_model, register
from agent.core.paper import wire
from agent.core.paper.cost import EdgeCost, edge_cost
from agent.core.paper.node import BellmanFordNode
from agent.core.routes import Rule
from agent.core.types import CostParams, Mission, NodeReport, ObjectSpec, StateMessage

if TYPE_CHECKING:  # numpy and the batch core load with the first batch, not with a robot alone
    from agent.core.paper.batch import BatchNodes
    from agent.core.paper.batch_wire import StateBatch

PAPER_PARTS = Parts(
    lone_signer="agent.signing.signers:LoneSigner",
    packed="agent.run.packed.paper:PackedAgents",
    lockstep="deploy.launch.memory.paper:MemorySwarm",
    truth="sim_world.reference.paper:PAPER_TRUTH",
    signed_state="deploy.observe.signed.paper:PAPER_STATE",
)


@dataclass(frozen=True)
class EdgeModel:
    """A cost model over robots with the paper's classes and messages and its own edge cost."""

    name: str
    summary: str
    edge_cost: EdgeCost
    # edge_cost as columns, the same float on every edge (an agent/core/paper/batch.py EdgeColumns), as
    # "module:function"
    edge_columns: str
    needs_scan: bool = False
    claim_rule: bool = True
    damped_next_hop: bool = True
    parts: Parts = field(default=PAPER_PARTS)
    report_form: ReportForm | None = None  # its NodeReports say it all

    def node(self, rid: int, mission: Mission, rule: Rule | None = None) -> BellmanFordNode:
        return BellmanFordNode(rid, mission, rule or mission.rule, self.edge_cost)

    def batch(self, ids: Iterable[int], mission: Mission, rule: Rule | None = None) -> BatchNodes:
        from agent.core.paper.batch import BatchNodes

        module, _, name = self.edge_columns.partition(":")
        return BatchNodes(ids, mission, rule or mission.rule, getattr(importlib.import_module(module), name))

    def encode(self, msg: StateMessage) -> bytes:
        return wire.encode(msg)

    def decode(self, payload: bytes, near_round: int, near_seq: int) -> StateMessage:
        return wire.decode(payload, near_round, near_seq)

    def decode_batch(self, payload: bytes, lo: int, hi: int) -> StateBatch:
        from agent.core.paper.batch_wire import decode_batch

        return decode_batch(payload, lo, hi)

    def best(self, report: NodeReport) -> NodeReport:
        return report

    def scan_resolution(self, beams: int, max_range: float, obj: ObjectSpec) -> float | None:
        return None  # its classes rest on the exact obstacle distance, not on the scan


PAPER = register(
    EdgeModel(
        "paper",
        "robots, with Table 1's costs and its worst-case pi/2 (the paper's model)",
        edge_cost,
        "agent.core.paper.batch:table1_columns",
    )
)


def edge_cost_of(params: CostParams) -> EdgeCost:
    """The edge cost of params' model; Table 1's for a model of another kind (planned over robots, as
    the comparisons of the models do)."""
    model = plan_model(params.model)
    return model.edge_cost if isinstance(model, EdgeModel) else edge_cost
