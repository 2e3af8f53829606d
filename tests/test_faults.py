"""Fault injection on real processes over Zenoh: scenario events in `swarmpath run`, `swarmpath inject`.

Every state the runs pass through (before the first event, after each) is compared robot by robot with
the reference planner on the world as it then was. Every test checks that its processes are gone.
"""

from __future__ import annotations

import json
import random
import signal
import subprocess
import sys
from pathlib import Path

import msgpack
import pytest
from processes import assert_gone as _assert_gone
from processes import logged_pids as _logged_pids

from agent.protocol.keys import Keys
from agent.protocol.messages import pack, unpack_map
from deploy.launch.supervisor import free_port
from deploy.observe.faults import fire_event
from sim_world.events import (
    AddRobots,
    CloseDoor,
    Kill,
    OpenDoor,
    RemoveRobots,
    Rogue,
    RogueStop,
    SetDelay,
    SetLoss,
)
from sim_world.generated_worlds import corner_ids, generated_scenario
from sim_world.reference.paper import compare, plan
from sim_world.scenario import load_scenario, parse_scenario
from sim_world.world import World

SWARMPATH = [sys.executable, "-m", "deploy.cli"]


def _run(scenario: Path | str, out: Path, swarm: str, *extra: str) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        [*SWARMPATH, "run", str(scenario), "--out", str(out), "--verify", "--swarm", swarm, *extra],
        check=False,
        capture_output=True,
        text=True,
        timeout=240,
    )
    _assert_gone(_logged_pids(out))
    return proc


def _states(out: Path, scenario) -> list[tuple[dict, World]]:
    """(result, world) before the first event and after each, the world replayed from the events."""
    pairs = [(json.loads((out / "events" / "before.json").read_text()), World(scenario))]
    for k in range(len(scenario.events)):
        snap = World(scenario)
        for e in scenario.events[: k + 1]:
            e.apply(snap)
        pairs.append((json.loads((out / "events" / f"event-{k}.json").read_text()), snap))
    return pairs


def _check(result: dict, world: World) -> None:
    scn = world.scenario
    ref = plan(world, scn.obj, scn.cost, scn.goal)
    assert compare(result, ref) == []


@pytest.mark.slow
@pytest.mark.zenoh
def test_fig8_doors_path_moves_to_the_other_door_and_back(tmp_path):
    out = tmp_path / "fig8"
    proc = _run("fig8_doors", out, "f1", "--agents-per-process", "45")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "verify: all 89 robots match" in proc.stdout
    scenario = load_scenario("fig8_doors")
    states = _states(out, scenario)
    for result, world in states:
        _check(result, world)
    before, closed, reopened = (r for r, _ in states)
    assert closed["path_cost"] > before["path_cost"] * 1.2  # the longer way, through the lower door
    assert reopened["path_cost"] == pytest.approx(before["path_cost"])
    assert reopened["path"] != closed["path"]
    final = json.loads((out / "result.json").read_text())
    assert [e["action"] for e in final["events"]] == ["close_door", "open_door"]
    assert all(e["converged"] and e["reconverged_round"] >= e["fired_round"] for e in final["events"])


def _small_scenario(n: int, events_of) -> dict:
    data = generated_scenario(n, seed=3)
    scn = parse_scenario(data)
    data["goal"], data["start"] = corner_ids(list(scn.robots), data["bounds"][2])
    data["robots"] = [list(p) for p in scn.robots]
    data["events"] = events_of(data)
    return data


