"""The swept state message (agent/core/swept/wire.py) on real worlds: a typical robot's is at most 260
bytes, and the millimetre beams it carries are the very numbers every planner uses: the sender's own
node, a receiver, the batch core and the reference (sim_world/reference/swept.py robot_truths); in
signed mode the signature covers them."""

from __future__ import annotations

import statistics
from pathlib import Path

import pytest

from agent.core.swept.node import SweptMessage, SweptNode
from agent.core.swept.place import BINS, reading_box, scan_points, wire_scan
from agent.core.swept.wire import decode, encode
from agent.core.wire import WireError
from agent.signing.envelope import sign_core
from agent.signing.material import Roster, SigningKey, write_signing_material
from agent.signing.swept import SweptSigner, encode_swept_core, encode_swept_envelope, open_envelope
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


# fig11a's 180 beams along its corridors' walls take 100-130 bytes; its robots nearest the goal
# have a route per bin, each a different cost (9 bytes each), hence its largest
@pytest.mark.parametrize(("name", "median"), [("fig11a", 160), ("generated", 60)])
def test_every_robots_swept_message_is_at_most_260_bytes(name: str, median: int) -> None:
    sizes, planned = settled_sizes(_world(name))
    assert planned
    assert statistics.median(sizes) <= median and max(sizes) <= 260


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


def test_a_signed_swept_core_covers_every_byte_of_the_message_it_carries(tmp_path: Path) -> None:
    scn = parse_scenario(generated_with_path(30, 2)).with_model("swept")
    readings = World(scn).sense_all()
    rid, other = sorted(readings)[:2]
    roster = Roster.load(write_signing_material(tmp_path, [(f"robot-{i}", [i]) for i in (rid, other)], "sw"))
    key = SigningKey.load(tmp_path / f"robot-{rid}.sign")
    verifier = SweptSigner(
        other, roster, SigningKey.load(tmp_path / f"robot-{other}.sign"), scn.goal
    ).verifier
    msg = SweptMessage(5, (2.5,) * BINS, (3,) * BINS, 0, False, wire_scan(readings[rid].scan))
    state = encode(msg)
    core = encode_swept_core(rid, state, (None,) * BINS, readings[rid].neighbors)
    payload = encode_swept_envelope(sign_core(key, roster, core), None, [])
    assert open_envelope(verifier, payload, rid, 5, 0, check_sig=True).msg == msg
    # the last beam one millimetre on: the message still decodes, the signature no longer holds
    at = payload.index(state) + len(state) - 1
    moved = (
        payload[:at] + bytes([payload[at] + 2 if payload[at] < 0x7E else payload[at] - 2]) + payload[at + 1 :]
    )
    with pytest.raises(WireError) as info:
        open_envelope(verifier, moved, rid, 5, 0, check_sig=True)
    assert info.value.reason == "signature"
