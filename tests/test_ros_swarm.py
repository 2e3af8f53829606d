"""Swarms whose agents sense only through ROS 2 topics, against the same swarms on the world service:
a driver written from the specification (tests/ros_driver.py) publishes, on a loopback Zenoh router of
the test's own, each robot's sensing as the world service would give it; the agents keep talking to
each other, and taking the mission and the start, over swarmpath's keys on the same router. The test
observes both swarms as the monitor does (deploy/observe/view.py) and compares their trees robot by
robot; the ROS 2 swarm must then follow a door that closes in the driver's world only, and count the
driver's bad samples as result.json would (totals.bad_reasons), without a crash."""

from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
import ros_driver as drv
import zenoh
from processes import Procs, until

import sim_world
from agent.protocol.keys import Keys
from agent.zenoh.config import make_config
from agent.zenoh.hub import Hub
from deploy.launch.supervisor import free_port
from deploy.observe.view import SwarmView, watch
from sim_world import world_client
from sim_world.reference.paper import compare, plan
from sim_world.scenario import load_scenario, parse_scenario
from sim_world.world import World

SWARMPATH = [sys.executable, "-m", "deploy.cli"]
AGENT = [sys.executable, "-m", "agent.run.process"]


def _start_agents(procs: Procs, ep: str, groups: list[str], ros: bool) -> None:
    sensing = ["--sensors", "ros", "--ros-connect", ep] if ros else []
    started = [
        procs.start(f"agents-{g}", [*AGENT, "--ids", g, "--connect", ep, "--stdin-eof-exit", *sensing], wait_ready=False)
        for g in groups
    ]  # fmt: skip
    deadline = time.monotonic() + 120
    for g, p in zip(groups, started, strict=True):  # they start together; each says ready once sensed
        while True:
            assert time.monotonic() < deadline, f"agents {g} not ready"
            line = p.stdout.readline()
            if line.startswith(b"ready"):
                break
            assert line or p.poll() is None, (procs.log_dir / f"agents-{g}.log").read_text()


async def _observe(session: zenoh.Session, n: int, then: Any = None) -> list[dict]:
    """Start the swarm once all n robots are alive, wait for it to converge, and give its result (as
    the monitor writes it); `then(view)`, awaited, adds results of its own."""
    loop = asyncio.get_running_loop()
    hub = Hub(session, loop)
    keys = Keys()
    try:
        view = SwarmView(await world_client.truth(hub, keys))
        watch(hub, keys, view, asyncio.Event())
        await until(lambda: len(view.live()) == n, 60, every=0.05)
        view.pace.seed(0, loop.time())
        await world_client.ask(hub, keys.admin("start"), "start")
        await until(view.converged, 120, every=0.1)
        out = [view.result(converged=True, wall_s=0.0)]
        if then is not None:
            out += await then(view)
        return out
    finally:
        hub.close()


def swarm(tmp: Path, scenario: str, groups: list[str], *, ros: bool, then: Any = None) -> list[dict]:
    """One swarm of `scenario` on a world service of its own: agent processes of robots `groups`
    sensing from the world service, or (ros) from the driver's topics on the same router."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    log_dir = tmp / ("ros" if ros else "world")
    log_dir.mkdir()
    procs = Procs(log_dir)
    world = World(load_scenario(scenario))
    try:
        procs.start("world", [*SWARMPATH, "world", scenario, "--listen", ep, "--stdin-eof-exit"])
        with zenoh.open(make_config("client", connect=[ep])) as session:
            driver = drv.Driver(session) if ros else None
            try:
                if driver is not None:
                    driver.follow(world)
                _start_agents(procs, ep, groups, ros)
                return asyncio.run(
                    _observe(session, len(world.robot_ids()), then and (lambda v: then(v, driver)))
                )
            finally:
                if driver is not None:
                    driver.close()
    finally:
        procs.close()


async def follow(view: SwarmView, driver: drv.Driver, world: World, ref: Any) -> dict:
    """The driver's sensing from now on is `world`'s, which the world service does not know of: the
    swarm's result once it has the reference tree of that world."""
    driver.follow(world)

    def follows() -> bool:
        return view.converged() and compare(view.result(converged=True, wall_s=0.0), ref) == []

    await until(follows, 120, every=0.2)
    return view.result(converged=True, wall_s=0.0)


def tree(result: dict) -> dict[int, tuple[str, int | None]]:
    return {r["id"]: (r["class"], r["next_hop"]) for r in result["robots"]}


def assert_same_tree(got: dict, want: dict) -> None:
    """Robot by robot: class, next hop and neighbours equal, cost equal but for the LaserScan's
    float32 (the world gives float64)."""
    assert tree(got) == tree(want)
    w = {r["id"]: r for r in want["robots"]}
    for r in got["robots"]:
        assert sorted(r["neighbors"]) == sorted(w[r["id"]]["neighbors"])
        assert (r["cost"] is None) == (w[r["id"]]["cost"] is None)
        if r["cost"] is not None:
            assert math.isclose(r["cost"], w[r["id"]]["cost"], rel_tol=1e-6), r["id"]