@pytest.mark.slow
@pytest.mark.zenoh
def test_loss_kill_20_percent_and_arrivals_match_the_reference(tmp_path):
    n = 24

    def events(data):
        rng = random.Random(7)
        others = [i for i in range(n) if i not in (data["goal"], data["start"])]
        removed = sorted(rng.sample(others, n // 5))
        kept = [i for i in others if i not in removed]
        near = [data["robots"][i] for i in kept[:2]]  # newcomers next to robots that stay
        return [
            {"action": "set_loss", "probability": 0.2},
            {"action": "remove_robots", "ids": removed},
            {"action": "add_robots", "robots": [[x + 0.04, y + 0.03, h + 0.5] for x, y, h in near]},
        ]

    path = tmp_path / "faults.json"
    path.write_text(json.dumps(_small_scenario(n, events)))
    out = tmp_path / "run"
    # 20% of state messages are lost; removed robots' agents are killed (tasks: 6 robots per process)
    proc = _run(path, out, "f2", "--repeat", "0.1", "--agents-per-process", "6")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    scenario = load_scenario(path)
    for result, world in _states(out, scenario):
        _check(result, world)
    final = json.loads((out / "result.json").read_text())
    removed = set(scenario.events[1].ids)
    assert not removed & {r["id"] for r in final["robots"]}
    assert {n, n + 1} <= {r["id"] for r in final["robots"]}  # the new robots joined and are in the tree
    assert final["events"][2]["added_ids"] == [n, n + 1]
    assert ["gone_round" in e for e in final["events"]] == [False, True, False]  # only the removal's
    gone = final["events"][1]
    assert gone["fired_round"] <= gone["gone_round"] <= gone["reconverged_round"]
    logs = (out / "logs" / "pids").read_text()
    assert logs.count("agents-") == n // 6 + 1  # the launcher started agents for the two newcomers


def _inject(ep: str, swarm: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*SWARMPATH, "inject", "--connect", ep, "--swarm", swarm, *args],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


@pytest.mark.slow
@pytest.mark.zenoh
def test_inject_kill_door_loss_delay_add_and_errors(tmp_path, procs):
    ep = f"tcp/127.0.0.1:{free_port()}"
    sw = "f3"
    conn = ["--connect", ep, "--swarm", sw]
    procs.start("router", [*SWARMPATH, "router", "--listen", ep])
    procs.start("world", [*SWARMPATH, "world", "fig11a_rotation_penalty", *conn])
    packed = procs.start("packed", [*SWARMPATH, "agents", "--ids", "0-7", "--agents-per-process", "8", *conn])
    single = procs.start("single", [*SWARMPATH, "agent", "--id", "9", *conn])
    procs.start("agent8", [*SWARMPATH, "agent", "--id", "8", *conn])

    r = _inject(ep, sw, "kill", "9")
    assert r.returncode == 0, r.stderr
    assert single.wait(10) == -signal.SIGKILL  # its process died like a crash
    r = _inject(ep, sw, "kill", "3")
    assert r.returncode == 0, r.stderr
    assert packed.poll() is None  # packed: only the agent task ended
    assert _inject(ep, sw, "kill", "3").returncode == 1  # no live agent any more
    assert _inject(ep, sw, "door", "nope", "close").returncode == 1
    assert _inject(ep, sw, "loss", "1.5").returncode == 2
    assert _inject(ep, sw, "loss", "0.2", "--seed", "4").returncode == 0
    assert _inject(ep, sw, "delay", "20", "--ids", "0-2").returncode == 0
    added = _inject(ep, sw, "add", "0.5", "0.5", "0.0")
    assert added.returncode == 0 and "added robot 10" in added.stdout, added.stderr
    assert _inject(ep, sw, "add", "-5", "0.5", "0.0").returncode == 1  # outside the bounds
    no_transport = _inject(ep, sw, "object", "0.3", "0.2")  # nothing is carried: refused, one line
    assert no_transport.returncode == 2 and no_transport.stderr.startswith("inject: object: no transport")
    assert no_transport.stderr.count("\n") == 1, no_transport.stderr
    help_ = _inject(ep, sw, "--help")
    assert help_.returncode == 0 and "kill" in help_.stdout


class _FakeHub:
    """A Hub's put and get, recorded: what fire_event sends, byte for byte. The world answers every
    admin request, refusing to remove robot 99 (gone already)."""

    def __init__(self) -> None:
        self.session = self
        self.sent: list[tuple[str, bytes]] = []

    def put(self, key: str, payload: bytes) -> None:
        self.sent.append((key, payload))

    async def get(
        self, key: str, payload: bytes | None = None, *, timeout: float
    ) -> list[tuple[str, bool, bytes]]:
        self.sent.append((key, payload))
        args = unpack_map(payload, "admin")
        if args.get("id") == 99:
            return [("", False, pack({"v": 1, "error": "no live robot with id 99"}))]
        return [(key, True, pack({"v": 1, "ok": True, **({"id": 10} if key.endswith("/add") else {})}))]


async def test_each_event_type_fires_the_same_messages_as_before():
    keys = Keys("fake")
    cases = [
        (CloseDoor("upper"), [], [(keys.admin("door"), pack({"v": 1, "name": "upper", "closed": True}))]),
        (OpenDoor("upper"), [], [(keys.admin("door"), pack({"v": 1, "name": "upper", "closed": False}))]),
        (
            AddRobots(((0.5, 0.4, 1.5),)),
            [10],
            [(keys.admin("add"), pack({"v": 1, "x": 0.5, "y": 0.4, "heading": 1.5}))],
        ),
        (
            RemoveRobots((3, 99)),  # 99's agent is not live and the world refuses it: neither is an error
            [],
            [
                (keys.control(3), msgpack.packb({"kill": True})),
                (keys.admin("remove"), pack({"v": 1, "id": 3})),
                (keys.admin("remove"), pack({"v": 1, "id": 99})),
            ],
        ),
        (SetLoss(0.2), [], [(keys.control(i), msgpack.packb({"loss": 0.2})) for i in (3, 4)]),
        (
            SetLoss(0.2, seed=4),
            [],
            [(keys.control(i), msgpack.packb({"loss": 0.2, "seed": 4})) for i in (3, 4)],
        ),
        (SetDelay(20), [], [(keys.control(i), msgpack.packb({"delay": 0.02})) for i in (3, 4)]),
        (Kill((7,)), [], [(keys.control(7), msgpack.packb({"kill": True}))]),
        (Rogue(3, 0.5), [], [(keys.control(3), msgpack.packb({"kill": True}))]),  # the liar comes next
        (
            RogueStop(3),
            [],
            [
                (keys.control(3), msgpack.packb({"kill": True})),
                (keys.admin("remove"), pack({"v": 1, "id": 3})),
            ],
        ),
    ]
    for event, added, sent in cases:
        hub = _FakeHub()
        assert await fire_event(hub, keys, event, [3, 4]) == added, event
        assert hub.sent == sent, event


async def test_inject_loss_goes_to_the_world_first_unless_it_names_robots(monkeypatch):
    import argparse
    import io

    from deploy.observe import inject

    async def alive(hub, keys) -> tuple[set[int], set[int]]:
        return {3}, {4}  # a robot alone, a packed one

    monkeypatch.setattr(inject, "alive_ids", alive)
    keys = Keys("fake")
    for ids, world in (
        (None, [(keys.admin("loss"), pack({"v": 1, "probability": 0.2, "seed": 4}))]),
        ([4], []),
    ):
        hub = _FakeHub()
        out = io.StringIO()
        args = argparse.Namespace(what="loss", probability=0.2, seed=4, ids=ids)
        assert await inject._inject(hub, keys, args, out) == 0  # type: ignore[arg-type]
        # the swarm's setting is kept by the world (journaled, in world/truth) before the live agents
        # get it; a monitor hands it to later ones. A setting for some robots is theirs alone.
        controls = [(keys.control(i), msgpack.packb({"loss": 0.2, "seed": 4})) for i in ids or (3, 4)]
        assert hub.sent == world + controls
        assert out.getvalue() == f"message loss 0.2 on {len(ids or (3, 4))} robot(s)\n"


async def test_a_monitor_started_again_resumes_the_events_where_the_world_says_they_stand(tmp_path):
    from deploy.observe.faults import EventRunner
    from deploy.observe.view import SwarmView

    scn = load_scenario("fig8_doors")
    events = [CloseDoor("upper"), AddRobots(((0.5, 0.4, 1.5),)), OpenDoor("upper")]
    truth = {"v": 1, "scenario": scn.to_json(), "ops": [], "version": 0, "sv": {}, "started": True}
    # the first two fired (rounds 12 and 30, the world had 0 and 1 changes), then the monitor died
    # before the second's robot was added
    view = SwarmView(
        {**truth, "ops": [events[0].ops()[0]], "fired": [{"round": 12, "ops": 0}, {"round": 30, "ops": 1}]}
    )
    keys = Keys("fake")
    runner = EventRunner(events, fired=view.truth["fired"])
    assert runner.pending == events[2:] and runner.floor == 30
    assert runner.current is not None and runner.current.event == events[1]  # waited for to settle
    hub = _FakeHub()
    assert await runner.resume(hub, keys, view, 0.0) == [10]  # type: ignore[arg-type]
    assert hub.sent == [(keys.admin("add"), pack({"v": 1, "x": 0.5, "y": 0.4, "heading": 1.5}))]
    assert runner.current.added_ids == [10] and await runner.resume(hub, keys, view, 0.0) == []  # type: ignore[arg-type]
    view.set_truth({**view.truth, "ops": [*view.truth["ops"], {**events[1].ops()[0], "id": 10}]})
    done = EventRunner(events, fired=view.truth["fired"])  # and a monitor that starts after it was added
    hub = _FakeHub()
    assert await done.resume(hub, keys, view, 0.0) == [] and hub.sent == []  # type: ignore[arg-type]
    runner.close_current(view, True, tmp_path)
    assert runner.due(view) and not runner.done
    hub = _FakeHub()
    assert await runner.fire_next(hub, keys, view, 0.0, tmp_path) == []  # type: ignore[arg-type]
    # the world records it before it fires: a monitor that dies in between never fires it twice
    assert hub.sent == [
        (keys.admin("fired"), pack({"v": 1, "index": 2, "round": 0})),
        (keys.admin("door"), pack({"v": 1, "name": "upper", "closed": False})),
    ]
    runner.close_current(view, True, tmp_path)
    assert runner.done and [r["action"] for r in runner.records] == ["add_robots", "open_door"]
    assert sorted(p.name for p in (tmp_path / "events").iterdir()) == ["event-1.json", "event-2.json"]

    fresh = EventRunner(events)  # a world that fired nothing: from the first, after a "before" snapshot
    assert fresh.pending == events and fresh.current is None and fresh.floor == 0


def test_the_world_records_each_fired_event_once_and_keeps_it_across_a_restart(tmp_path):
    from sim_world.service import AdminError, Journal, WorldService

    class Puts:
        def __init__(self) -> None:
            self.session = self

        def put(self, key: str, payload: bytes, **kw: object) -> None:
            pass

    scn = load_scenario("fig8_doors")
    journal = Journal(tmp_path / "world.journal", scn.name)
    svc = WorldService(scn, Puts(), Keys("t"), journal)  # type: ignore[arg-type]
    assert svc.truth()["fired"] == []
    assert svc.admin("fired", {"index": 0, "round": 12}) == {}
    svc.admin("door", {"name": "upper", "closed": True})
    for bad in (
        {"index": 0, "round": 13},
        {"index": 2, "round": 13},
        {"index": 1, "round": -1},
        {"index": 1},
    ):
        with pytest.raises(AdminError):  # another monitor's repeat, a gap, not a round
            svc.admin("fired", bad)
    svc.admin("fired", {"index": 1, "round": 30})
    journal.close()
    journal = Journal(tmp_path / "world.journal", scn.name)
    again = WorldService(scn, Puts(), Keys("t"), journal)  # type: ignore[arg-type]
    journal.close()
    assert again.truth()["fired"] == [{"round": 12, "ops": 0}, {"round": 30, "ops": 1}]


async def test_a_rogue_event_settles_only_once_the_liar_stands_in_for_its_robot():
    from deploy.observe.faults import EventRunner
    from deploy.observe.view import SwarmView

    scn = load_scenario("fig8_doors")
    truth = {"v": 1, "scenario": scn.to_json(), "ops": [], "version": 0, "sv": {}, "started": True}
    view = SwarmView(truth)
    view.alive = set(view.world.robot_ids())
    runner = EventRunner([Rogue(5, 0.0)])
    hub = _FakeHub()
    assert await runner.fire_next(hub, Keys("fake"), view, 0.0) == []  # type: ignore[arg-type]
    assert (Keys("fake").control(5), msgpack.packb({"kill": True})) in hub.sent
    from agent.core.types import NodeReport, SafetyClass
    from agent.protocol.reports import Stats, encode_report

    node = NodeReport(5, 4, SafetyClass.S, 1.0, None, 2.0, 16, 2, (4, 6))
    liar = encode_report(node, changed=4, sense_version=None, stats=Stats(4, *[0] * 11, None, None))
    # before the kill, gone, the liar's token, the liar's first report
    for alive, report, settled in (
        (True, False, False),
        (False, False, False),
        (True, False, False),
        (True, True, True),
    ):
        (view.alive.add if alive else view.alive.discard)(5)
        if report:
            view.on_report(5, liar, 1.0)
        runner.follow(view)
        assert runner.settled_ok(view, 1.0) is settled
    runner.close_current(view, True)
    (record,) = runner.records
    assert [row[0] for row in record["snapshot"]] == sorted(view.world.robot_ids())


async def test_inject_rogue_refuses_a_robot_that_shares_its_process(tmp_path, monkeypatch):
    import argparse
    import io

    from agent.signing.material import write_signing_material
    from deploy.launch import rogue
    from deploy.observe import inject

    run = tmp_path / "run"
    (run / "creds").mkdir(parents=True)
    write_signing_material(run / "creds", [("agents-0", [0, 1, 2]), ("robot-3", [3])], "fake")
    info = {"endpoint": "tls/127.0.0.1:1", "swarm": "fake", "insecure": False, "creds": "creds"}
    (run / "run.json").write_text(json.dumps(info))

    async def nobody(hub, keys) -> tuple[set[int], set[int]]:
        return set(), {0, 1, 2}

    monkeypatch.setattr(inject, "alive_ids", nobody)

    def args(rid: int, where=run) -> argparse.Namespace:
        return argparse.Namespace(
            what="rogue", id=rid, claim_cost=0.0, lie_for=None, ready_timeout=5.0, run=where
        )

    keys = Keys("fake")
    for rid, why in (
        (1, "shares process agents-0 with 2 others"),
        (3, "no live agent"),
        (7, "no credentials"),
    ):
        with pytest.raises(inject.InjectError, match=why):
            await rogue.inject_rogue(_FakeHub(), keys, args(rid), io.StringIO())  # type: ignore[arg-type]
    with pytest.raises(inject.InjectError, match="needs --run"):
        await rogue.inject_rogue(_FakeHub(), keys, args(3, None), io.StringIO())  # type: ignore[arg-type]


def test_rogues_get_a_process_of_their_own():
    from deploy.launch.rogue import apart, liar_argv
    from deploy.launch.swarm import ProcessPlan

    assert apart([[0, 1, 2], [3, 4, 5]], {1, 5}) == [[0, 2], [1], [3, 4], [5]]
    plan = ProcessPlan.of(list(range(6)), [[6, 7]], 3, alone={4, 7})
    assert plan.first == [("agents-0", [0, 1, 2]), ("agents-1", [3, 5]), ("robot-4", [4])]
    assert plan.later == [("robot-6", [6]), ("robot-7", [7])]
    argv = liar_argv(["py", "-m", "agent.run.process", "--ids", "4"], 0.5)
    assert argv == ["py", "-m", "agent.run.liar", "--ids", "4", "--claim-cost", "0.5"]
    lie = liar_argv(["py", "-m", "agent.run.process", "--ids", "4"], 0.5, "SM", 0.25)
    assert lie[-4:] == ["--claim-class", "SM", "--claim-theta", "0.25"]
