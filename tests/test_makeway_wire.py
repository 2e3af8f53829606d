"""Robots making way over Zenoh (docs/transport.md, "Robots make way"), without Zenoh: the object's
notice on the reading's wire, the world service putting the object's sweep into the readings it
pushes, its actuator requests (agent/protocol/notice.py, sim_world/transport/served.py), and the
runtimes' part (agent/run/makeway.py). The run over Zenoh is tests/test_transport_run.py's."""

from __future__ import annotations

import math

import msgpack
import pytest

from agent.core.fields import MessageError
from agent.core.makeway import plan_reading, where_to
from agent.protocol.keys import Keys
from agent.protocol.messages import decode_reading, encode_reading, pack
from agent.protocol.notice import encode_notice, move_request
from agent.run.makeway import MakingWay
from sim_world.carried_view import CarriedObject
from sim_world.scenario import load_scenario
from sim_world.world import World
from tests.test_transport_run import offline_world

K = Keys("t")


def carried_world(name: str = "fig11a_rotation_penalty") -> tuple[World, CarriedObject]:
    world = World(load_scenario(name).with_model("swept"))
    x, y, _ = world.pose(world.scenario.start)
    carried = CarriedObject(world.scenario.obj, (x, y, 0.3), ((x + 0.05, y, 0.3), (x + 0.1, y, 0.35)), 8)
    world.set_carried(carried)
    return world, carried


def test_a_reading_carries_the_objects_notice_on_the_wire_as_the_world_made_it() -> None:
    world, _ = carried_world()
    readings = world.sense_all()
    told = [r for r in readings.values() if r.carried is not None]
    assert told and any(r.carried.hidden for r in told if r.carried is not None)
    for r in readings.values():
        assert decode_reading(encode_reading(r, 5, 7)).reading == r
    plain = World(load_scenario("fig11a_rotation_penalty")).sense_all()[0]
    assert b"ca" not in encode_reading(plain, 5, 7)  # a reading without the object is what it was


def test_a_notice_the_world_would_not_send_is_refused_in_one_line() -> None:
    world, _ = carried_world()
    r = next(r for r in world.sense_all().values() if r.carried is not None and r.carried.hidden)
    assert r.carried is not None
    good = encode_notice(r.carried)
    m = msgpack.unpackb(encode_reading(r, 5, 7), raw=False)
    for bad, why in (
        ([*good[:7]], "8 fields"),
        ([0.1, 0.2, *good[2:]], "width <= length"),
        ([*good[:2], [0, 0], *good[3:]], "not \\[x, y, theta\\]"),
        ([*good[:4], -1, *good[5:]], "rounds"),
        ([*good[:5], float("nan"), *good[6:]], "not a finite number"),
        ([*good[:7], [[len(r.scan), 0.1]]], "hidden beam"),
        ([*good[:7], [[0, 0.1], [0, 0.1]]], "hidden beam"),
        ([*good[:7], [[0, r.scan_range + 1]]], "hidden beam"),
    ):
        with pytest.raises(MessageError, match=why):
            decode_reading(pack(m | {"ca": bad}))


def test_the_world_service_puts_the_objects_sweep_into_the_readings_it_pushes(tmp_path) -> None:
    scn = load_scenario("fig11a_rotation_penalty").with_model("swept")
    svc, journal = offline_world(scn, tmp_path / "world.journal")
    x, y, _ = svc.world.pose(scn.start)
    before = dict(svc.sense_version)
    n = len(svc.hub.puts)
    record = {"round": 3, "pose": [x, y, 0.3], "status": "moving", "sweep": [[x + 0.05, y, 0.3]], "rounds": 8}
    svc.admin("object", record)
    pushed = {k: decode_reading(p) for k, p in svc.hub.puts[n:] if k.startswith(f"{K.base}/world/sense/")}
    assert pushed and any(u.reading is not None and u.reading.carried is not None for u in pushed.values())
    news = msgpack.unpackb(svc.hub.puts[-1][1], raw=False)  # the announcement names the changed readings
    flat = news["sv"]
    assert {K.sense(r) for r in flat[::2]} == set(pushed) and all(
        v > before[r] for r, v in zip(flat[::2], flat[1::2])
    )
    with pytest.raises(ValueError, match="field 'sweep'"):
        svc.admin("object", record | {"sweep": [[0, 0]]})
    svc.admin(
        "object", record | {"round": 4, "status": "arrived", "sweep": []}
    )  # set down: out of the readings
    assert all(r.carried is None for r in svc.world.sense_all().values())
    svc.admin("object", record | {"round": 5})
    journal.close()
    again, journal = offline_world(scn, tmp_path / "world.journal")  # a restarted world has it again
    journal.close()
    assert again.world.carried == svc.world.carried and again.sense_version == svc.sense_version


def test_the_world_moves_a_robot_on_its_own_request_only_from_where_it_stood(tmp_path) -> None:
    scn = load_scenario("fig11a_rotation_penalty")
    svc, journal = offline_world(scn, tmp_path / "world.journal")
    x, y, h = svc.world.pose(3)
    sv = svc.sense_version[3]
    svc._on_actuator((K.actuator(3), pack(move_request(0.1, 0.0, 0.0, sv))))
    assert svc.world.pose(3) == pytest.approx((x + 0.1 * math.cos(h), y + 0.1 * math.sin(h), h))
    assert svc.ops[-1] == {"op": "move", "id": 3, "x": 0.1, "y": 0.0, "heading": 0.0}
    moved = svc.world.pose(3)
    for key, payload, why in (
        (K.actuator(3), pack(move_request(0.1, 0.0, 0.0, sv)), "stale"),  # planned before it moved
        (K.actuator(3), pack(move_request(0.1, 0.0, 0.0, svc.world.version + 1)), "ahead"),
        (K.actuator(3), b"\xc1", "payload"),
        (K.actuator(3), pack({"v": 1, "sv": sv, "x": float("inf"), "y": 0.0, "heading": 0.0}), "payload"),
        (f"{K.base}/actuator/x", pack(move_request(0.1, 0.0, 0.0, sv)), "key"),
        (K.actuator(999), pack(move_request(0.1, 0.0, 0.0, sv)), "world"),  # no such robot
    ):
        svc._on_actuator((key, payload))
        assert svc.moves.refused[why] >= 1, why
    assert svc.world.pose(3) == moved
    journal.close()
    again, journal = offline_world(scn, tmp_path / "world.journal")
    journal.close()
    assert again.world.pose(3) == moved


class Recorder:
    def __init__(self) -> None:
        self.goals: list[tuple[float, float, float]] = []

    def move_to(self, x: float, y: float, heading: float) -> None:
        self.goals.append((x, y, heading))


def test_a_robot_under_the_sweep_asks_its_actuator_once_per_reading_and_plans_without_the_object() -> None:
    world, _ = carried_world()
    readings = world.sense_all()
    movers = [rid for rid, r in readings.items() if where_to(r) is not None]
    assert movers
    made: dict[int, Recorder] = {}
    way = MakingWay(lambda rid: made.setdefault(rid, Recorder()))
    for rid, r in readings.items():
        assert way.planned(rid, r) == plan_reading(r)
    assert sorted(made) == sorted(movers) and way.moves == len(movers)
    for rid in movers:
        goal = where_to(readings[rid])
        assert goal is not None and made[rid].goals == [(*goal, 0.0)]
    assert MakingWay(None).planned(movers[0], readings[movers[0]]) == plan_reading(readings[movers[0]])
