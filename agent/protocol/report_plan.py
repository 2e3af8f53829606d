"""A model's own columns in a report batch (agent/protocol/report_batch.py): a model whose report says
more than one cost per robot (its ReportForm) sends them beside the common columns, each of a fixed
width a row."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from agent.core.columns import same_floats
from agent.core.models import ReportForm

I64 = npt.NDArray[np.int64]
Bools = npt.NDArray[np.bool_]

Plan = tuple[np.ndarray, ...]  # a model's own columns (ReportForm.columns), each (rows, width)


def copied(form: ReportForm, plan: Plan) -> Plan:
    """plan as float64 and int64 copies (the caller may reuse its arrays), each (rows, width)."""
    if len(plan) != len(form.columns):
        raise ValueError(f"report batch: {len(plan)} model columns, its form has {len(form.columns)}")
    return tuple(
        np.array(col, dtype=np.float64 if np.dtype(dtype).kind == "f" else np.int64).reshape(-1, width)
        for col, (_, dtype, width) in zip(plan, form.columns, strict=True)
    )


def plan_differs(a: Plan, b: Plan) -> Bools:
    """Per row: does any entry of any model column differ (NaN equal to NaN)?"""
    out = np.zeros(len(a[0]) if a else 0, dtype=np.bool_)
    for x, y in zip(a, b, strict=True):
        out |= np.any(~same_floats(x, y) if x.dtype.kind == "f" else x != y, axis=1)
    return out


def take_rows(plan: Plan, rows: I64 | slice) -> Plan:
    return tuple(col[rows] for col in plan)


def fits(form: ReportForm | None, plan: Plan | None) -> bool:
    """Does every integer model column fit its wire dtype?"""
    if form is None or plan is None:
        return True
    for (_, dtype, _), col in zip(form.columns, plan, strict=True):
        kind = np.dtype(dtype)
        if (
            kind.kind == "i"
            and col.size
            and (col.max() > np.iinfo(kind).max or col.min() < np.iinfo(kind).min)
        ):
            return False
    return True
