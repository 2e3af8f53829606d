"""The range scan (scenario `sensing.scan`, sim_world/world.py): its values against an independent
shapely ray cast, its noise, its scenario block, its payload, and its way to the agents: in memory, over
Zenoh (sense and sense_bulk), recorded and replayed. Without a scan block nothing changes."""

from __future__ import annotations

import asyncio
import base64
import json
import math
import time
from typing import Any

import msgpack
import numpy as np
import pytest
import shapely
import zenoh
from shapely.geometry import Point, Polygon, box

from agent.core.limits import MAX_BEAMS
from agent.core.types import NeighborObs, SensorReading
from agent.protocol.keys import Keys
from agent.protocol.messages import (
    MessageError,
    decode_reading,
    decode_readings,
    encode_mission,
    encode_reading,
    encode_readings,
    pack,
)
from agent.run.replay import FORMAT, ReplaySensors, load_sensor_log
from agent.zenoh.config import make_config
from agent.zenoh.hub import Hub
from agent.zenoh.world_sensors import BulkWorldSensors, WorldServiceSensors
from deploy.launch.supervisor import free_port
from sim_world.generated_worlds import generated_scenario
from sim_world.local_sensors import WorldSensors
from sim_world.scenario import Scan, ScenarioError, default_scan, load_scenario, parse_scenario
from sim_world.service import WorldService, world_from_truth
from sim_world.world import World, _gaussian

TWO_PI = 2.0 * math.pi


def rect(x0: float, y0: float, x1: float, y1: float) -> list[list[float]]:
    return [[x0, y0], [x1, y0], [x1, y1], [x0, y1]]


def random_scenario(
    seed: int, *, beams: int = 36, max_range: float = 2.0, noise: float = 0.0
) -> dict[str, Any]:
    """A 6 x 5 m arena with random boxes and triangles, one closed and one open door, and robots
    anywhere (some inside obstacles)."""
    rng = np.random.default_rng(seed)
    obstacles = []
    for _ in range(6):
        x, y = rng.uniform(0.5, 5.5), rng.uniform(0.5, 4.5)
        w, h = rng.uniform(0.1, 1.0, size=2)
        obstacles.append(rect(x, y, x + w, y + h))
    for _ in range(3):
        c = rng.uniform([0.5, 0.5], [5.5, 4.5])
        obstacles.append((c + rng.uniform(-0.6, 0.6, size=(3, 2))).tolist())
    obstacles = [p for p in obstacles if Polygon(p).is_valid and Polygon(p).area > 1e-3]
    robots = np.column_stack(
        [rng.uniform(0.01, 5.99, 80), rng.uniform(0.01, 4.99, 80), rng.uniform(-4, 4, 80)]
    )
    return {
        "name": f"scan-{seed}",
        "bounds": [0, 0, 6, 5],
        "obstacles": obstacles,
        "doors": [
            {"name": "shut", "polygon": rect(2.0, 0.0, 2.1, 1.5), "closed": True},
            {"name": "open", "polygon": rect(4.0, 3.5, 4.1, 5.0), "closed": False},
        ],
        "object": {"length": 0.4, "width": 0.2},
        "comm_range": 1.0,
        "robots": robots.tolist(),
        "goal": 0,
        "start": 1,
        "sensing": {"scan": {"beams": beams, "max_range": max_range, "noise": noise}},
    }


def shapely_scans(world: World) -> dict[int, list[float]]:
    """Per robot and beam, the distance to the nearest point of O and the walls on the segment
    p -> p + R at bearing 2*pi*k/B (R if it meets none): GEOS's intersections, all rays at once."""
    spec = world.scan
    assert spec is not None
    everything = shapely.union_all([world.obstacle_geometry(), box(*world.bounds).exterior])
    ids = world.robot_ids()
    poses = np.array([world.pose(r) for r in ids])
    angle = (poses[:, 2:3] + TWO_PI * np.arange(spec.beams) / spec.beams).ravel()
    x, y = np.repeat(poses[:, 0], spec.beams), np.repeat(poses[:, 1], spec.beams)
    ends = np.column_stack([x + spec.max_range * np.cos(angle), y + spec.max_range * np.sin(angle)])
    rays = shapely.linestrings(np.stack([np.column_stack([x, y]), ends], axis=1))
    seen = shapely.intersection(rays, everything)
    d = np.where(shapely.is_empty(seen), spec.max_range, shapely.distance(shapely.points(x, y), seen))
    return dict(zip(ids, d.reshape(len(ids), spec.beams).tolist(), strict=True))


