"""Which rows of a packed process's report batch differ from the round before's (ReportBatcher,
agent/protocol/report_batch.py), and each row's `changed` round: every row compared (the first round,
new robots, new readings), or only the rows the caller names (the batch core's touched rows), the
others being the previous round's. Both give the same rows for the same columns."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from agent.core.columns import same_floats, union_rows
from agent.core.limits import MAX_ROUND
from agent.core.models import ReportForm
from agent.protocol.report_plan import Plan, copied, fits, plan_differs, take_rows

I64 = npt.NDArray[np.int64]
F64 = npt.NDArray[np.float64]
I8 = npt.NDArray[np.int8]
Bools = npt.NDArray[np.bool_]
INT32 = MAX_ROUND  # ids, rounds and hops travel as int32


def gather(offsets: I64, values: I64, rows: I64) -> tuple[I64, I64]:
    """(the CSR segments of `rows` one after another, each element's index into `rows`)."""
    lens = offsets[rows + 1] - offsets[rows]
    owner = np.repeat(np.arange(len(rows), dtype=np.int64), lens)
    within = np.arange(len(owner), dtype=np.int64) - np.repeat(np.cumsum(lens) - lens, lens)
    return values[offsets[rows][owner] + within], owner


@dataclass
class ReportColumns:
    """One round's columns as the batcher last saw them (copies: the caller may reuse its arrays)."""

    ids: I64
    cls: I8
    gamma: F64
    theta_d: F64
    cost: F64
    next_hop: I64
    hops: I64
    seq: I64
    request: Bools
    sense_version: I64
    changed: I64
    offsets: I64
    nbr_ids: I64
    plan: Plan | None = None


@dataclass
class Given:
    """A round's columns as the caller gives them (its arrays, by position)."""

    ids: np.ndarray
    cls: np.ndarray
    gamma: np.ndarray
    theta_d: np.ndarray
    cost: np.ndarray
    next_hop: np.ndarray
    hops: np.ndarray
    seq: np.ndarray
    request: np.ndarray
    nbr_offsets: np.ndarray
    nbr_ids: np.ndarray
    sense_version: np.ndarray
    plan: Plan | None
    late: np.ndarray | None  # rows that count as changed this round whatever they say


def every_row(
    lo: int,
    hi: int,
    form: ReportForm | None,
    prev: ReportColumns | None,
    round_no: int,
    jumped: bool,
    g: Given,
) -> tuple[ReportColumns, I64, bool]:
    """(this round's columns, the positions of the rows that differ from `prev`'s, whether the hosted
    robots changed), every row compared; raises ValueError for columns a batch cannot carry."""
    k = len(g.ids)
    cur = ReportColumns(
        ids=np.array(g.ids, dtype=np.int64),
        cls=np.array(g.cls, dtype=np.int8),
        gamma=np.array(g.gamma, dtype=np.float64),
        theta_d=np.array(g.theta_d, dtype=np.float64),
        cost=np.array(g.cost, dtype=np.float64),
        next_hop=np.array(g.next_hop, dtype=np.int64),
        hops=np.array(g.hops, dtype=np.int64),
        seq=np.array(g.seq, dtype=np.int64),
        request=np.array(g.request, dtype=np.bool_),
        sense_version=np.array(g.sense_version, dtype=np.int64),
        changed=np.empty(k, dtype=np.int64),
        offsets=np.array(g.nbr_offsets, dtype=np.int64),
        nbr_ids=np.empty(0, dtype=np.int64),
        plan=None if g.plan is None or form is None else copied(form, g.plan),
    )
    # Neighbourhoods change only with readings: most rounds the lists are the previous ones,
    # kept rather than copied and checked again (at 50,000 robots, some 600,000 ids a round).
    lists_kept = (
        prev is not None
        and np.array_equal(prev.offsets, cur.offsets)
        and np.array_equal(prev.nbr_ids, g.nbr_ids)
    )
    cur.nbr_ids = prev.nbr_ids if prev is not None and lists_kept else np.array(g.nbr_ids, dtype=np.int64)
    columns: tuple[np.ndarray, ...] = (cur.cls, cur.gamma, cur.theta_d, cur.cost, cur.next_hop, cur.hops,
                                       cur.seq, cur.request, cur.sense_version, *(cur.plan or ()))  # fmt: skip
    if any(len(c) != k for c in columns) or len(cur.offsets) != k + 1:
        raise ValueError("report batch: columns of different lengths")
    if k and (cur.ids[0] < lo or cur.ids[-1] > hi or np.any(np.diff(cur.ids) <= 0)):
        raise ValueError(f"report batch: ids not ascending within {lo}..{hi}")
    checked = (cur.next_hop, cur.hops, cur.sense_version) if lists_kept else (cur.next_hop, cur.hops,
               cur.sense_version, cur.nbr_ids)  # fmt: skip
    if round_no > INT32 or any(len(c) and c.max() > INT32 for c in checked) or not fits(form, cur.plan):
        raise ValueError("report batch: a round, id, hop count or reading version past int32")

    hosted_changed = prev is None or not np.array_equal(prev.ids, cur.ids)
    if prev is None or len(prev.ids) == 0:
        new, at = np.ones(k, dtype=np.bool_), np.zeros(k, dtype=np.int64)
        prev = cur  # compared only where `new` is False: nowhere
    elif not hosted_changed:
        new, at = np.zeros(k, dtype=np.bool_), np.arange(k, dtype=np.int64)
    else:
        at = np.minimum(np.searchsorted(prev.ids, cur.ids), len(prev.ids) - 1)
        new = prev.ids[at] != cur.ids

    # A robot's change is a change of its settled state from its previous round, or a jump
    # (agent.protocol.messages.ChangeRound, the rule for one robot): a process that skipped rounds did
    # not run them, so every row changes in the round it jumped to.
    settled_moved = (
        new
        | jumped
        | ~same_floats(cur.cost, prev.cost[at])
        | (cur.next_hop != prev.next_hop[at])
        | (cur.seq != prev.seq[at])
        | (cur.request != prev.request[at])
    )
    if cur.plan is not None:
        settled_moved |= True if prev.plan is None else plan_differs(take_rows(prev.plan, at), cur.plan)
    settled_moved |= False if g.late is None else np.asarray(g.late, dtype=np.bool_)
    cur.changed = np.where(settled_moved, round_no, prev.changed[at])
    differs = (
        settled_moved
        | (cur.cls != prev.cls[at])
        | ~same_floats(cur.gamma, prev.gamma[at])
        | ~same_floats(cur.theta_d, prev.theta_d[at])
        | (cur.hops != prev.hops[at])
        | (cur.sense_version != prev.sense_version[at])
    )
    deg = np.diff(cur.offsets)
    differs |= deg != np.diff(prev.offsets)[at]
    same_deg = np.flatnonzero(~differs)  # and not new: a new robot's row differs
    same_lists = not hosted_changed and lists_kept
    if len(same_deg) and not same_lists:
        mine, owner = gather(cur.offsets, cur.nbr_ids, same_deg)
        theirs, _ = gather(prev.offsets, prev.nbr_ids, at[same_deg])
        differs[same_deg[np.bincount(owner[mine != theirs], minlength=len(same_deg)) > 0]] = True
    return cur, np.flatnonzero(differs), hosted_changed


def touched_rows(form: ReportForm | None, prev: ReportColumns, round_no: int, touched: I64, g: Given) -> I64:
    """every_row's differing rows when only the rows `touched` (and `late`) may differ from `prev`'s
    (the same robots, lists and readings' versions, round_no the one after prev's): those compared
    alone, and `prev` brought up to this round in place."""
    k = len(prev.ids)
    columns = (g.cls, g.gamma, g.theta_d, g.cost, g.next_hop, g.hops, g.seq, g.request, *(g.plan or ()))
    if len(g.ids) != k or any(len(c) != k for c in columns):
        raise ValueError("report batch: columns of different lengths")
    late = None if g.late is None else np.flatnonzero(np.asarray(g.late, dtype=np.bool_))
    at = union_rows(k, touched, *(() if late is None else (late,)))  # (ascending, once)
    cost: F64 = np.asarray(g.cost)[at].astype(np.float64)
    gamma: F64 = np.asarray(g.gamma)[at].astype(np.float64)
    theta: F64 = np.asarray(g.theta_d)[at].astype(np.float64)
    next_hop, hops = np.asarray(g.next_hop)[at].astype(np.int64), np.asarray(g.hops)[at].astype(np.int64)
    seq, request = np.asarray(g.seq)[at].astype(np.int64), np.asarray(g.request)[at].astype(np.bool_)
    cls = np.asarray(g.cls)[at].astype(np.int8)
    plan = None if g.plan is None or form is None else copied(form, take_rows(g.plan, at))
    if any(len(c) and c.max() > INT32 for c in (next_hop, hops)) or not fits(form, plan):
        raise ValueError("report batch: a round, id, hop count or reading version past int32")
    settled_moved = (
        ~same_floats(cost, prev.cost[at])
        | (next_hop != prev.next_hop[at])
        | (seq != prev.seq[at])
        | (request != prev.request[at])
    )
    if plan is not None:
        settled_moved |= True if prev.plan is None else plan_differs(take_rows(prev.plan, at), plan)
    if late is not None:
        settled_moved |= np.asarray(g.late, dtype=np.bool_)[at]
    differs = (
        settled_moved
        | (cls != prev.cls[at])
        | ~same_floats(gamma, prev.gamma[at])
        | ~same_floats(theta, prev.theta_d[at])
        | (hops != prev.hops[at])
    )
    prev.cls[at], prev.gamma[at], prev.theta_d[at], prev.cost[at] = cls, gamma, theta, cost
    prev.next_hop[at], prev.hops[at], prev.seq[at], prev.request[at] = next_hop, hops, seq, request
    if plan is not None and prev.plan is not None:
        for col, new in zip(prev.plan, plan, strict=True):
            col[at] = new
    prev.changed[at[settled_moved]] = round_no
    return at[differs]
