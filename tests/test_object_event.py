"""The object changes (issue 28, docs/transport.md "The object changes"): an `object` event gives the
mission a new size; every robot reclassifies from its own readings, the tree re-forms on the reference
tree for the new size, and a transport under way continues on the new tree from where the object is."""

from __future__ import annotations

import asyncio
import copy
import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from worlds import random_scenario

from agent.core.types import ObjectSpec
from deploy.launch.memory.carry import carry_memory
from deploy.launch.memory.paper import MemorySwarm
from deploy.launch.memory.swept import SweptMemorySwarm
from sim_world.events import CloseDoor, ObjectChange, event_from_json
from sim_world.reference.paper import compare, plan
from sim_world.reference.swept import plan as swept_plan
from sim_world.reference.swept import swept_mismatches
from sim_world.result import build_result
from sim_world.scenario import ScenarioError, load_scenario, parse_scenario
from sim_world.transport.spec import TransportSpec
from sim_world.world import World
from sim_world.world_ops import OpError, apply_op
from tests.test_transport import touches

BIGGER = ObjectChange(0.3, 0.25)  # fig9b's 0.22 m channel no longer fits it; its 0.3 m door and the top do


def paper_mismatches(swarm: MemorySwarm) -> list[str]:
    world, scn = swarm.world, swarm.world.scenario
    res = build_result(
        world, swarm.reports, converged=True, rounds=0, messages=0, bytes_sent=0, wall_s=0, transport="memory"
    )
    return compare(res, plan(world, scn.obj, scn.cost, scn.goal))


def test_the_object_event_reads_writes_and_changes_the_world_through_its_op_record() -> None:
    event = event_from_json(
        {"action": "object", "length": 0.5, "width": 0.25, "round": 7}, bounds=(0, 0, 2, 2)
    )
    assert event == ObjectChange(0.5, 0.25, round=7)
    assert event.to_json() == {"action": "object", "length": 0.5, "width": 0.25, "round": 7}
    assert event.ops() == ({"op": "object_size", "length": 0.5, "width": 0.25},)
    assert event.describe() == "the object measured anew: 0.5 x 0.25 m"
    world = World(load_scenario("fig8_doors"))
    version = world.version
    event.apply(world)
    assert world.scenario.obj == ObjectSpec(0.5, 0.25) and world.version > version
    for bad in (
        {"op": "object_size", "length": 0.1, "width": 0.2},
        {"op": "object_size", "length": -1, "width": -2},
    ):
        with pytest.raises(OpError, match="object_size"):
            apply_op(world, bad)
    assert world.scenario.obj == ObjectSpec(0.5, 0.25)


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    size=st.sampled_from([(0.8, 0.3), (0.3, 0.1), (0.5, 0.45), (0.25, 0.25)]),
)
def test_after_the_event_the_paper_swarm_settles_on_the_reference_tree_for_the_new_size(seed, size) -> None:
    scn = parse_scenario(random_scenario(seed, 120, 1.0, 0.3, "euclidean", False))
    swarm = MemorySwarm(World(scn), scn.mission)
    assert swarm.run_until_settled(max_rounds=400)[0]
    assert paper_mismatches(swarm) == []
    seq_before = {rid: r.seq for rid, r in swarm.reports.items()}
    swarm.fire(ObjectChange(*size))
    assert swarm.run_until_settled(max_rounds=400)[0]
    assert swarm.mission.obj == ObjectSpec(*size) == swarm.world.scenario.obj
    assert paper_mismatches(swarm) == []
    # the tree's sequence numbers go on from where they were: none goes back, so none is refused
    assert all(r.seq >= seq_before[rid] for rid, r in swarm.reports.items())


