"""The robots' time to make way over Zenoh (deploy/observe/heeding.py), the clock as an argument: the
object goes over a robot's place only `grace` seconds after that robot was told there, and holds at
most `max_hold` seconds."""

from __future__ import annotations

import numpy as np

from agent.core.types import ObjectSpec
from deploy.observe.heeding import Heeding, covered

BOX = ObjectSpec(length=0.4, width=0.2)


def test_covered_is_the_rectangle_grown_by_the_margin() -> None:
    places = {1: (0.0, 0.0, 0.0), 2: (0.25, 0.0, 0.0), 3: (0.0, 0.15, 0.0), 4: (2.0, 2.0, 0.0)}
    at = np.array([[0.0, 0.0, 0.0]])
    assert covered(at, places, BOX, 0.0) == {1}
    assert covered(at, places, BOX, 0.06) == {1, 2, 3}
    turned = np.array([[0.0, 0.0, np.pi / 2]])  # the long side now along y
    assert covered(turned, places, BOX, 0.0) == {1, 3}
    assert covered(np.empty((0, 3)), places, BOX, 0.0) == set()


def test_a_robot_told_grace_ago_at_its_place_is_gone_over() -> None:
    h = Heeding(grace=0.5, max_hold=5.0)
    places = {7: (1.0, 1.0, 0.0)}
    assert h.holds([7], places, 0.0)  # never told
    h.tell([7], places, 0.1)
    assert h.holds([7], places, 0.4)
    assert not h.holds([7], places, 0.65)
    h.tell([7], places, 0.9)  # told again at the same place: the first notice counts
    assert not h.holds([7], places, 0.95)


def test_a_robot_that_moved_is_waited_for_where_it_is_now() -> None:
    h = Heeding(grace=0.5, max_hold=5.0)
    h.tell([7], {7: (1.0, 1.0, 0.0)}, 0.0)
    moved = {7: (1.2, 1.0, 0.0)}
    assert h.holds([7], moved, 1.0)  # told at its old place only
    h.tell([7], moved, 1.0)
    assert h.holds([7], moved, 1.2) and not h.holds([7], moved, 1.6)


def test_it_holds_at_most_max_hold_then_goes_on() -> None:
    h = Heeding(grace=0.5, max_hold=2.0)
    places = {3: (0.0, 0.0, 0.0)}
    assert h.holds([3], places, 10.0)  # a robot never told (it never heard)
    assert h.holds([3], places, 11.9)
    assert not h.holds([3], places, 12.1)
    assert not h.holds([], places, 12.2)
