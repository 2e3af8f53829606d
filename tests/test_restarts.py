"""Restarts survived, nothing lost: the world service's journal and epochs, on real processes, and the
acceptance rules of a robot's readings (agent/zenoh/world_sensors.py) on a fake hub.

Each process test starts a small swarm by hand (router, world with --state, agents), changes the
world, kills a part with SIGKILL, starts it again, and checks that the final tree equals the
reference for the world with every change applied and that no process is left.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import sys
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import pytest
import zenoh
from processes import assert_gone

from agent.core.types import NeighborObs, SensorReading
from agent.protocol.keys import Keys
from agent.protocol.messages import decode_reading, encode_reading
from agent.zenoh.config import make_config
from agent.zenoh.hub import Hub
from agent.zenoh.world_sensors import MAX_AHEAD, WorldServiceSensors
from deploy.launch.supervisor import free_port
from sim_world import world_client
from sim_world.reference.paper import compare, plan
from sim_world.service import Journal, JournalError

SWARMPATH = [sys.executable, "-m", "deploy.cli"]
PATIENT = ["--timeout", "30"]  # correctness must not depend on how busy the machine is
SCENARIO = "fig8_doors"  # 89 robots, doors upper and lower
N_ROBOTS = 89


# --- the journal -----------------------------------------------------------------------------------------


def test_journal_replays_whole_lines_and_reports_a_cut_short_last_one(tmp_path):
    path = tmp_path / "state" / "world.journal"
    j = Journal(path, "s")
    j.append({"op": "door", "name": "upper", "closed": True})
    j.append({"op": "remove", "id": 3})
    j.close()
    with open(path, "ab") as f:
        f.write(b'{"op": "remo')  # the crash came in the middle of a write
    j = Journal(path, "s")
    assert j.records == [{"op": "door", "name": "upper", "closed": True}, {"op": "remove", "id": 3}]
    assert j.warning is not None and "cut-short" in j.warning
    j.append({"op": "start"})  # appended after the whole lines, not after the cut one
    j.close()
    j = Journal(path, "s")
    assert j.warning is None and j.records[-1] == {"op": "start"} and len(j.records) == 3
    j.close()
    with pytest.raises(JournalError, match="scenario"):
        Journal(path, "another")
    path.write_bytes(path.read_bytes().replace(b'"remove"', b"garbage", 1))
    with pytest.raises(JournalError, match="line 3"):
        Journal(path, "s")


# --- a robot's readings: epochs and versions ------------------------------------------------------------


class _FakeHub:
    """What WorldServiceSensors uses of a Hub: one subscription and queries the test answers."""

    def __init__(self) -> None:
        self.handler: Callable[[bytes], None] | None = None
        self.answer: bytes | None = None  # what the world answers a query with
        self.queries = 0

    def subscribe(self, key: str, handler: Callable[[bytes], None]) -> None:
        self.handler = handler

    def unsubscribe(self, key: str, handler: Callable[[bytes], None]) -> None:
        self.handler = None

    def subscribe_alive(self, key: str, handler: Callable[[tuple[str, bool]], None]) -> None:
        self.token = handler

    def unsubscribe_alive(self, key: str, handler: Callable[[tuple[str, bool]], None]) -> None:
        pass

    async def get(self, key: str, payload: bytes | None = None, *, timeout: float) -> list:
        self.queries += 1
        await asyncio.sleep(0)
        return [] if self.answer is None else [(key, True, self.answer)]

    async def wait_token(self, key: str) -> None:
        return None


def _reading(*nbrs: int) -> SensorReading:
    return SensorReading(tuple(NeighborObs(j, 1.0, 0.0, 0.0) for j in nbrs), 2.0, 0.0)


def test_a_robot_follows_a_restarted_world_and_a_forged_push_does_not_hold_it():
    async def main() -> None:
        hub = _FakeHub()
        s = WorldServiceSensors(hub, Keys("t"), 1)  # type: ignore[arg-type]
        changes: list[int | None] = []
        s.bind(lambda: changes.append(s.version))
        hub.answer = encode_reading(_reading(2), 5, epoch=7)
        await s.wait_ready()
        assert (s.epoch, s.version) == (7, 5)
        push = hub.handler
        assert push is not None

        push(encode_reading(_reading(2, 3), 6, epoch=7))  # an ordinary push: taken as it comes
        assert s.version == 6 and hub.queries == 1
        hub.answer = encode_reading(_reading(2, 3), 6, epoch=7)
        push(encode_reading(_reading(2), 5, epoch=7))  # older than the held one: the world is asked
        await asyncio.sleep(0.01)
        assert hub.queries == 2 and s.version == 6  # and says what the robot holds: no change

        # a forged push that looks like the next one is taken, but the next real push asks the world
        push(encode_reading(_reading(), 16, epoch=7))
        assert s.version == 16 and s.reading(0) == _reading()
        hub.answer = encode_reading(_reading(2, 3), 6, epoch=7)
        push(hub.answer)
        await asyncio.sleep(0.01)
        assert s.version == 6 and s.reading(0) == _reading(2, 3)

        # a forged push far ahead is not taken: the world's answer is
        hub.answer = encode_reading(_reading(4), 7, epoch=7)
        push(encode_reading(_reading(), 6 + MAX_AHEAD + 1, epoch=7))
        await asyncio.sleep(0.01)
        assert s.version == 7 and s.reading(0) == _reading(4)
        push(encode_reading(_reading(4, 5), 8, epoch=7))  # and pushes are taken again afterwards
        assert s.version == 8

        # the world restarted: a new epoch, and its versions start again from lower
        hub.answer = encode_reading(_reading(9), 0, epoch=11)
        push(hub.answer)
        await asyncio.sleep(0.01)
        assert (s.epoch, s.version) == (11, 0) and s.reading(0) == _reading(9)
        push(encode_reading(_reading(9), 3, epoch=7))  # the old world's (or a replayed) push
        await asyncio.sleep(0.01)
        assert (s.epoch, s.version) == (11, 0)
        # the router restarted: the world's token went and came back, and the robot asks again
        hub.answer = encode_reading(_reading(9, 1), 1, epoch=11)
        hub.token(("w", True))
        assert hub.queries == 6  # a token seen from the start is no news
        hub.token(("w", False))
        hub.token(("w", True))
        await asyncio.sleep(0.01)
        assert hub.queries == 7 and s.version == 1
        assert changes == [6, 16, 6, 7, 8, 0, 1]  # the answer that kept version 6 was no change
        s.close()

    asyncio.run(main())


def test_a_version_1_reading_still_decodes_as_epoch_0():
    import msgpack

    v1 = msgpack.packb({"v": 1, "sv": 4, "nb": [[2, 1.0, 0.0, 0.0]], "ob": [2.0, 0.0]})
    upd = decode_reading(v1)
    assert (upd.epoch, upd.version, upd.reading) == (0, 4, _reading(2))
    assert decode_reading(encode_reading(None, 9, 3)) == type(upd)(None, 9, 3)


# --- on real processes -----------------------------------------------------------------------------------


class _Swarm:
    """A test's own observer of the swarm it started: the monitor's view, fed by its own session."""

    def __init__(self, hub: Hub, keys: Keys) -> None:
        self.hub = hub
        self.keys = keys

    async def open(self) -> None:
        from deploy.observe.view import SwarmView, watch

        self.wake = asyncio.Event()
        await world_client.wait_world(self.hub, self.keys, 30.0)
        self.view = SwarmView(await world_client.truth(self.hub, self.keys))
        watch(self.hub, self.keys, self.view, self.wake)

    async def admin(self, op: str, **args: Any) -> dict[str, Any]:
        answer = await world_client.admin(self.hub, self.keys, op, args)
        await self.refresh()
        return answer

    async def refresh(self) -> None:
        self.view.set_truth(await world_client.truth(self.hub, self.keys))

    async def wait_settled(self, timeout: float = 120.0) -> None:
        try:
            async with asyncio.timeout(timeout):
                while not self.view.converged():
                    await asyncio.sleep(0.1)
        except TimeoutError:
            raise AssertionError(f"not settled: {self.view.blockers()[:10]}") from None

    def check_against_reference(self) -> None:
        world = self.view.world_now()
        scn = world.scenario
        result = self.view.result(converged=True, wall_s=0.0)
        ref = plan(world, scn.obj, scn.cost, scn.goal)
        assert compare(result, ref) == []
        assert result["path"]


@contextlib.asynccontextmanager
async def _observing(ep: str, keys: Keys) -> AsyncIterator[tuple[Hub, _Swarm]]:
    """A session of the test's own on the swarm, which it has started."""
    with zenoh.open(make_config("client", connect=[ep])) as session:
        hub = Hub(session, asyncio.get_running_loop())
        try:
            swarm = _Swarm(hub, keys)
            await swarm.open()
            await swarm.admin("start")
            yield hub, swarm
        finally:
            hub.close()


