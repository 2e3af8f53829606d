"""The per-round passes that follow a batch core's touched rows (agent/core/columns.py Hosted), each run
twice on the same inputs: with the rows, and on a copy without them (every row compared, the simple
path), and held to the same output and the same state after; and every step of the batch cores held
to their touched rows (tests/touched.py). `hinted(monkeypatch)` patches them all for a test's runs."""

from __future__ import annotations

import copy
from collections import Counter
from typing import Any

import numpy as np
import pytest

from agent.core.paper.batch import BatchNodes
from agent.core.swept.batch import BatchSwept
from agent.protocol.report_batch import ReportBatcher
from agent.run.packed.delta import Outbox
from agent.run.packed.held import Held
from tests.touched import TouchedCheck


def same(a: Any, b: Any) -> bool:
    """a and b hold the same, numpy arrays compared by value (NaN equal to NaN), objects by their fields."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape or a.dtype != b.dtype:
            return False
        return bool(np.array_equal(a, b, equal_nan=a.dtype.kind == "f"))
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if hasattr(a, "__dict__") and not callable(a):
        return type(a) is type(b) and same(vars(a), vars(b))
    return bool(a == b) or a is b


def _twin(monkeypatch: pytest.MonkeyPatch, cls: type, name: str, hint: str, counts: Counter[str]) -> None:
    """cls.name(self, ..., hint=rows) against a copy of self called with hint=None."""
    orig = getattr(cls, name)

    def twinned(self: Any, *args: Any, **kw: Any) -> Any:
        if kw.get(hint) is None:
            return orig(self, *args, **kw)
        plain = copy.deepcopy(self)
        want = orig(plain, *args, **{**kw, hint: None})
        got = orig(self, *args, **kw)
        assert same(got, want), f"{cls.__name__}.{name}: another outcome with the touched rows"
        assert same(self, plain), f"{cls.__name__}.{name}: another state with the touched rows"
        counts[f"{cls.__name__}.{name}"] += 1
        return got

    monkeypatch.setattr(cls, name, twinned)


def hinted(monkeypatch: pytest.MonkeyPatch) -> Counter[str]:
    """Patch every consumer of the touched rows and the batch cores' step_held; the calls checked, by name."""
    counts: Counter[str] = Counter()
    _twin(monkeypatch, ReportBatcher, "encode", "touched", counts)
    _twin(monkeypatch, Outbox, "rows", "touched", counts)
    _twin(monkeypatch, Held, "put_own", "touched", counts)
    checks: dict[int, TouchedCheck] = {}
    for core in (BatchNodes, BatchSwept):
        orig = core.step_held

        def step_held(self: Any, held: Any, changed: Any, orig: Any = orig) -> Any:
            out = orig(self, held, changed)
            checks.setdefault(id(self), TouchedCheck()).see(self, out)
            counts["step_held"] += 1
            return out

        monkeypatch.setattr(core, "step_held", step_held)
    return counts