@pytest.mark.zenoh
@pytest.mark.slow
def test_a_packed_swarm_on_ros_topics_builds_the_world_services_tree_and_follows_a_door(tmp_path):
    scenario = "fig8_doors"
    s = load_scenario(scenario)
    closed = World(s)
    closed.set_door("upper", True)
    ref_closed = plan(closed, s.obj, s.cost, s.goal)
    assert tree_of(ref_closed) != tree_of(plan(World(s), s.obj, s.cost, s.goal))  # the door matters
    bad = drv.bad_samples(b"\x01" + bytes(15) + b"\x10" + bytes(16))
    want_bad = Counter(reason for reason, *_ in bad)

    async def door_then_garbage(view: SwarmView, driver: drv.Driver) -> list[dict]:
        after_door = await follow(view, driver, closed, ref_closed)
        types = {"scan": drv.SCAN, "neighbours": drv.POSES, "neighbour_ids": drv.IDS}
        for _reason, kind, payload, att in bad:
            driver.put(f"/robot_5/{kind}", types[kind], payload, att)

        def counted() -> bool:
            got = Counter(view.totals()["bad_reasons"])
            return all(got[k] >= v for k, v in want_bad.items())

        await until(counted, 60, every=0.2)
        await until(view.converged, 60, every=0.1)
        return [after_door, view.result(converged=True, wall_s=0.0)]

    on_world = swarm(tmp_path, scenario, ["0-88"], ros=False)[0]
    on_ros, after_door, after_garbage = swarm(tmp_path, scenario, ["0-88"], ros=True, then=door_then_garbage)
    assert on_world["converged"] and not on_world["totals"]["bad_reasons"]
    assert_same_tree(on_ros, on_world)
    assert compare(after_door, ref_closed) == []
    assert compare(after_garbage, ref_closed) == []
    # each refused once and no good sample refused (the door's transient may refuse neighbours' claims,
    # agent/core/paper/witness.py, as on the world service)
    sensed = {k: v for k, v in after_garbage["totals"]["bad_reasons"].items() if k.startswith("ros_")}
    assert sensed == want_bad


@pytest.mark.zenoh
@pytest.mark.slow
def test_one_process_per_robot_on_ros_topics_builds_the_world_services_tree_and_follows_a_door(tmp_path):
    scenario = "fig11a_rotation_penalty"
    groups = [str(i) for i in range(len(World(load_scenario(scenario)).robot_ids()))]
    # a door across the right-hand corridor, closed, in the driver's world only
    data = json.loads((Path(sim_world.__file__).parent / "scenarios" / f"{scenario}.json").read_text())
    data["doors"] = [
        {"name": "corridor", "polygon": [[1.2, 2.45], [1.8, 2.45], [1.8, 2.55], [1.2, 2.55]], "closed": True}
    ]
    closed_s = parse_scenario(data)
    closed = World(closed_s)
    ref_closed = plan(closed, closed_s.obj, closed_s.cost, closed_s.goal)
    s = load_scenario(scenario)
    assert tree_of(ref_closed) != tree_of(plan(World(s), s.obj, s.cost, s.goal))  # the door matters

    async def door(view: SwarmView, driver: drv.Driver) -> list[dict]:
        return [await follow(view, driver, closed, ref_closed)]

    on_world = swarm(tmp_path, scenario, groups, ros=False)[0]
    on_ros, after_door = swarm(tmp_path, scenario, groups, ros=True, then=door)
    assert_same_tree(on_ros, on_world)
    assert compare(after_door, ref_closed) == []
    assert not [k for k in after_door["totals"]["bad_reasons"] if k.startswith("ros_")]


def tree_of(ref: Any) -> dict[int, Any]:
    return {i: (r.cls, r.cost) for i, r in ref.robots.items()}


def test_the_agent_names_its_ros_flags_in_help():
    from agent.run.process import build_parser

    out = build_parser().format_help()
    for flag in ("--sensors", "--ros-connect", "--ros-domain", "--scan", "--neighbours", "--neighbour-ids",
                 "--ros-frame", "--scan-noise"):  # fmt: skip
        assert flag in out


@pytest.mark.zenoh
@pytest.mark.slow
def test_swarmpath_run_with_sensors_ros_equals_the_run_on_the_world_service(tmp_path):
    """End to end: the world service publishes every robot's sensing as ROS 2 topics, as a simulator
    would, and every agent reads them; fig8_doors' door closes and opens again during the run."""
    results = {}
    for sensors in ("world", "ros"):
        out = tmp_path / sensors
        r = subprocess.run([*SWARMPATH, "run", "fig8_doors", "--out", str(out), "--sensors", sensors, "--verify"],
                           capture_output=True, text=True, timeout=300, check=False)  # fmt: skip
        assert r.returncode == 0, r.stdout + r.stderr
        results[sensors] = json.loads((out / "result.json").read_text())
    assert results["ros"]["converged"] and [e["converged"] for e in results["ros"]["events"]] == [True, True]
    assert_same_tree(results["ros"], results["world"])
    assert not [k for k in results["ros"]["totals"]["bad_reasons"] if k.startswith("ros_")]