# --- the values -------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed, beams, max_range", [(1, 36, 2.0), (2, 90, 0.7), (3, 7, 8.0)])
def test_the_scan_is_the_first_obstacle_point_along_each_beam(seed, beams, max_range):
    world = World(parse_scenario(random_scenario(seed, beams=beams, max_range=max_range)))
    readings = world.sense_all()
    obstacles = world.obstacle_geometry()
    kinds = {"wall": 0, "obstacle": 0, "nothing": 0, "inside": 0}
    expected = shapely_scans(world)
    for rid in world.robot_ids():
        scan = readings[rid].scan
        assert len(scan) == beams and readings[rid].scan_range == max_range
        assert scan == pytest.approx(expected[rid], abs=1e-9)
        assert scan == world.true_scans()[rid]  # no noise
        if obstacles.intersects(Point(world.pose(rid)[:2])):
            assert scan == (0.0,) * beams
            kinds["inside"] += 1
        kinds["nothing"] += scan.count(max_range)
        kinds["obstacle"] += sum(0 < d < max_range for d in scan)
    poses = np.array([world.pose(r) for r in world.robot_ids()])
    d = np.array([readings[r].scan for r in world.robot_ids()])
    angle = poses[:, 2:3] + TWO_PI * np.arange(beams) / beams
    hx, hy = poses[:, 0:1] + d * np.cos(angle), poses[:, 1:2] + d * np.sin(angle)
    on_wall = np.minimum(np.minimum(hx, 6 - hx), np.minimum(hy, 5 - hy)) < 1e-9
    kinds["wall"] = int((on_wall & (d < max_range)).sum())
    # every case was exercised (no beam reaches R in a 6 x 5 m arena if R is 8 m)
    assert kinds["wall"] and kinds["obstacle"] > kinds["wall"] and kinds["inside"], kinds
    assert kinds["nothing"] or max_range > math.hypot(6, 5), kinds


def test_a_closed_door_is_seen_and_an_open_one_is_not():
    world = World(
        parse_scenario(
            random_scenario(4, beams=4, max_range=3.0)
            | {"robots": [[1.5, 0.5, 0.0], [4.05, 3.0, 0.0]], "obstacles": []}
        )
    )
    # robot 0 faces the closed door 0.5 m ahead (+x); robot 1 faces north through the open door to the wall
    assert world.sense(0).scan[0] == pytest.approx(0.5)
    assert world.sense(1).scan[1] == pytest.approx(2.0)
    world.set_door("shut", False)
    world.set_door("open", True)
    assert world.sense(0).scan[0] == pytest.approx(3.0)  # nothing within R: the far wall is 4.5 m away
    assert world.sense(1).scan[1] == pytest.approx(0.5)
    assert world.sense_all()[0].scan == world.sense(0).scan


def test_one_robot_sensed_alone_reads_the_same_floats_as_all_together():
    world = World(parse_scenario(random_scenario(5, noise=0.05)), epoch=17)
    alone = {rid: world.sense(rid) for rid in world.robot_ids()}  # before any snapshot: one at a time
    assert alone == world.sense_all()


# --- the noise --------------------------------------------------------------------------------------------


def test_noise_is_seeded_per_robot_and_epoch_clipped_and_leaves_beams_that_saw_nothing_at_r():
    data = random_scenario(6, beams=90, max_range=1.5, noise=0.02)
    world = World(parse_scenario(data), epoch=3)
    readings, true = world.sense_all(), world.true_scans()
    noisy_all = np.array([readings[r].scan for r in world.robot_ids()])
    true_all = np.array([true[r] for r in world.robot_ids()])
    assert noisy_all.min() >= 0.0 and noisy_all.max() <= 1.5
    nothing = true_all == 1.5
    assert nothing.any() and (noisy_all[nothing] == 1.5).all()
    inner = (true_all > 0.1) & (true_all < 1.4)  # far from both clips
    err = noisy_all[inner] - true_all[inner]
    assert len(err) > 1000 and abs(err.mean()) < 0.002 and err.std() == pytest.approx(0.02, rel=0.1)
    assert readings[0].scan_noise == 0.02

    same = World(parse_scenario(data), epoch=3).sense_all()
    assert same == readings
    other_epoch = World(parse_scenario(data), epoch=4).sense_all()
    data["sensing"]["scan"]["seed"] = 9
    other_seed = World(parse_scenario(data), epoch=3).sense_all()
    for other in (other_epoch, other_seed):
        assert all(other[r].scan != readings[r].scan for r in world.robot_ids() if true[r] != (1.5,) * 90)


