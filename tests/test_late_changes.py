"""A robot whose own message was lost counts as changed until it is delivered (agent/run/packed/late.py):
a round in which its receivers hold another message than its own, or got a new one, is a change
round for the judge, so QUIET_ROUNDS quiet rounds mean its neighbours have stepped on its latest
message. Once, a 24-robot
run at loss 0.2 was judged settled with one robot's cost 0.05 above the reference: a change of a
neighbour's had been lost three rounds in a row."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from test_report_batch import columns, node
from worlds import random_scenario

from agent.core.columns import Bools, Columns
from agent.protocol.report_batch import ReportBatcher, decode_report_batch
from agent.protocol.reports import ChangeRound
from agent.run.packed.late import LateChanges
from deploy.launch.memory import paper as memory_paper
from deploy.launch.memory.lockstep import outcome
from deploy.launch.memory.paper import MemorySwarm
from sim_world.reference.paper import compare, plan
from sim_world.scenario import parse_scenario
from sim_world.world import World


@dataclass
class Said(Columns):
    """One small integer per robot stands for its message."""

    columns: ClassVar[tuple[str, ...]] = ("v",)
    v: np.ndarray

    def differs(self, other: Said) -> Bools:
        return self.v != other.v


def _ids(n: int) -> np.ndarray:
    return np.arange(n, dtype=np.int64)


def test_a_change_lost_three_times_counts_until_it_is_sent():
    late: LateChanges[Said] = LateChanges()
    ids = _ids(2)
    msgs = [Said(np.array([0, 0])), Said(np.array([1, 0]))]  # robot 0 changes at round 1
    sent = [np.array([True, True]), np.array([False, True])]
    assert late.late(ids, sent[0], lambda: msgs[0], lambda: None) is None
    marks = [late.late(ids, sent[1], lambda: msgs[1], lambda: msgs[0])]
    for _ in range(2):  # lost twice more, unchanged
        marks.append(late.late(ids, np.array([False, True]), lambda: msgs[1], lambda: msgs[1]))
    assert [m is not None and m.tolist() for m in marks] == [[True, False]] * 3
    got = late.late(ids, np.array([True, True]), lambda: msgs[1], lambda: msgs[1])
    assert got is not None and got.tolist() == [True, False]
    # all delivered again: nothing owed, nothing late
    assert late.late(ids, np.array([True, True]), lambda: msgs[1], lambda: msgs[1]) is None


def test_a_lost_message_that_said_what_was_delivered_owes_nothing():
    late: LateChanges[Said] = LateChanges()
    ids = _ids(1)
    same = Said(np.array([4]))
    assert late.late(ids, np.array([True]), lambda: same, lambda: None) is None
    assert late.late(ids, np.array([False]), lambda: same, lambda: same) is None
    assert late.late(ids, np.array([True]), lambda: same, lambda: same) is None


def test_robots_that_stay_keep_what_they_owe_when_others_join_or_leave():
    late: LateChanges[Said] = LateChanges()
    late.late(_ids(3), np.array([True, True, True]), lambda: Said(np.array([0, 0, 0])), lambda: None)
    late.late(_ids(3), np.array([True, False, True]), lambda: Said(np.array([0, 5, 0])),
              lambda: Said(np.array([0, 0, 0])))  # fmt: skip
    ids = np.array([1, 2, 7], dtype=np.int64)  # robot 0 left, robot 7 joined
    got = late.late(ids, np.array([True, True, True]), lambda: Said(np.array([5, 0, 3])), lambda: None)
    assert got is not None and got.tolist() == [True, False, False]


def _rounds(n: int) -> st.SearchStrategy[list[tuple[list[int], list[bool]]]]:
    row = st.tuples(
        st.lists(st.integers(0, 2), min_size=n, max_size=n), st.lists(st.booleans(), min_size=n, max_size=n)
    )
    return st.lists(row, min_size=1, max_size=30)


@settings(max_examples=300, deadline=None)
@given(st.integers(1, 4).flatmap(_rounds))
def test_every_change_in_what_receivers_hold_is_a_change_round(rounds):
    """Rounds of (each robot's message, is it sent). A robot counts as changed in a round when its
    message differs from its previous round's (what the reports' changed round says) or late says so;
    in every round after which its receivers hold another message than its own, or in which what they
    hold became another, that round must count as changed."""
    n = len(rounds[0][0])
    ids = _ids(n)
    late: LateChanges[Said] = LateChanges()
    held: list[int | None] = [None] * n
    prev: Said | None = None
    for values, sends in rounds:
        said, sent = Said(np.array(values)), np.array(sends)
        before = prev
        marks = late.late(ids, sent, lambda s=said: s, lambda b=before: b)
        for k in range(n):
            changed = prev is None or said.v[k] != prev.v[k] or (marks is not None and marks[k])
            if sent[k] and held[k] != said.v[k]:
                assert changed or held[k] is None, (k, values, sends)
                held[k] = int(said.v[k])
            assert changed or held[k] in (None, said.v[k]), (k, values, sends)
        prev = said


def test_a_late_row_counts_as_changed_in_the_report_batch_and_alone():
    b = ReportBatcher(0, 9, report_every=100, full_every=100)
    rows = [node(i) for i in range(3)]
    for r in range(5):
        b.encode(r, **columns(rows))
    d = decode_report_batch(b.encode(5, **columns(rows), late=np.array([False, True, False])) or b"", 0, 9)
    assert d.ids.tolist() == [1] and d.changed.tolist() == [5]
    change = ChangeRound()
    for r in range(5):
        assert change.see(node(0, r)) == 0
    assert change.see(node(0, 5), late=True) == 5
    assert change.see(node(0, 6)) == 5


def _lossy_outcomes(seeds: range, p: float = 0.5) -> list[list[str]]:
    """Per seed: how a lock-step run that loses each delivery with probability p from its first round,
    once judged settled, differs from the reference tree."""
    problems = []
    for seed in seeds:
        scn = parse_scenario(random_scenario(seed, 40, 0.5, 0.0, "euclidean", False))
        swarm = MemorySwarm(World(scn), scn.mission, seed=seed)
        swarm.loss = p
        done = outcome(swarm, 0.0, (*swarm.run_until_settled(max_rounds=2000), []))
        assert done.converged
        problems.append(compare(done.result(World(scn)), plan(World(scn), scn.obj, scn.cost, scn.goal)))
    return problems


def test_a_lossy_lock_step_run_judged_settled_is_the_reference_tree(monkeypatch):
    assert _lossy_outcomes(range(6)) == [[]] * 6
    # without the rule, the judge takes a tree whose changes some receivers never got
    monkeypatch.setattr(memory_paper, "owing", lambda *args: 0)
    assert any(_lossy_outcomes(range(6)))