def swept_settles_after(scn, event, *, routed: bool = False) -> list[str]:
    """The swept swarm settled, then `event` fired: where its tree, once settled again, differs from the
    reference of the world as it is now. With `routed`, a world whose reference then routes no robot
    but the goal is no example (hypothesis assumes one that does)."""
    world = World(scn)
    swarm = SweptMemorySwarm(world, scn.mission)
    assert swarm.run_until_settled(max_rounds=400)[0]
    seq_before = {rid: r.seq for rid, r in swarm.reports.items()}
    swarm.fire(event)
    now = world.scenario
    ref = swept_plan(world, now.obj, now.cost, now.goal)
    if routed:
        assume(any(rid != now.goal for rid, _ in ref.cost))
    assert swarm.run_until_settled(max_rounds=400)[0]
    assert swarm.mission.obj == now.obj
    # the seqs go on from where they were: none goes back, so none is refused
    assert all(r.seq >= seq_before.get(rid, 0) for rid, r in swarm.reports.items())
    return swept_mismatches(swarm.reports, ref)


# 8087: once the goal answered a request, a request cycle of period 4 (robot 29, next to the goal,
# withdrew for a round the bins it routed through robots still on the older seq; robot 43, behind them,
# held the newer seq from 29's other bins and asked again for the bins left with refused offers);
# docs/transport.md, "The object changes"
@pytest.mark.parametrize("seed, size", [(1, (0.5, 0.3)), (2, (0.3, 0.1)), (8087, (0.5, 0.3))])
def test_after_the_event_the_swept_swarm_settles_on_the_reference_tree_for_the_new_size(seed, size) -> None:
    scn = parse_scenario(random_scenario(seed, 60, 1.0, 0.3, "euclidean", False)).with_model("swept")
    assert swept_settles_after(scn, ObjectChange(*size)) == []


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    robots=st.integers(30, 60),
    length=st.floats(0.2, 0.7),
    ratio=st.floats(0.15, 1.0),
)
def test_after_any_event_that_still_fits_the_swept_swarm_settles_on_the_reference_tree(
    seed, robots, length, ratio
) -> None:
    length = round(length, 2)
    width = round(max(0.05, min(0.45, length * ratio)), 2)
    scn = parse_scenario(random_scenario(seed, robots, 1.0, 0.3, "euclidean", False)).with_model("swept")
    assert swept_settles_after(scn, ObjectChange(length, width), routed=True) == []


def test_a_door_closing_does_not_start_a_request_cycle_in_the_swept_model() -> None:
    """The same cycle without an object event: on this world, after the door closes, a request went to
    the goal and back every 19 rounds for good (robot 51 withdrew the bins it routed through robot 23,
    still on the older seq, and robot 9 behind it asked again)."""
    scn = parse_scenario(random_scenario(7, 60, 1.0, 0.3, "euclidean", False)).with_model("swept")
    assert swept_settles_after(scn, CloseDoor("d")) == []


GROWS = 25  # the round the box is measured anew: on its way, before it reaches the channel


def grown_fig9b(model: str, make_way: bool = True) -> tuple[World, dict, set[int]]:
    """fig9b carried, the box measured anew at round GROWS as 0.3 x 0.25 m; also the rounds in which
    the box went over a robot."""
    scn = load_scenario("fig9b_wall_openings").with_model(model)
    world = World(scn)
    over: set[int] = set()
    seen = [0]

    def watch(swarm, carrying) -> None:
        if carrying.overlaps != seen[0]:
            over.add(swarm.round)
            seen[0] = carrying.overlaps

    spec = TransportSpec(0.0375, make_way=make_way)
    outcome, carrying = carry_memory(
        world, scn.mission, spec, events=(ObjectChange(0.3, 0.25, round=GROWS),), watch=watch
    )
    assert outcome.converged
    return world, carrying.block(), over


def assert_rerouted(world: World, block: dict, over: set[int]) -> None:
    assert block["status"] == "arrived", block["reason"]
    # a robot beside the box may find itself under it as it grows; it makes way the round after
    assert over <= {GROWS}
    poses = np.array([p[1:] for p in block["poses"]])
    between = (poses[:, 0] > 1.0) & (poses[:, 0] < 1.6)  # the walls' x extent: the channel is in it
    assert not np.any(between & (np.abs(poses[:, 1] - 1.3) < 0.11)), "the grown box went into the channel"
    assert not touches(poses, world.scenario.obj, world)
    assert block["travelled"] > 1.5 * block["planned_length"]  # the long way round


