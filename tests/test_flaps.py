"""deploy/experiments/flaps.py: what it counts as a flap, and one carried run measured."""

from __future__ import annotations

from deploy.experiments.flaps import Flaps, run


def test_a_flap_is_a_next_hop_changed_between_two_rounds_of_transport() -> None:
    f = Flaps()
    f.take({1: 2, 2: 3, 3: None}, moving=False)  # not moving yet: nothing counted
    f.take({1: 2, 2: 3, 3: None}, moving=True)  # the first moving round has nothing to compare with
    f.take({1: 3, 2: 3, 3: None}, moving=True)  # robot 1 flapped
    f.take({1: 3, 2: 1, 4: 2}, moving=True)  # 2 flapped; 3 left and 4 came: neither counts
    assert (f.changes, f.robot_rounds, f.rounds) == (2, 5, 2)
    assert f.per_100() == 40.0
    f.take({1: 1, 2: 1}, moving=False)  # arrived: the next moving round starts afresh
    f.take({1: 2, 2: 1}, moving=True)
    assert (f.changes, f.robot_rounds) == (2, 5)
    assert Flaps().per_100() is None


def test_a_carried_run_is_measured_while_the_object_moves() -> None:
    r = run("fig11a_rotation_penalty", "swept", 1, 0.0)
    assert r["status"] == "arrived" and r["rounds"] > 0 and r["flaps"] is not None and r["flaps"] >= 0.0
