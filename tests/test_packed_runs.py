"""agent/run/packed/runs.py: the arrays (`sources`, `alone`) against the rule robot by robot
(`source_of`), over random runs announced and gone."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.run.packed.runs import RemoteRuns


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.tuples(st.integers(0, 60), st.integers(0, 12), st.booleans()), max_size=12),
    st.lists(st.integers(0, 80), max_size=40),
)
def test_the_arrays_say_what_the_rule_says_robot_by_robot(events, ids) -> None:
    runs = RemoteRuns()
    robots = np.array(sorted(set(ids)), np.int64)
    for lo, width, present in events:
        runs.told(lo, lo + width, present)
        rule = [runs.source_of(j) for j in robots.tolist()]
        assert runs.sources(robots).tolist() == rule
        assert runs.alone(robots).tolist() == [j for j, s in zip(robots.tolist(), rule) if s == j]


def test_a_robot_speaks_through_the_run_that_holds_it_and_alone_once_it_went() -> None:
    runs = RemoteRuns()
    runs.told(10, 19, True)
    runs.told(30, 30, True)  # (a run of one is not announced by a process, but the rule holds)
    ids = np.array([5, 10, 19, 20, 30], np.int64)
    assert runs.sources(ids).tolist() == [5, ~10, ~10, 20, ~30]
    runs.told(10, 19, False)
    assert runs.alone(ids).tolist() == [5, 10, 19, 20]


def test_the_robots_of_a_run_that_went_are_absent_until_a_token_covers_them() -> None:
    runs = RemoteRuns()
    ids = np.array([3, 10, 15, 19, 25], np.int64)
    runs.told(20, 29, False)  # a run never seen: nothing went
    assert not runs.absent(ids, set()).any()
    runs.told(10, 19, True)
    runs.told(10, 19, False)
    assert runs.absent(ids, set()).tolist() == [False, True, True, True, False]
    assert runs.absent(ids, {15}).tolist() == [False, True, False, True, False]  # 15 speaks alone now
    assert runs.was_gone(15) and not runs.was_gone(25)
    runs.told(15, 19, True)  # its robots 15-19 came back in a run
    assert runs.absent(ids, set()).tolist() == [False, True, False, False, False]