def test_the_sensed_scans_are_the_readings_and_a_new_epoch_draws_them_anew():
    data = random_scenario(6, beams=90, max_range=1.5, noise=0.02)
    world = World(parse_scenario(data), epoch=3)
    readings = world.sense_all()
    assert world.sensed_scans() == {r: readings[r].scan for r in world.robot_ids()}
    assert world.sensed_scans() != world.true_scans()
    world.set_epoch(4)  # as the world service of another start drew them
    assert world.sensed_scans() == {
        r: s.scan for r, s in World(parse_scenario(data), epoch=4).sense_all().items()
    }
    assert world.true_scans() == World(parse_scenario(data)).true_scans()
    data["sensing"]["scan"]["noise"] = 0.0
    clean = World(parse_scenario(data), epoch=3)
    assert clean.sensed_scans() == clean.true_scans()


def test_a_robots_noise_does_not_depend_on_the_others():
    world = World(parse_scenario(random_scenario(7, noise=0.05)), epoch=11)
    before = world.sense_all()
    new = world.add_robot(3.0, 2.5, 0.3)  # a robot is no obstacle: every other scan stays
    after = world.sense_all()
    assert all(after[r].scan == before[r].scan for r in before)
    assert len(after[new].scan) == 36 and after[new].scan != after[0].scan


def test_the_noise_is_standard_gaussian():
    g = _gaussian(5, 123, np.arange(2000, dtype=np.int64), 100)
    assert g.shape == (2000, 100)
    assert abs(g.mean()) < 0.01 and g.std() == pytest.approx(1.0, abs=0.01)
    assert (
        abs(np.corrcoef(g[:, 0], g[:, 1])[0, 1]) < 0.05 and abs(np.corrcoef(g[:-1, 0], g[1:, 0])[0, 1]) < 0.05
    )
    assert (np.abs(g) > 3).mean() == pytest.approx(0.0027, abs=0.001)


# --- the scenario block -----------------------------------------------------------------------------------


def _with(sensing: Any) -> dict[str, Any]:
    data = random_scenario(1)
    data["sensing"] = sensing
    return data


def test_the_scan_block_defaults_and_round_trips():
    scn = parse_scenario(_with({"scan": {}}))
    assert scn.scan == Scan(beams=90, max_range=1.0 + math.hypot(0.4, 0.2) / 2, noise=0.0, seed=0)
    assert scn.scan == default_scan(scn.comm_range, scn.obj)
    partial = parse_scenario(_with({"scan": {"beams": 12, "noise": 0.01}}))
    assert (partial.scan.beams, partial.scan.noise, partial.scan.max_range) == (12, 0.01, scn.scan.max_range)
    assert parse_scenario(partial.to_json()) == partial
    assert partial.to_json()["sensing"] == {
        "scan": {"beams": 12, "max_range": scn.scan.max_range, "noise": 0.01, "seed": 0}
    }
    for plain in (parse_scenario(_with({})), load_scenario("fig8_doors")):
        assert plain.scan is None and not plain.scan_named and "sensing" not in plain.to_json()
    off = parse_scenario(_with({"scan": False}))  # none, and none by default (deploy/launch/witness_scan.py)
    assert off.scan is None and off.scan_named and off.to_json()["sensing"] == {"scan": False}
    assert parse_scenario(off.to_json()).scan_named


def test_the_swept_model_refuses_a_scan_of_false():
    data = _with({"scan": False})
    data["cost"] = {"model": "swept"}
    with pytest.raises(ScenarioError) as err:
        parse_scenario(data, where="s.json")
    assert (
        str(err.value) == "s.json: sensing.scan: the swept model plans from a range scan: it cannot be false"
    )


@pytest.mark.parametrize(
    "sensing, message",
    [
        (
            {"scna": {}},
            "sensing.scna: unknown field (expected one of: max_neighbours, scan); did you mean 'scan'?",
        ),
        ({"scan": {"beam": 3}}, "sensing.scan.beam: unknown field"),
        ({"scan": {"beams": 0}}, "sensing.scan.beams: expected an integer >= 1, got 0"),
        ({"scan": {"beams": MAX_BEAMS + 1}}, f"sensing.scan.beams: expected an integer <= {MAX_BEAMS}"),
        ({"scan": {"beams": True}}, "sensing.scan.beams: expected an integer, got true"),
        ({"scan": {"beams": 9.0}}, "sensing.scan.beams: expected an integer, got 9.0"),
        ({"scan": {"max_range": 0}}, "sensing.scan.max_range: expected a positive number, got 0"),
        ({"scan": {"max_range": 1e8}}, "sensing.scan.max_range: expected a number at most 1e+07"),
        ({"scan": {"noise": -0.1}}, "sensing.scan.noise: expected a number >= 0, got -0.1"),
        ({"scan": {"noise": float("nan")}}, "sensing.scan.noise: expected a finite number, got NaN"),
        ({"scan": {"seed": -1}}, "sensing.scan.seed: expected an integer >= 0, got -1"),
        ({"scan": {"seed": 2**64}}, "sensing.scan.seed: expected an integer <= 9223372036854775807"),
        ({"scan": []}, "sensing.scan: expected an object, got []"),
        ({"scan": True}, "sensing.scan: expected an object, got true"),
        ([], "sensing: expected an object, got []"),
    ],
)
def test_a_bad_scan_block_is_refused_naming_the_field(sensing, message):
    with pytest.raises(ScenarioError) as err:
        parse_scenario(_with(sensing), where="s.json")
    assert str(err.value).startswith(f"s.json: {message}")


