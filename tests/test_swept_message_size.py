"""The swept state message (agent/core/swept/wire.py) on real worlds: a typical robot's is at most 260
bytes, and the millimetre beams it carries are the very numbers every planner uses: the sender's own
node, a receiver, the batch core and the reference (sim_world/reference/swept.py robot_truths)."""

from __future__ import annotations

import statistics

import pytest

from agent.core.swept.node import SweptNode
from agent.core.swept.place import reading_box, scan_points, wire_scan
from agent.core.swept.wire import decode, encode
from deploy.experiments.swept.message_sizes import settled_sizes
from deploy.launch.memory.lockstep import planning_readings
from deploy.launch.memory.swept import SweptMemorySwarm
from sim_world.generated_worlds import generated_with_path
from sim_world.reference.swept import robot_truths
from sim_world.scenario import Scenario, load_scenario, parse_scenario
from sim_world.world import World

NOISY = {"sensing": {"scan": {"noise": 0.01, "seed": 7}}}


def _world(name: str) -> Scenario:
    if name == "fig11a":
        return load_scenario("fig11a_rotation_penalty")
    if name == "noisy":
        return parse_scenario(generated_with_path(60, 3) | NOISY)
    return parse_scenario(generated_with_path(300, 2))


# fig11a's 180 beams along its corridors' walls take about 200 bytes; its robots nearest the goal
# have a route per bin, each a different cost (10 bytes each), hence its largest
@pytest.mark.parametrize(("name", "largest"), [("fig11a", 360), ("generated", 260)])
def test_a_typical_robots_swept_message_is_at_most_260_bytes(name: str, largest: int) -> None:
    sizes, planned = settled_sizes(_world(name))
    assert planned
    assert statistics.median(sizes) <= 260 and max(sizes) <= largest


@pytest.mark.parametrize("name", ["fig11a", "noisy"])
def test_sender_receiver_batch_core_and_reference_plan_on_the_same_millimetre_beams(name: str) -> None:
    scn = _world(name).with_model("swept")
    world = World(scn)
    swarm = SweptMemorySwarm(world, scn.mission)
    swarm.step()
    readings = planning_readings(world)
    box, _, points = robot_truths(world, scn.obj, sensed=scn.noisy_scan)
    off_grid = 0
    for k, rid in enumerate(swarm.batch.ids.tolist()):
        reading = readings[rid]
        _, sent = SweptNode(rid, scn.mission).step(0, reading, {})
        heard = decode(encode(sent), 0, sent.seq)
        assert heard.scan == sent.scan == tuple(swarm.batch.scan[k].tolist()) == wire_scan(reading.scan)
        assert all(abs(b * 1000 - round(b * 1000)) < 1e-3 for b in heard.scan)  # whole millimetres
        assert scan_points(heard.scan, reading.scan_range) == points[rid]
        assert reading_box(reading, scn.obj) == box
        off_grid += sum(abs(b * 1000 - round(b * 1000)) > 1e-3 for b in reading.scan)
    assert off_grid > 0  # a world's beams are no whole millimetres, with noise or without
