"""A check of a batch core's `touched` (agent/core/columns.py Hosted): after every step, each row of
its outcome that differs from the step before's must be among the rows it names. The consumers trust
it (the report batches, the delta batches, the held table); a changed row it leaves out would go
unreported, unsent or unheld."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from agent.core.columns import Columns, Hosted


def _arrays(out: Any) -> list[np.ndarray]:
    """Every column of a round's outcome (a dataclass of arrays and Columns), one row per robot."""
    arrays: list[np.ndarray] = []
    for f in dataclasses.fields(out):
        value = getattr(out, f.name)
        if isinstance(value, Columns):
            arrays += [getattr(value, c) for c in value.columns]
        else:
            arrays.append(value)
    return arrays


def rows_that_differ(now: Any, before: Any) -> np.ndarray:
    """Per robot: does any column of `now` differ from `before`'s (NaN equal to NaN)?"""
    out = np.zeros(len(_arrays(now)[0]), bool)
    for a, b in zip(_arrays(now), _arrays(before), strict=True):
        same = (a == b) | (np.isnan(a) & np.isnan(b)) if a.dtype.kind == "f" else a == b
        out |= ~same.reshape(len(a), -1).all(axis=1)
    return out


class TouchedCheck:
    """Fed every step's outcome of one batch core (`see`), fails on a row changed but not touched."""

    def __init__(self) -> None:
        self._last: Any = None
        self._ids: np.ndarray | None = None
        self.hinted = 0  # steps that named their rows (not None): the check had something to check

    def see(self, nodes: Hosted, out: Any) -> None:
        touched = nodes.touched
        if touched is not None:
            assert self._last is not None and self._ids is not None, "rows named with no step before"
            assert np.array_equal(self._ids, nodes.ids), "rows named across a change of the robots"
            assert np.all(np.diff(touched) > 0), "touched rows not ascending"
            missed = np.flatnonzero(
                rows_that_differ(out, self._last) & ~np.isin(np.arange(len(nodes.ids)), touched)
            )
            assert not len(missed), f"rows {missed.tolist()} changed but were not named"
            self.hinted += 1
        self._last, self._ids = out.copy(), nodes.ids.copy()