def test_a_swept_scenario_without_a_scan_gets_the_default_one():
    data = _with({})
    data["cost"] = {"model": "swept"}
    scn = parse_scenario(data)
    assert scn.scan == default_scan(scn.comm_range, scn.obj)
    data["sensing"] = {"scan": {"beams": 30}}
    assert parse_scenario(data).scan.beams == 30


# --- the payload ------------------------------------------------------------------------------------------


def _scanned(
    scan: tuple[float, ...] = (0.5, 1.0, 0.25), r: float = 1.0, sigma: float = 0.01
) -> SensorReading:
    return SensorReading(
        (NeighborObs(3, 0.9, 0.1, -0.2),), 0.25, 1.5, scan=scan, scan_range=r, scan_noise=sigma
    )


def test_a_scan_travels_in_a_version_3_reading_float_for_float():
    world = World(parse_scenario(random_scenario(8, noise=0.03)), epoch=5)
    for reading in world.sense_all().values():
        payload = encode_reading(reading, 7, 5)
        assert msgpack.unpackb(payload)["v"] == 3
        assert decode_reading(payload).reading == reading
    bulk = decode_readings(encode_readings(5, 7, 0, 9, [0, encode_reading(_scanned(), 7, 5)]))
    assert bulk.entries[0][1].reading == _scanned()


def test_a_reading_without_a_scan_is_the_version_2_payload_it_was():
    plain = SensorReading((NeighborObs(3, 0.9, 0.1, -0.2),), 0.25, 1.5)
    expected = pack({"v": 2, "ep": 5, "sv": 7, "nb": [[3, 0.9, 0.1, -0.2]], "ob": [0.25, 1.5]})
    assert encode_reading(plain, 7, 5) == expected
    assert decode_reading(expected).reading == plain
    reading = World(load_scenario("fig8_doors")).sense(3)
    assert (reading.scan, reading.scan_range, reading.scan_noise) == ((), 0.0, 0.0)


def _payload(**changes: Any) -> bytes:
    m = msgpack.unpackb(encode_reading(_scanned(), 7, 5))
    m.update(changes)
    return pack({k: v for k, v in m.items() if v is not None})


@pytest.mark.parametrize(
    "payload",
    [
        _payload(v=2),  # a scan in a v2 reading
        _payload(sc=None),  # a v3 reading without one
        _payload(sc=[1.0, 0.01]),
        _payload(sc=(1.0, 0.01, b"")),
        _payload(sc=[1.0, 0.01, b"\x00" * 12]),  # not whole float64s
        _payload(sc=[1.0, 0.01, [0.5, 0.5]]),
        _payload(sc=[0.0, 0.01, np.zeros(2).tobytes()]),
        _payload(sc=[-1.0, 0.01, np.zeros(2).tobytes()]),
        _payload(sc=[float("inf"), 0.01, np.zeros(2).tobytes()]),
        _payload(sc=[1.0, float("nan"), np.zeros(2).tobytes()]),
        _payload(sc=[1.0, -0.01, np.zeros(2).tobytes()]),
        _payload(sc=[1.0, 0.01, np.array([0.5, 1.5]).tobytes()]),  # beyond R
        _payload(sc=[1.0, 0.01, np.array([0.5, -0.1]).tobytes()]),
        _payload(sc=[1.0, 0.01, np.array([0.5, np.nan]).tobytes()]),
        _payload(sc=[1.0, 0.01, np.zeros(MAX_BEAMS + 1).tobytes()]),
        _payload(sc=[True, 0.01, np.zeros(2).tobytes()]),
    ],
)
def test_a_bad_scan_is_refused(payload):
    with pytest.raises(MessageError):
        decode_reading(payload)


# --- in memory, replayed ----------------------------------------------------------------------------------