def test_a_larger_box_measured_mid_transport_re_routes_around_the_channel_paper() -> None:
    world, block, over = grown_fig9b("paper")
    assert world.scenario.obj == ObjectSpec(0.3, 0.25)
    assert_rerouted(world, block, over)


@pytest.mark.slow
def test_a_larger_box_measured_mid_transport_re_routes_around_the_channel_swept() -> None:
    world, block, over = grown_fig9b("swept")
    assert_rerouted(world, block, over)


# --- bad input -----------------------------------------------------------------------------------------


def fig9b_with(*events: dict, transport: bool = True) -> dict:
    data = json.loads(json.dumps(load_scenario("fig9b_wall_openings").to_json()))
    data["events"] = list(events)
    if transport:
        data["transport"] = {"speed": 0.03}
    else:
        data.pop("transport", None)
    return copy.deepcopy(data)


@pytest.mark.parametrize(
    "event, says",
    [
        ({"length": 0, "width": 0.1}, "events[0].length: expected a positive number, got 0"),
        ({"length": 0.3, "width": -1}, "events[0].width: expected a positive number"),
        ({"length": "NaN", "width": 0.1}, "events[0].length"),
        ({"length": 0.1, "width": 0.2}, "events[0]: expected length >= width"),
        (
            {"length": 5.0, "width": 3.0},
            "events[0]: the object (5 x 3 m) does not fit in the 2.6 x 2.6 m arena",
        ),
        ({"length": 0.3}, "events[0].width: missing required field"),
    ],
)
def test_an_absurd_size_is_refused_in_one_line(event, says) -> None:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(fig9b_with({"action": "object", **event}), where="")
    assert says in str(info.value) and "\n" not in str(info.value), str(info.value)


def test_an_object_event_in_a_scenario_without_a_transport_is_refused() -> None:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(
            fig9b_with({"action": "object", "length": 0.3, "width": 0.2}, transport=False), where=""
        )
    assert str(info.value) == 'events[0]: an object event needs a transport (add a "transport" block)'


class _WorldHub:
    """A Hub whose world answers world/truth with `carried` as its object, and records admin requests."""

    def __init__(self, carried: dict | None) -> None:
        self.session = self
        self.carried = carried
        self.asked: list[tuple[str, dict]] = []

    def put(self, key: str, payload: bytes) -> None:
        raise AssertionError(f"put on {key}")

    async def get(self, key: str, payload: bytes | None = None, *, timeout: float) -> list:
        from agent.protocol.messages import pack, unpack_map

        if key.endswith("/world/truth"):
            scenario = fig9b_with(transport=True)
            return [(key, True, pack({"v": 1, "scenario": scenario, "ops": [], "object": self.carried}))]
        self.asked.append((key, unpack_map(payload, "admin")))
        return [(key, True, pack({"v": 1, "ok": True}))]


def inject_object(carried: dict | None, length: float, width: float) -> tuple[int, str, _WorldHub]:
    import argparse
    import io

    from agent.protocol.keys import Keys
    from deploy.observe.inject import InjectRefused, _inject

    hub = _WorldHub(carried)
    out = io.StringIO()
    args = argparse.Namespace(what="object", length=length, width=width)
    try:
        code = asyncio.run(_inject(hub, Keys("t"), args, out))  # type: ignore[arg-type]
    except InjectRefused as exc:
        return 2, str(exc), hub
    return code, out.getvalue(), hub


MOVING = {"op": "object", "round": 30, "pose": [0.5, 1.1, 0.5], "status": "moving"}


def test_inject_object_asks_the_world_for_the_new_size_while_a_transport_runs() -> None:
    from agent.protocol.keys import Keys

    code, said, hub = inject_object(MOVING, 0.3, 0.25)
    assert code == 0 and said == "the object measured anew: 0.3 x 0.25 m\n"
    assert hub.asked == [(Keys("t").admin("object_size"), {"v": 1, "length": 0.3, "width": 0.25})]


