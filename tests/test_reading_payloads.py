"""The world service's reading payloads made as columns (sim_world/reading_payloads.py) are, byte for
byte, encode_reading of the world's own readings: the specification (World.sense_all, then
agent/protocol/messages.py encode_reading robot by robot)."""

from __future__ import annotations

import dataclasses
import math

import msgpack
import numpy as np
import pytest

from agent.protocol.keys import Keys
from agent.protocol.messages import encode_reading
from sim_world.carried_view import CarriedObject
from sim_world.reading_payloads import _neighbour_records, bodies, payload
from sim_world.scenario import load_scenario, parse_scenario, shipped_scenarios
from sim_world.service import WorldService
from sim_world.world import World

EPOCH = 2**62 + 12345  # a uint64 on the wire, as the service's are


def assert_same_payloads(world: World) -> None:
    got = bodies(world)
    want = world.sense_all()
    assert list(got) == list(want)
    for rid, reading in want.items():
        assert payload(got[rid], world.version, EPOCH) == encode_reading(reading, world.version, EPOCH), rid


def scan_world(noise: float = 0.01, **changes: object) -> World:
    data = load_scenario("fig8_doors").to_json()
    data["sensing"] = {"scan": {"beams": 36, "max_range": 1.7, "noise": noise}}
    return World(dataclasses.replace(parse_scenario(data), **changes), epoch=3)


@pytest.mark.parametrize("name", shipped_scenarios())
def test_every_shipped_worlds_payloads_are_its_readings_encoded(name):
    world = World(load_scenario(name), epoch=5)
    assert_same_payloads(world)
    for door in world.door_names():  # each door the other way
        world.set_door(door, not world.door_closed(door))
        assert_same_payloads(world)


def test_scans_with_and_without_noise_and_a_neighbour_limit():
    assert_same_payloads(scan_world())
    assert_same_payloads(scan_world(noise=0.0))
    assert_same_payloads(scan_world(max_neighbours=3))


def test_robots_removed_added_moved_and_the_carried_object_near_some():
    world = scan_world()
    world.remove_robot(4)
    rid = world.add_robot(*world.pose(7)[:2], 0.5)
    x, y, _ = world.pose(rid)
    world.move_robot(11, x + 0.1, y, -2.0)
    assert_same_payloads(world)
    sweep = tuple((x + 0.05 * j, y, 0.3 + 0.1 * j) for j in range(1, 5))
    world.set_carried(CarriedObject(world.scenario.obj, (x, y, 0.3), sweep, 8))
    assert sum(r.carried is not None for r in world.sense_all().values()) > 1
    assert_same_payloads(world)


def test_neighbour_records_of_ids_of_every_size_are_msgpacks():
    ids = np.array([0, 1, 127, 128, 255, 256, 65535, 65536, 99_999, 2**31 + 7], dtype=np.int64)
    rng = np.random.default_rng(1)
    r, b, h = (rng.normal(size=len(ids)) for _ in range(3))
    b[0], h[1] = -0.0, math.pi
    records, ends = _neighbour_records(ids, r, b, h)
    want = [msgpack.packb([int(i), float(x), float(y), float(z)]) for i, x, y, z in zip(ids, r, b, h)]
    assert records == b"".join(want)
    assert ends.tolist() == np.cumsum([len(w) for w in want]).tolist()


class _Silent:
    """A hub whose session takes every put and does nothing."""

    def __init__(self) -> None:
        self.session = self

    def put(self, key: str, payload: bytes, **kw: object) -> None:
        pass


def test_the_service_tells_the_robots_whose_readings_changed_and_only_them():
    """The service compares the bodies' bytes where it compared the readings: the same robots change
    (and get the change's version) as by the readings themselves."""
    service = WorldService(load_scenario("fig8_doors"), _Silent(), Keys("t"))  # type: ignore[arg-type]
    world = service.world
    before = world.sense_all()
    ops = [{"op": "door", "name": world.door_names()[0], "closed": True}, {"op": "remove", "id": 3}]
    x, y, h = world.pose(20)
    ops += [
        {"op": "move", "id": 20, "x": x + 0.2, "y": y, "heading": h},
        {"op": "add", "x": x, "y": y + 0.1, "heading": 1.0},
    ]
    for op in ops:
        service.admin(op["op"], {k: v for k, v in op.items() if k != "op"})
        after = world.sense_all()
        expected = {r for r in before.keys() | after.keys() if before.get(r) != after.get(r)}
        assert set(service.changed_now) == expected
        for rid in after:
            payload_now = encode_reading(after[rid], service.sense_version[rid], service.epoch)
            assert service._payloads[rid] == payload_now
        before = after
