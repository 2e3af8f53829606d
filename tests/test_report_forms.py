"""A model's own report form (agent/core/models.py ReportForm) travels through both report formats, a
robot's report and a packed process's report batch, without a line of either naming the model: a form
defined here, in tests/, round-trips and is checked by its own rule."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
import pytest
import toy_model

from agent.core.fields import MessageError
from agent.core.models import ReportHead, plan_model, register
from agent.core.swept.report import SWEPT_REPORTS
from agent.core.types import NodeReport, SafetyClass
from agent.protocol.report_batch import ReportBatcher, decode_report_batch, own_reports
from agent.protocol.reports import ChangeRound, Stats, decode_report, encode_report

STATS = Stats(1, 0, 0, 2, 30, 0, 0, 0, 0, 0, 0, 0, None, None)


class PairReport(NamedTuple):
    """A report with two costs per robot (forward, back), the lower its best."""

    id: int
    round: int
    cls: SafetyClass
    gamma: float
    theta_d: float | None
    costs: tuple[float | None, float | None]
    next: tuple[int | None, int | None]
    hops: tuple[int | None, int | None]
    neighbors: tuple[int, ...] = ()
    seq: int = 0
    request: bool = False

    def node_report(self) -> NodeReport:
        routed = [k for k in (0, 1) if self.costs[k] is not None]
        k = min(routed, key=lambda k: self.costs[k] or 0.0, default=None)
        return NodeReport(
            self.id, self.round, self.cls, self.gamma, self.theta_d,
            None if k is None else self.costs[k], None if k is None else self.next[k],
            None if k is None else self.hops[k], self.neighbors,
        )  # fmt: skip

    def settled_state(self) -> tuple[object, ...]:
        return (self.costs, self.next, self.seq, self.request)


class PairReports:
    report_type = PairReport
    version = 40
    batch_version = 40
    columns = (("pc", "<f8", 2), ("pn", "<i4", 2), ("ph", "<i4", 2))

    def node_part(self, rid: int, rnd: int, part: tuple[Any, ...]) -> PairReport:
        cls, gamma, theta_d, costs, nxt, hops, nbrs = part
        if not all(type(x) is tuple and len(x) == 2 for x in (costs, nxt, hops)):
            raise MessageError("report: not two of each")
        if any(c is not None and not (type(c) is float and c >= 0) for c in costs):
            raise MessageError("report: a cost out of range")
        return PairReport(rid, rnd, SafetyClass(cls), gamma, theta_d, costs, nxt, hops, nbrs)

    def check_columns(self, cols: Mapping[str, np.ndarray]) -> None:
        if np.any(cols["pc"] < 0):
            raise MessageError("report batch: a cost out of range")

    def reports(self, heads: Sequence[ReportHead], cols: Sequence[np.ndarray]) -> list[PairReport]:
        out = []
        for k, (rid, rnd, cls, gamma, theta_d, nbrs) in enumerate(heads):
            costs = tuple(None if math.isnan(c) else c for c in cols[0][k].tolist())
            nxt = tuple(None if n < 0 else n for n in cols[1][k].tolist())
            hops = tuple(None if h < 0 else h for h in cols[2][k].tolist())
            out.append(PairReport(rid, rnd, cls, gamma, theta_d, costs, nxt, hops, nbrs))  # type: ignore[arg-type]
        return out


PAIRS = PairReports()
PAIRED = dataclasses.replace(toy_model.TOY, name="toy-paired", report_form=PAIRS)


@pytest.fixture(scope="module", autouse=True)
def _registered() -> None:
    register(PAIRED)  # twice is fine: the same model


class PairsAt(PairReports):
    """PAIRS's form at another version of a robot's report."""

    def __init__(self, version: int) -> None:
        self.version, self.batch_version = version, 41


@pytest.mark.parametrize("version", [2, SWEPT_REPORTS.version])
def test_a_report_form_with_a_taken_version_is_refused(version: int) -> None:
    plan_model("swept")  # its form registered
    with pytest.raises(ValueError, match="is taken"):
        register(dataclasses.replace(toy_model.TOY, name="toy-clash", report_form=PairsAt(version)))


def test_a_models_own_report_round_trips_full_and_short() -> None:
    rep = PairReport(7, 40, SafetyClass.S, 1.5, None, (2.0, None), (3, None), (4, None), (3, 8))
    full = decode_report(encode_report(rep, changed=30, sense_version=2, stats=STATS), 7)
    assert full is not None and full.plan == rep and full.node == rep.node_report()
    short = encode_report(rep._replace(round=44), changed=30, sense_version=2, stats=STATS, base=40)
    again = decode_report(short, 7, full)
    assert again is not None and again.round == 44 and again.plan == rep
    # a short report of the form does not apply to a full report of another (a NodeReport's)
    plain = decode_report(encode_report(rep.node_report(), changed=30, sense_version=2, stats=STATS), 7)
    assert decode_report(short, 7, plain) is None
    change = ChangeRound()
    assert change.see(rep) == 40 and change.see(rep._replace(round=41)) == 40
    assert change.see(rep._replace(round=42, costs=(1.0, None))) == 42


def test_the_form_checks_its_own_node_part() -> None:
    rep = PairReport(7, 40, SafetyClass.S, 1.5, None, (-2.0, None), (3, None), (4, None))
    with pytest.raises(MessageError, match="a cost out of range"):
        decode_report(encode_report(rep, changed=30, sense_version=2, stats=STATS), 7)


def _batch(batcher: ReportBatcher, rnd: int, cost: np.ndarray) -> bytes | None:
    n = len(cost)
    nxt = np.where(np.isnan(cost), -1, 9)
    return batcher.encode(
        rnd, np.arange(n), np.zeros(n, np.int8), np.ones(n), np.full(n, np.nan), np.nanmin(cost, axis=1),
        nxt[:, 0], np.ones(n, np.int64), np.zeros(n, np.int64), np.zeros(n, bool), np.arange(n + 1),
        np.arange(n), np.zeros(n, np.int64), STATS, plan=(cost, nxt, np.where(np.isnan(cost), -1, 1)),
    )  # fmt: skip


def test_a_models_own_columns_travel_in_its_report_batch_and_a_change_of_them_is_a_row() -> None:
    batcher = ReportBatcher(0, 2, form=PAIRS, first_fulls=1)
    cost = np.array([[1.0, np.nan], [2.0, 3.0], [np.nan, 4.0]])
    first = decode_report_batch(_batch(batcher, 0, cost) or b"", 0, 2)
    assert first.form is PAIRS and first.plan is not None
    reports = own_reports(first, len(first.ids))
    assert [r.costs for r in reports] == [(1.0, None), (2.0, 3.0), (None, 4.0)]
    assert reports[1].next == (9, 9) and reports[1].neighbors == (1,)
    assert _batch(batcher, 1, cost) is None  # quiet
    cost[1, 1] = 5.0  # not the best: only the model's own column changed
    later = decode_report_batch(_batch(batcher, 2, cost) or b"", 0, 2)
    assert later.ids.tolist() == [1] and later.changed.tolist() == [2]


def test_a_batch_with_the_forms_columns_under_another_version_is_refused() -> None:
    import msgpack

    m = msgpack.unpackb(_batch(ReportBatcher(0, 2, form=PAIRS), 0, np.ones((3, 2))) or b"")
    for change in ({"v": 1}, {"v": SWEPT_REPORTS.batch_version}, {"pc": np.full(6, -1.0).tobytes()}):
        with pytest.raises(MessageError):
            decode_report_batch(msgpack.packb({**m, **change}), 0, 2)
    with pytest.raises(ValueError, match="without their form"):
        _batch(ReportBatcher(0, 2), 0, np.ones((3, 2)))