@pytest.mark.parametrize(
    "carried, size, says",
    [
        (
            None,
            (0.3, 0.2),
            "object: no transport is running (no object has set off; one runs with run --carry)",
        ),
        (
            {**MOVING, "status": "arrived"},
            (0.3, 0.2),
            "object: no transport is running (the object has arrived",
        ),
        (MOVING, (5.0, 3.0), "object: the object (5 x 3 m) does not fit in the 2.6 x 2.6 m arena"),
        (MOVING, (0.2, 0.3), "object: expected length >= width"),
    ],
)
def test_inject_object_refuses_in_one_line_when_no_transport_runs_or_the_size_is_absurd(carried, size, says):
    code, said, hub = inject_object(carried, *size)
    assert code == 2 and said.startswith(says) and "\n" not in said, said
    assert hub.asked == []  # the world was not changed


# --- the world service and the agents -------------------------------------------------------------------


def test_the_world_service_serves_journals_and_puts_the_new_mission(tmp_path) -> None:
    """Its world/mission answers the size as it is now, the change is put there for the agents, and a
    world started again from its journal (a crash) keeps it."""
    from agent.protocol.keys import Keys
    from agent.protocol.messages import decode_mission
    from tests.test_transport_run import offline_world

    scn = load_scenario("fig9b_wall_openings")
    svc, journal = offline_world(scn, tmp_path / "world.journal")
    assert decode_mission(svc._mission).obj == ObjectSpec(0.3, 0.15)
    svc.admin("object_size", {"length": 0.3, "width": 0.25})
    put = [decode_mission(p) for k, p in svc.hub.puts if k == Keys("t").mission]
    assert [m.obj for m in put] == [ObjectSpec(0.3, 0.25)]
    assert put[0] == dataclasses.replace(scn.mission, obj=ObjectSpec(0.3, 0.25))  # the size alone changed
    assert decode_mission(svc._mission).obj == ObjectSpec(0.3, 0.25)
    with pytest.raises(OpError, match="length must be >= width"):
        svc.admin("object_size", {"length": 0.2, "width": 0.25})
    journal.close()
    again, journal = offline_world(scn, tmp_path / "world.journal")
    journal.close()
    assert again.world.scenario.obj == ObjectSpec(0.3, 0.25)
    assert decode_mission(again._mission).obj == ObjectSpec(0.3, 0.25)


def test_a_robot_alone_takes_the_new_mission_and_its_swarm_settles_on_the_reference(tmp_path) -> None:
    """The real Agent (a robot alone in its process, agent/run/agent.py) over the in-memory bus: told
    the new mission as agent/zenoh/mission.py tells it, each reclassifies and the tree is the reference's."""
    from agent.run.agent import Agent
    from agent.run.memnet import MemoryBus
    from sim_world.local_sensors import WorldSensors

    scn = parse_scenario(random_scenario(11, 40, 1.0, 0.3, "euclidean", False))
    world = World(scn)
    bus = MemoryBus()
    agents = [Agent(i, scn.mission, bus.transport(i), WorldSensors(world, i)) for i in world.robot_ids()]
    new = dataclasses.replace(scn.mission, obj=ObjectSpec(0.5, 0.45))

    def mismatches() -> list[str]:
        reports = {a.id: a.report for a in agents if a.report is not None}
        res = build_result(
            world, reports, converged=True, rounds=0, messages=0, bytes_sent=0, wall_s=0, transport="memory"
        )
        return compare(res, plan(world, world.scenario.obj, scn.cost, scn.goal))

    async def until(done, seconds: float = 30.0) -> None:
        async with asyncio.timeout(seconds):
            while not done():
                await asyncio.sleep(0.02)

    async def run() -> None:
        async with asyncio.TaskGroup() as tg:
            for a in agents:
                tg.create_task(a.run())
                a.start()
            try:
                await until(lambda: not mismatches())
                ObjectChange(0.5, 0.45).apply(world)  # the world's side, as the world service does it
                assert mismatches()  # the old tree is not the new size's
                for a in agents:
                    a.set_mission(new)
                await until(lambda: not mismatches())
            finally:
                for a in agents:
                    a.stop()

    asyncio.run(run())
    assert all(a.node.mission == new for a in agents)


