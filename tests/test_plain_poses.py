"""The scenario reader's fast paths against the one-by-one checks they stand beside: sim_world/checks.py
plain_poses (a list of plain poses at once) and sim_world/fields.py nesting_depth (level by level)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_world.checks import MAX_COORDINATE, ScenarioError, plain_poses, poses_one_by_one
from sim_world.fields import nesting_depth

coordinates = st.one_of(
    st.floats(-12.0, 12.0),
    st.sampled_from([-10.0, 10.0, 0.0, 5.0]),  # on the bounds' edges: not strictly inside
    st.integers(-12, 12),
    st.sampled_from(
        [math.nan, math.inf, -math.inf, MAX_COORDINATE, -MAX_COORDINATE, 1e6 + 1, 10**400, 2**70]
    ),
    st.sampled_from([True, False, None, "1.0", [1.0], 0.5]),
)
rows = st.one_of(
    st.lists(coordinates, min_size=3, max_size=3),
    st.lists(st.floats(-9.0, 9.0), min_size=3, max_size=3),  # the usual row: most lists are all plain
    st.lists(coordinates, max_size=4),
    st.tuples(st.floats(-9, 9), st.floats(-9, 9), st.floats(-9, 9)),
    st.just({"x": 1.0}),
)
bounds = st.one_of(st.none(), st.just((-10.0, -10.0, 10.0, 10.0)), st.just((0.0, 0.0, 5.0, 5.0)))


def _one_by_one(value: list[Any], b: Any) -> tuple[Any, ...] | str:
    try:
        return poses_one_by_one(value, "robots", b)
    except ScenarioError as exc:
        return f"refused: {exc}"


@settings(max_examples=400, deadline=None)
@given(st.lists(rows, max_size=6), bounds)
def test_plain_poses_are_the_poses_the_one_by_one_checks_give(value, b):
    fast = plain_poses(value, b)
    slow = _one_by_one(value, b)
    if fast is not None:  # taken only where every row passes, with the same numbers and types
        assert fast == slow
        assert all(type(c) is float for p in fast for c in p)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(-9, 9), st.floats(-9, 9), st.floats(-3, 3)), max_size=20))
def test_plain_rows_inside_the_bounds_take_the_fast_path(value):
    value = [list(r) for r in value]
    assert plain_poses(value, (-10.0, -10.0, 10.0, 10.0)) == poses_one_by_one(
        value, "r", (-10.0, -10.0, 10.0, 10.0)
    )


def _depth(value: Any) -> int:
    """The specification: how deep lists and mappings nest, recursively."""
    if isinstance(value, Mapping):
        return 1 + max((_depth(v) for v in value.values()), default=0)
    if isinstance(value, list):
        return 1 + max((_depth(v) for v in value), default=0)
    return 0


documents = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(), st.floats(), st.text(max_size=3)),
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=2), inner, max_size=3)
    ),
    max_leaves=30,
)


@settings(max_examples=300, deadline=None)
@given(documents, st.integers(0, 6))
def test_nesting_depth_is_the_depth_counted_up_to_one_past_the_limit(value, limit):
    assert nesting_depth(value, limit) == min(_depth(value), limit + 1)


@pytest.mark.parametrize("depth", [0, 1, 25, 5000])
def test_a_deep_document_is_measured_without_recursion(depth):
    value: Any = 1.0
    for _ in range(depth):
        value = [value]
    assert nesting_depth(value, 20) == min(depth, 21)


@pytest.mark.parametrize(
    "row",
    [[-10.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, -10.0, 0.0], [0.0, 10.0, 0.0], [0, 0, True], [0, 0, 2e6]],
)
def test_a_row_on_the_bounds_edge_or_not_plain_is_left_to_the_one_by_one_checks(row):
    rows = [[1.0, 2.0, 0.5], row]
    assert plain_poses(rows, (-10.0, -10.0, 10.0, 10.0)) is None
    with pytest.raises(ScenarioError, match=r"robots\[1\]"):
        poses_one_by_one(rows, "robots", (-10.0, -10.0, 10.0, 10.0))
