"""The swept transport model: the tree over (robot, object heading), moves checked against the scans.

Its node is SweptNode (agent/core/swept/node.py, the specification), its batch node BatchSwept, its
message the per-bin SweptMessage (agent/core/swept/wire.py). It needs a range scan, and signed mode
checks its claims per heading bin (agent/core/swept/evidence.py; docs/security.md, "Swept claims").
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING

from agent.core.models import Parts, register
from agent.core.routes import Rule
from agent.core.swept import wire as swept_wire
from agent.core.swept.node import SweptMessage, SweptNode, SweptReport
from agent.core.swept.place import scan_resolution
from agent.core.swept.report import SWEPT_REPORTS, SweptReports
from agent.core.types import Mission, NodeReport, ObjectSpec

if TYPE_CHECKING:
    from agent.core.swept.batch import BatchSwept
    from agent.core.swept.batch_wire import SweptBatch


class SweptModel:
    name = "swept"
    summary = "(robot, object heading) pairs, the carried box's sweep checked against the scans"
    needs_scan = True
    claim_rule = True
    damped_next_hop = True  # each bin keeps its next hop for next_hop_every rounds (node.py)
    parts = Parts(
        lone_signer="agent.signing.swept:SweptSigner",
        packed="agent.run.packed.swept:PackedSwept",
        lockstep="deploy.launch.memory.swept:SweptMemorySwarm",
        truth="sim_world.reference.swept:SWEPT_TRUTH",
        signed_state="deploy.observe.signed.swept:SWEPT_STATE",
    )

    def node(self, rid: int, mission: Mission, rule: Rule | None = None) -> SweptNode:
        return SweptNode(rid, mission, rule or mission.rule)

    def batch(self, ids: Iterable[int], mission: Mission, rule: Rule | None = None) -> BatchSwept:
        from agent.core.swept.batch import BatchSwept

        return BatchSwept(ids, mission, rule or mission.rule)

    def encode(self, msg: SweptMessage) -> bytes:
        return swept_wire.encode(msg)

    def decode(self, payload: bytes, near_round: int, near_seq: int) -> SweptMessage:
        return swept_wire.decode(payload, near_round, near_seq)

    def decode_batch(self, payload: bytes, lo: int, hi: int) -> SweptBatch:
        from agent.core.swept.batch_wire import decode_swept_batch

        return decode_swept_batch(payload, lo, hi)

    def best(self, report: SweptReport) -> NodeReport:
        return report.node_report()

    def scan_resolution(self, beams: int, max_range: float, obj: ObjectSpec) -> float:
        return scan_resolution(beams, max_range, obj)

    @property
    def report_form(self) -> SweptReports:
        return SWEPT_REPORTS


SWEPT = register(SweptModel())