def _start_swarm(
    procs: Any, name: str, swarm: str, state: Path, scenario: str = SCENARIO
) -> tuple[str, list[str], list[str]]:
    """Router, world and agents; (the endpoint, the world's command, the router's command)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    conn = ["--connect", ep, "--swarm", swarm]
    router_argv = [*SWARMPATH, "router", "--listen", ep]
    procs.start("router", router_argv)
    world_argv = [*SWARMPATH, "world", scenario, "--state", str(state), *conn]
    procs.start(name, world_argv)
    ids = f"0-{N_ROBOTS - 1}"
    procs.start("agents", [*SWARMPATH, "agents", "--ids", ids, "--agents-per-process", "45", *PATIENT, *conn],
                timeout=120)  # fmt: skip
    return ep, world_argv, router_argv


@pytest.mark.slow
@pytest.mark.zenoh
def test_world_killed_and_restarted_loses_no_change(tmp_path, procs):
    state = tmp_path / "state"
    ep, world_argv, _ = _start_swarm(procs, "world", "r1", state)
    keys = Keys("r1")

    async def main() -> None:
        async with _observing(ep, keys) as (hub, swarm):
            await swarm.admin("door", name="upper", closed=True)
            await swarm.admin("remove", id=20)
            await swarm.admin("remove", id=21)
            await swarm.admin("loss", probability=0.0, seed=3)  # kept, as the doors are
            await swarm.wait_settled()
            before = swarm.view.truth

            world = procs.procs[1]
            os.killpg(world.pid, signal.SIGKILL)
            world.wait(10)
            procs.start("world-again", world_argv)
            await world_client.wait_world(hub, keys, 30.0)
            await swarm.refresh()
            after = swarm.view.truth
            assert after["ops"] == before["ops"] and after["sv"] == before["sv"] and after["started"]
            assert after["epoch"] != before["epoch"] and after["loss"] == {"probability": 0.0, "seed": 3}

            await swarm.admin("door", name="lower", closed=True)  # changes after the restart
            await swarm.admin("door", name="upper", closed=False)
            await swarm.admin("remove", id=40)
            await swarm.wait_settled()
            assert swarm.view.world.door_closed("lower") and not swarm.view.world.door_closed("upper")
            assert not {20, 21, 40} & set(swarm.view.world.robot_ids())
            swarm.check_against_reference()

    asyncio.run(main())
    journal = [json.loads(line) for line in (state / "world.journal").read_text().splitlines()]
    assert [r.get("op") for r in journal[1:]] == [
        "start",
        "door",
        "remove",
        "remove",
        "loss",
        "door",
        "door",
        "remove",
    ]
    pids = [p.pid for p in procs.procs]
    procs.close()
    assert_gone(pids)


# --- the loss setting reaches robots that come later -----------------------------------------------------


class _PutRecorder:
    """A Hub whose session only records puts (what EventRunner.resend_loss uses of it)."""

    def __init__(self) -> None:
        self.puts: list[tuple[str, dict]] = []
        self.session = self

    def put(self, key: str, payload: bytes) -> None:
        import msgpack

        self.puts.append((key, msgpack.unpackb(payload)))


def test_the_loss_setting_reaches_agents_that_appear_after_it_was_set():
    from deploy.observe.faults import EventRunner
    from deploy.observe.view import SwarmView
    from sim_world.scenario import load_scenario

    scn = load_scenario("fig11a_rotation_penalty")
    truth = {"v": 1, "scenario": scn.to_json(), "ops": [], "version": 0, "sv": {}, "started": True}
    view = SwarmView({**truth, "loss": None})
    keys = Keys("t")
    hub = _PutRecorder()
    runner = EventRunner([])
    view.alive = {0, 1}
    runner.resend_loss(hub, keys, view)  # type: ignore[arg-type]
    assert hub.puts == []  # no setting: nothing to send

    view.set_truth({**truth, "loss": {"probability": 0.2, "seed": 5}})  # set before this monitor came
    runner.resend_loss(hub, keys, view)  # type: ignore[arg-type]
    assert hub.puts == [(keys.control(i), {"loss": 0.2, "seed": 5}) for i in (0, 1)]
    hub.puts.clear()
    view.alive = {0, 1, 2}  # a robot that joins later
    runner.resend_loss(hub, keys, view)  # type: ignore[arg-type]
    assert hub.puts == [(keys.control(2), {"loss": 0.2, "seed": 5})]
    hub.puts.clear()
    view.alive = {0, 2}
    runner.resend_loss(hub, keys, view)  # type: ignore[arg-type]
    view.alive = {0, 1, 2}  # robot 1's agent was restarted
    runner.resend_loss(hub, keys, view)  # type: ignore[arg-type]
    assert hub.puts == [(keys.control(1), {"loss": 0.2, "seed": 5})]


@pytest.mark.slow
@pytest.mark.zenoh
def test_router_killed_and_restarted_the_swarm_resumes(tmp_path, procs):
    ep, _, router_argv = _start_swarm(procs, "world", "r2", tmp_path / "state")
    keys = Keys("r2")

    async def main() -> None:
        async with _observing(ep, keys) as (hub, swarm):
            await swarm.admin("remove", id=20)
            await swarm.wait_settled()

            router = procs.procs[0]
            os.killpg(router.pid, signal.SIGKILL)
            router.wait(10)
            procs.start("router-again", router_argv)
            # every client reconnects by itself (the world, the agents, this session)
            await world_client.wait_world(hub, keys, 60.0)
            await _until_answered(swarm)
            await swarm.admin("door", name="upper", closed=True)  # a change after the restart
            await swarm.admin("remove", id=40)
            await swarm.wait_settled()
            assert swarm.view.world.door_closed("upper")
            swarm.check_against_reference()

    asyncio.run(main())
    pids = [p.pid for p in procs.procs]
    procs.close()
    assert_gone(pids)


async def _until_answered(swarm: _Swarm, timeout: float = 60.0) -> None:
    """Until the world answers this session again (a token can come back before the queryables' routes)."""
    async with asyncio.timeout(timeout):
        while True:
            try:
                await swarm.refresh()
                return
            except TimeoutError:
                await asyncio.sleep(0.2)


def _kill_monitor_and_start_again(procs: Any, logs: Path, argv: list[str], at: bytes) -> None:
    """Start a monitor, SIGKILL it once it printed a line beginning with `at`, start it again and
    wait for it to end well."""
    first = procs.start("monitor", [*argv, "--progress", "json"])
    line = b""
    while not line.startswith(at):
        line = first.stdout.readline()
        assert line, (logs / "monitor.log").read_text()
    os.killpg(first.pid, signal.SIGKILL)
    first.wait(10)
    # text progress goes to its log: nobody reads its stdout while it runs
    again = procs.start("monitor-again", [*argv, "--progress", "text"])
    assert again.wait(120) == 0, (logs / "monitor-again.log").read_text()


def _on_the_scenarios_tree_and_closed(result: dict[str, Any], procs: Any) -> None:
    """The result converged on the reference tree of the scenario's world; then no process is left."""
    from sim_world.scenario import load_scenario
    from sim_world.world import World

    world = World(load_scenario(SCENARIO))
    scn = world.scenario
    assert result["converged"] and compare(result, plan(world, scn.obj, scn.cost, scn.goal)) == []
    pids = [p.pid for p in procs.procs]
    procs.close()
    assert_gone(pids)


@pytest.mark.slow
@pytest.mark.zenoh
def test_monitor_killed_and_started_again_writes_a_correct_result(tmp_path, procs):
    ep, _, _ = _start_swarm(procs, "world", "r3", tmp_path / "state")
    conn = ["--connect", ep, "--swarm", "r3"]
    out = tmp_path / "out"
    _kill_monitor_and_start_again(
        procs, tmp_path, [*SWARMPATH, "monitor", "--out", str(out), *conn], b"started"
    )
    result = json.loads((out / "result.json").read_text())
    _on_the_scenarios_tree_and_closed(result, procs)


@pytest.mark.slow
@pytest.mark.zenoh
def test_a_monitor_started_again_resumes_the_events_and_fires_none_twice(tmp_path, procs):
    from sim_world.scenario import load_scenario

    scenario = load_scenario(SCENARIO).to_json()
    scenario["events"] = [{"action": "close_door", "door": "upper"}, {"action": "open_door", "door": "upper"}]
    path = tmp_path / "doors.json"
    path.write_text(json.dumps(scenario))
    state = tmp_path / "state"
    ep, _, _ = _start_swarm(procs, "world", "r4", state, str(path))
    out = tmp_path / "out"
    monitor_argv = [*SWARMPATH, "monitor", "--events", "--out", str(out), "--connect", ep, "--swarm", "r4"]
    _kill_monitor_and_start_again(procs, tmp_path, monitor_argv, b"event ")  # as the first event settled
    result = json.loads((out / "result.json").read_text())
    # From the event in flight when the second monitor started: the close (settled, but its record went
    # with the first monitor) or, if the first had fired the open already, the open.
    assert [e["action"] for e in result["events"]] in (["close_door", "open_door"], ["open_door"])
    journal = [json.loads(line) for line in (state / "world.journal").read_text().splitlines()]
    assert [(r["op"], r.get("closed")) for r in journal[1:] if r["op"] != "fired"] == [
        ("start", None),
        ("door", True),
        ("door", False),
    ]
    assert [r["index"] for r in journal if r.get("op") == "fired"] == [0, 1]
    assert (out / "events" / "event-0.json").exists() and (out / "events" / "event-1.json").exists()
    _on_the_scenarios_tree_and_closed(result, procs)
