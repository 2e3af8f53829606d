"""The monitor's give-up rule (deploy/observe/patience.py), time as an argument: --max-wait counts from
the latest of the start, the last event and the carried object's last progress."""

from __future__ import annotations

from deploy.observe.patience import Patience


def test_not_started_it_never_gives_up() -> None:
    p = Patience(10.0)
    p.progress(5.0)
    assert not p.expired(1e9)


def test_from_the_start_as_before() -> None:
    p = Patience(10.0)
    p.start(100.0)
    assert not p.expired(110.0) and p.expired(110.5)
    assert p.reason() == "10 s after the start"


def test_an_object_making_progress_is_never_cut_off() -> None:
    p = Patience(10.0)
    p.start(0.0)
    for t in range(1, 500):  # a transport of 500 s, progress every second
        p.progress(float(t))
        assert not p.expired(t + 0.5)
    assert not p.expired(508.0) and p.expired(509.5)  # then max_wait from the last progress
    assert p.reason() == "10 s after the object's last progress"


def test_the_latest_counts_and_nothing_goes_back() -> None:
    p = Patience(10.0)
    p.start(50.0)
    p.progress(40.0)  # a tree change before the start: not progress of this run
    assert p.since == 50.0 and p.after == "the start"
    p.event(55.0)
    p.progress(54.0)
    assert (p.since, p.after) == (55.0, "the last event")
    p.progress(58.0)
    assert (p.since, p.after) == (58.0, "the object's last progress")
    assert p.expired(68.5)


def test_a_tree_that_never_settles_while_the_object_stands_buys_at_most_max_wait() -> None:
    p = Patience(10.0)
    p.start(0.0)
    p.progress(20.0)  # the object's last move
    for t in range(21, 200):  # then the tree changes every second, forever
        p.tree_changed(float(t))
    assert p.since == 30.0 and p.expired(40.5)  # max_wait of re-forming, then max_wait to give up
    p.progress(45.0)  # it moves again: the clock counts from there
    p.tree_changed(50.0)
    assert p.since == 50.0 and not p.expired(59.0)


def test_before_the_object_sets_off_tree_changes_count_from_the_start() -> None:
    p = Patience(10.0)
    p.start(0.0)
    p.tree_changed(8.0)
    assert p.since == 8.0
    p.tree_changed(11.0)  # more than max_wait after the start, the object not moved: no progress
    assert p.since == 8.0 and p.expired(18.5)