def test_local_sensors_give_the_worlds_scan():
    world = World(parse_scenario(random_scenario(9, noise=0.01)))
    assert WorldSensors(world, 4).reading(0) == world.sense_all()[4]
    assert len(WorldSensors(world, 4).reading(0).scan) == 36


def test_a_replayed_log_gives_back_the_scans(tmp_path):
    scn = parse_scenario(random_scenario(10, noise=0.01))
    world = World(scn, epoch=2)
    first = world.sense(0)
    world.set_door("shut", False)
    later = world.sense(0)
    items = [(0.0, encode_reading(first, 0, 2)), (0.05, encode_reading(later, 1, 2))]
    head = {
        "format": FORMAT,
        "v": 1,
        "swarm": "t",
        "mission": base64.b64encode(encode_mission(scn.mission)).decode(),
    }
    lines = [head] + [{"t": t, "id": 0, "reading": base64.b64encode(p).decode()} for t, p in items]
    path = tmp_path / "log.jsonl"
    path.write_text("\n".join(json.dumps(x) for x in lines) + "\n")
    sensors = ReplaySensors(load_sensor_log(path), 0, speed=10.0)

    async def go() -> list[SensorReading | None]:
        changed = asyncio.Event()
        sensors.bind(changed.set)
        await sensors.wait_ready()
        seen = [sensors.reading(0)]
        async with asyncio.timeout(5.0):
            await changed.wait()
        seen.append(sensors.reading(0))
        sensors.close()
        return seen

    assert asyncio.run(go()) == [first, later]


# --- over Zenoh -------------------------------------------------------------------------------------------


@pytest.mark.zenoh
def test_the_world_service_serves_and_pushes_the_scans_and_a_recording_keeps_them(tmp_path):
    data = load_scenario("fig8_doors").to_json() | {"sensing": {"scan": {"beams": 45, "noise": 0.005}}}
    scenario = parse_scenario(data)
    keys = Keys("scan1")
    ep = f"tcp/127.0.0.1:{free_port()}"
    ids = list(range(89))

    async def main() -> None:
        from deploy.observe.record import record

        loop = asyncio.get_running_loop()
        with (
            zenoh.open(make_config("router", listen=[ep])),
            zenoh.open(make_config("client", connect=[ep])) as world_session,
            zenoh.open(make_config("client", connect=[ep])) as session,
        ):
            world_hub, hub = Hub(world_session, loop), Hub(session, loop)
            service = WorldService(scenario, world_hub, keys)
            service.declare()
            token = world_session.liveliness().declare_token(keys.world_alive)
            one = WorldServiceSensors(hub, keys, 3, timeout=20.0)
            bulk = BulkWorldSensors(hub, keys, ids, timeout=20.0)
            await asyncio.gather(one.wait_ready(), bulk.wait_ready())
            truth = service.world.sense_all()
            assert one.reading(0) == truth[3] and len(truth[3].scan) == 45
            assert dict(bulk.readings()) == {r: truth[r] for r in ids}
            assert world_from_truth(service.truth()).sense_all() == truth  # the observers' world too

            log = tmp_path / "sensors.jsonl"
            conf = make_config("client", connect=[ep])
            assert await record(conf, keys, log, world_wait=10.0) == len(truth)
            recorded = load_sensor_log(log).readings
            assert all(recorded[r][-1][1].reading == truth[r] for r in truth)

            changed: list[set[int]] = []
            bulk.bind(changed.append)
            service.admin("door", {"name": "upper", "closed": True})
            after = service.world.sense_all()
            moved = {r for r in ids if after[r].scan != truth[r].scan}
            assert moved
            async with asyncio.timeout(10.0):
                while not set().union(*changed) >= moved:
                    await asyncio.sleep(0.01)
            assert dict(bulk.readings()) == {r: after[r] for r in ids} and one.bad == bulk.bad == 0
            one.close()
            bulk.close()
            token.undeclare()  # type: ignore[no-untyped-call]  # zenoh's stubs leave it untyped
            hub.close()
            world_hub.close()

    asyncio.run(main())


def test_the_scans_of_thousands_of_robots_are_cast_as_columns():
    """Not a benchmark (the machine is shared): a CPU-time bound far above what it takes, to catch a
    loop per beam or per robot creeping in."""
    data = generated_scenario(2000) | {"sensing": {"scan": {"noise": 0.01}}}
    world = World(parse_scenario(data))
    ids, poses = world._arrays()
    d_min, _ = world._nearest(poses[:, :2])
    t = time.process_time()
    true, noisy = world._scans(ids, poses, d_min)
    assert time.process_time() - t < 2.0
    assert true.shape == noisy.shape == (2000, 90)
