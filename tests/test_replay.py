"""A second sensors binding: `swarmpath record` writes a sensor log from a running world service, and
agents driven by agent.run.replay.ReplaySensors (no world service at all) build the reference tree."""

from __future__ import annotations

import asyncio
import base64
import json
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from processes import wait_until
from worlds import random_scenario

from agent.core.types import NeighborObs, SensorReading
from agent.protocol.keys import Keys, batch_range, robot_id
from agent.protocol.messages import decode_batch, encode_mission, encode_reading
from agent.protocol.reports import decode_report
from agent.run.agent import Agent
from agent.run.memnet import MemoryBus
from agent.run.replay import FORMAT, ReplaySensors, SensorLogError, load_sensor_log
from deploy.launch.memory.asyncmem import settled
from deploy.launch.supervisor import free_port
from sim_world.reference.paper import compare, plan
from sim_world.result import build_result
from sim_world.scenario import parse_scenario
from sim_world.world import World

N = 24


def scenario_dict() -> dict:
    d = random_scenario(1, N, 2.0, 0.5, "euclidean", False)
    d["comm_range"] = 1.6  # [m]
    return d


def record_from_world_service(tmp: Path) -> Path:
    """Start a world service (router mode, loopback), record it with `swarmpath record`, stop it."""
    scn = tmp / "world.json"
    scn.write_text(json.dumps(scenario_dict()))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cli = [sys.executable, "-m", "deploy.cli"]
    world = subprocess.Popen(
        [*cli, "world", str(scn), "--listen", endpoint, "--stdin-eof-exit"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert world.stdout is not None and world.stdout.readline().startswith("ready")
        log = tmp / "sensors.jsonl"
        r = subprocess.run([*cli, "record", "--connect", endpoint, "--out", str(log)],
                           check=False, capture_output=True, text=True, timeout=60)  # fmt: skip
        assert r.returncode == 0, r.stderr
        assert f"wrote {N} readings" in r.stdout
    finally:
        world.terminate()
        world.communicate(timeout=10)
    return log


async def run_replayed(log_path: Path, max_wait: float = 30.0) -> dict:
    log = load_sensor_log(log_path)
    ids = log.robots
    bus = MemoryBus()
    agents = {i: Agent(i, log.mission, bus.transport(i), ReplaySensors(log, i)) for i in ids}
    reps: dict = {}
    settle = asyncio.Event()

    def on_report(rid: int, payload: bytes) -> None:
        reps[rid] = decode_report(payload, rid, reps.get(rid))
        if settled(reps, ids)[0]:
            settle.set()

    bus.on_report = on_report
    async with asyncio.TaskGroup() as tg:
        for a in agents.values():
            tg.create_task(a.run())
        for a in agents.values():
            a.start()
        async with asyncio.timeout(max_wait):
            await settle.wait()
        for a in agents.values():
            a.stop()
    for a in agents.values():
        a.transport.close()
        a.sensors.close()
    return {i: a.report for i, a in agents.items() if a.report is not None}


@pytest.fixture(scope="module")
def recorded_log(tmp_path_factory) -> Path:
    return record_from_world_service(tmp_path_factory.mktemp("record"))


@pytest.mark.zenoh
def test_agents_driven_by_a_recorded_log_build_the_reference_tree(recorded_log):
    log_path = recorded_log
    log = load_sensor_log(log_path)
    s = parse_scenario(scenario_dict())
    assert log.robots == list(range(N))
    assert log.mission_payload == encode_mission(s.mission)
    reports = asyncio.run(run_replayed(log_path))
    world = World(s)
    result = build_result(world, reports, converged=True, rounds=0, messages=0, bytes_sent=0, wall_s=0.0,
                          transport="memory")  # fmt: skip
    ref = plan(world, s.obj, s.cost, s.goal)
    assert sum(r.cost is not None for r in ref.robots.values()) > N // 2
    assert compare(result, ref) == []


def run_replayed_over_zenoh(log_path: Path, ids: list[int], timeout: float = 40.0) -> dict:
    """A router and one `python -m agent.run.process --sensors-log` process on loopback, no world service; the
    agents' reports are collected here until the swarm is quiet."""
    import zenoh

    from agent.zenoh.config import make_config

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cli = [sys.executable, "-m", "deploy.cli"]
    procs = []
    reps: dict = {}
    lock = threading.Lock()  # Zenoh calls back on its own threads

    def take(rid: int, payload: bytes) -> None:
        with lock:
            rep = decode_report(payload, rid, reps.get(rid))
            if rep is not None and (rid not in reps or rep.round >= reps[rid].round):
                reps[rid] = rep

    try:
        router = subprocess.Popen([*cli, "router", "--listen", endpoint, "--stdin-eof-exit"], stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)  # fmt: skip
        procs.append(router)
        assert router.stdout is not None and router.stdout.readline().startswith("ready")
        with zenoh.open(make_config("client", connect=[endpoint])) as session:
            keys = Keys()

            def on_batch(smp: zenoh.Sample) -> None:  # a packed process sends its reports in batches
                entries, _ = decode_batch(smp.payload.to_bytes(), *batch_range(str(smp.key_expr)))
                for rid, payload in entries:
                    take(rid, payload)

            subs = [
                session.declare_subscriber(
                    keys.report_all, lambda smp: take(robot_id(str(smp.key_expr)), smp.payload.to_bytes())
                ),
                session.declare_subscriber(keys.report_batch_all, on_batch),
            ]
            agents = subprocess.Popen(
                [sys.executable, "-m", "agent.run.process", "--ids", f"{ids[0]}-{ids[-1]}", "--sensors-log", str(log_path),
                 "--connect", endpoint, "--stdin-eof-exit"],
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
            )  # fmt: skip
            procs.append(agents)

            def quiet() -> bool:
                with lock:
                    return settled(dict(reps), ids)[0]

            wait_until(quiet, timeout, every=0.1)  # the caller compares what has arrived by then
            with lock:
                decoded = dict(reps)
            for sub in subs:
                sub.undeclare()
    finally:
        for p in reversed(procs):
            p.terminate()
            p.communicate(timeout=10)
    return {i: r.node for i, r in decoded.items()}


@pytest.mark.zenoh
def test_agent_processes_replaying_a_log_over_zenoh_build_the_reference_tree(recorded_log):
    reports = run_replayed_over_zenoh(recorded_log, list(range(N)))
    s = parse_scenario(scenario_dict())
    world = World(s)
    result = build_result(world, reports, converged=True, rounds=0, messages=0, bytes_sent=0, wall_s=0.0,
                          transport="zenoh")  # fmt: skip
    assert compare(result, plan(world, s.obj, s.cost, s.goal)) == []


def _write_log(path: Path, mission: bytes, items: list[tuple[float, int, bytes]]) -> None:
    head = {"format": FORMAT, "v": 1, "swarm": "t", "mission": base64.b64encode(mission).decode()}
    lines = [head] + [{"t": t, "id": i, "reading": base64.b64encode(p).decode()} for t, i, p in items]
    path.write_text("\n".join(json.dumps(x) for x in lines) + "\n")


def test_replay_delivers_later_readings_at_their_recorded_time(tmp_path):
    s = parse_scenario(scenario_dict())
    mission = encode_mission(s.mission)
    alone = SensorReading((), 1.0, 0.0)
    paired = SensorReading((NeighborObs(2, 0.5, 0.1, 0.2),), 1.0, 0.0)
    path = tmp_path / "log.jsonl"
    _write_log(path, mission, [(0.0, 1, encode_reading(alone, 0)), (0.05, 1, encode_reading(paired, 3)),
                               (0.1, 1, encode_reading(None, 4))])  # fmt: skip
    sensors = ReplaySensors(load_sensor_log(path), 1)
    seen: list = []

    async def go() -> None:
        changed = asyncio.Event()
        sensors.bind(lambda: (seen.append((sensors.version, sensors.reading(0))), changed.set()))
        await sensors.wait_ready()
        assert (sensors.version, sensors.reading(0)) == (0, alone)
        async with asyncio.timeout(5.0):  # the log's two later readings, 50 and 100 ms on
            while len(seen) < 2:
                changed.clear()
                await changed.wait()
        sensors.close()

    asyncio.run(go())
    assert seen == [(3, paired), (4, None)]  # None: the robot left the world, the agent ends
    assert encode_mission(load_sensor_log(path).mission) == mission


@pytest.mark.parametrize(
    "text",
    ['{"format": "other", "v": 1}', '{"format": "swarmpath-sensor-log", "v": 1, "mission": "!!"}', ""],
)
def test_bad_logs_are_rejected_with_the_line(tmp_path, text):
    path = tmp_path / "bad.jsonl"
    path.write_text(text)
    with pytest.raises(SensorLogError, match="bad.jsonl"):
        load_sensor_log(path)