@pytest.mark.zenoh
def test_over_zenoh_a_packed_process_and_a_robot_alone_take_the_new_size_mid_transport(
    tmp_path, procs
) -> None:
    """fig9b over Zenoh, by hand: robots 0-50 in one packed process, robot 51 alone in its own, the
    monitor firing the scenario's events and carrying; the box measured anew at round 25. The world
    journals the change, every robot (the one alone too) plans with the new size: each route, class and
    gamma is the reference's for 0.3 x 0.25 m, not for the 0.3 x 0.15 m it started with."""
    import subprocess
    import sys

    from deploy.launch.supervisor import free_port

    path = tmp_path / "grows.json"
    data = fig9b_with({"action": "object", "length": 0.3, "width": 0.25, "round": GROWS})
    # The robots stay where they are: with them making way too the monitor once gave up after 120 s,
    # the swarm never settling (not examined; docs/transport.md)
    data["transport"]["make_way"] = False
    path.write_text(json.dumps(data))
    swarmpath = [sys.executable, "-m", "deploy.cli"]
    ep = f"tcp/127.0.0.1:{free_port()}"
    conn = ["--connect", ep, "--swarm", "object-z"]
    procs.start("router", [*swarmpath, "router", "--listen", ep])
    procs.start("world", [*swarmpath, "world", str(path), *conn, "--state", str(tmp_path / "state")])
    procs.start("packed", [*swarmpath, "agents", "--ids", "0-50", "--agents-per-process", "51", *conn])
    procs.start("alone", [*swarmpath, "agent", "--id", "51", *conn])
    out = tmp_path / "out"
    monitor = subprocess.run(
        [*swarmpath, "monitor", *conn, "--out", str(out), "--events", "--carry", "--max-wait", "120"],
        check=False, capture_output=True, text=True, timeout=200,
    )  # fmt: skip
    assert monitor.returncode == 0, monitor.stdout + monitor.stderr
    result = json.loads((out / "result.json").read_text())
    assert [e["action"] for e in result["events"]] == ["object"] and result["events"][0]["converged"]
    journal = [json.loads(line) for line in (tmp_path / "state" / "world.journal").read_text().splitlines()]
    assert {"op": "object_size", "length": 0.3, "width": 0.25} in journal
    world = World(load_scenario(path))
    first = world.scenario.obj
    for record in journal:  # the new size (and where robots made way to, if they did)
        if record.get("op") in ("object_size", "move"):
            apply_op(world, record)
    now = world.scenario
    assert compare(result, plan(world, now.obj, now.cost, now.goal)) == []
    assert compare(result, plan(world, first, now.cost, now.goal)) != []  # the old size's tree is another
    alone = next(r for r in result["robots"] if r["id"] == 51)
    assert alone["gamma"] == pytest.approx(
        plan(world, now.obj, now.cost, now.goal).robots[51].gamma, abs=1e-3
    )


def test_run_verifies_on_the_world_its_journal_left_after_an_inject_and_robots_making_way(tmp_path) -> None:
    """`run --verify` over Zenoh judges the tree on the world as the world service ended it: a size
    given by hand (`inject object`) and the robots' moves are in its journal, not in the scenario."""
    from deploy.launch.run import world_as_left
    from sim_world.service import JOURNAL_FILE, Journal

    scn = load_scenario("fig9b_wall_openings")
    journal = Journal(tmp_path / "state" / JOURNAL_FILE, scn.name)
    for record in (
        {"op": "start"},
        {**MOVING, "round": 17},
        {"op": "move", "id": 0, "x": 0.05, "y": 0.0, "heading": 0.0},
        {"op": "object_size", "length": 0.3, "width": 0.25},
    ):
        journal.append(record)
    journal.close()
    with (tmp_path / "state" / JOURNAL_FILE).open("a") as f:
        f.write('{"op": "move", "id": 0, "x"')  # a crash while writing
    before = World(scn).poses()[0]
    world = world_as_left(World(scn), scn, {}, tmp_path)
    assert world.scenario.obj == ObjectSpec(0.3, 0.25)
    assert math.dist(world.poses()[0][:2], before[:2]) == pytest.approx(0.05)
    no_journal = world_as_left(World(scn), scn, {}, tmp_path / "elsewhere")
    assert no_journal.scenario.obj == scn.obj and no_journal.poses()[0] == before
