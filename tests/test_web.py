"""The view's model, its recording and its server, without Zenoh or a browser: a SwarmView fed with the
reports of an in-memory run, the page's messages checked against result.json's figures, a timeline
written and replayed, and the HTTP/WebSocket API through aiohttp's test client."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import aiohttp
import pytest
from aiohttp.test_utils import TestClient, TestServer

from agent.protocol.messages import QUIET_ROUNDS
from agent.protocol.reports import Report, Stats
from deploy.launch.memory.lockstep import run_memory
from deploy.observe.timeline import TIMELINE_NAME, Timeline, Tracker, read_timeline
from deploy.observe.view import SwarmView
from deploy.web.live import LiveSwarm
from deploy.web.replay import Replay
from deploy.web.scene import Scene
from deploy.web.server import ControlError, ViewServer
from sim_world.scenario import load_scenario
from sim_world.world import World

STATS = Stats(1, 0, 0, 1, 24, 0, 0, 0, 0, 0, 0, 0, 1.0, None)


def _truth(name: str = "fig8_doors", ops: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    scn = load_scenario(name)
    n = len(scn.robots)
    return {"v": 1, "scenario": scn.to_json(), "ops": ops or [], "version": len(ops or []), "sv": {i: 0 for i in range(n)},
            "started": True, "epoch": 1, "loss": None, "fired": []}  # fmt: skip


def _planned(view: SwarmView, closed: set[str] = frozenset()) -> None:
    """Every robot of the view reports what an in-memory run of its world (doors `closed`) settles to."""
    world = World(view.scenario)
    for d in closed:
        world.set_door(d, True)
    out = run_memory(world, view.scenario.mission)
    for i, node in out.reports.items():
        view.reports[i] = Report(i, node.round + QUIET_ROUNDS, node.round, 0, STATS, node)  # settled
        view.alive.add(i)


@pytest.fixture
def view() -> SwarmView:
    v = SwarmView(_truth())
    _planned(v)
    return v


def test_the_scene_says_what_result_json_says(view: SwarmView) -> None:
    tracker = Tracker()
    rows, dead = tracker.changes(view)
    assert len(rows) == len(view.world.robot_ids()) and dead is None  # nobody dead, as at the start
    assert tracker.changes(view) == ([], None)  # nothing new: nothing sent
    scene = Scene(view.world)
    scene.take(rows, dead, {"round": 5, "alive": 89, "settled": 89})
    status = scene.status()
    result = view.result(converged=True, wall_s=0.0)
    assert status["path"] == result["path"] and status["path"]
    assert status["path_cost"] == pytest.approx(result["path_cost"])
    assert status["psi"] == pytest.approx(result["psi"])
    assert status["path_gamma"] == pytest.approx(result["path_gamma"])
    assert status["doors"] == result["doors"]
    assert status["settled_all"] and status["events"][-1]["kind"] == "settled"
    by_id = {r["id"]: r for r in result["robots"]}
    for row in rows:  # theta_d in the world's frame, as result.json has it
        assert (
            row[4] == pytest.approx(by_id[row[0]]["theta_d"])
            if row[4] is not None
            else by_id[row[0]]["theta_d"] is None
        )
    detail = scene.robot(view.scenario.start)
    assert detail is not None and detail["next_hop"] == by_id[view.scenario.start]["next_hop"]
    assert detail["neighbours"] == by_id[view.scenario.start]["neighbors"] and detail["last"]
    json.dumps(scene.world_message()), json.dumps(scene.update_message(rows, dead, full=True))


def test_a_killed_robot_is_dead_and_only_changed_rows_are_sent_again(view: SwarmView) -> None:
    tracker = Tracker()
    tracker.changes(view)
    view.alive.discard(7)
    rows, dead = tracker.changes(view)
    assert rows == [] and dead == frozenset({7})
    before = dict(tracker.rows)
    _planned(view, {"upper"})
    rows, dead = tracker.changes(view)
    assert dead == frozenset() and rows  # 7 reports again: alive
    assert {r[0] for r in rows} == {i for i, r in tracker.rows.items() if r != before[i]}


def test_a_robot_never_heard_is_not_dead_only_not_heard_yet() -> None:
    """Before the swarm is up nobody is live: the view draws them as not heard yet, not as dead (a
    replay's first record once showed every robot of fig8_doors dead)."""
    view = SwarmView(_truth())
    tracker = Tracker()
    assert tracker.changes(view) == ([], None)
    _planned(view)
    view.alive.discard(5)  # 5 never came up
    rows, dead = tracker.changes(view)
    assert rows and dead is None
    view.alive.discard(7)  # 7 was live: now it is dead
    assert tracker.changes(view) == ([], frozenset({7}))


def test_the_page_says_no_path_once_settled_without_one() -> None:
    js = (Path(__file__).parents[1] / "deploy" / "web" / "static" / "view.js").read_text()
    assert 's.settled_all ? "no path" : "none yet"' in js


def _record(tmp_path: Path) -> tuple[SwarmView, Path]:
    """A timeline of fig8: planned, the upper door closed and planned again, a robot killed."""
    view = SwarmView(_truth())
    timeline = Timeline(tmp_path, view, 0.0)
    timeline.note(view, 0.0)  # nobody has reported yet
    _planned(view)
    timeline.note(view, 0.1)  # within MIN_INTERVAL of the last: left for the next
    timeline.note(view, 0.3)
    view.set_truth(_truth(ops=[{"op": "door", "name": "upper", "closed": True}]))
    _planned(view, {"upper"})
    timeline.note(view, 0.4)  # a world change: recorded at once
    view.alive.discard(3)
    timeline.note(view, 0.5)  # too soon
    timeline.note(view, 0.8)
    return view, tmp_path


def test_timeline_records_changes_and_replay_plays_them(tmp_path: Path) -> None:
    view, folder = _record(tmp_path)
    header, records = read_timeline(folder)
    assert header["truth"]["ops"] == [] and len(records) == 4
    assert [bool(r.get("ops")) for r in records] == [False, False, True, False]
    assert records[3]["dead"] == [3] and records[3]["rows"] == []
    replay = Replay(folder)
    stepped: dict[str, Any] = {}
    opening = replay.opening(stepped)
    assert [m["type"] for m in opening] == ["hello", "world", "update"] and opening[0]["rounds"]
    for k in range(1, 4):
        replay.on_message(stepped, {"seek": k})
    jumped: dict[str, Any] = {}
    replay.opening(jumped)
    replay.on_message(jumped, {"seek": 3})
    a, b = stepped["scene"], jumped["scene"]
    assert a.rows == b.rows and a.dead == b.dead == frozenset({3})
    assert a.status() == b.status()
    want = view.result(converged=True, wall_s=0.0)
    assert a.status()["path"] == want["path"] and a.status()["doors"] == {"upper": True, "lower": False}
    assert [e["text"] for e in a.status()["events"] if e["kind"] == "fired"] == ["door upper closed"]
    back = replay.on_message(stepped, {"seek": 0})  # backwards: the whole scene again
    assert back[-1]["full"] and stepped["scene"].world.door_closed("upper") is False


def test_a_timeline_cut_short_keeps_its_whole_records(tmp_path: Path) -> None:
    _record(tmp_path)
    path = tmp_path / TIMELINE_NAME
    path.write_bytes(path.read_bytes()[:-5])
    _, records = read_timeline(tmp_path)
    assert len(records) == 3
    path.write_bytes(b"\x93\x01\x02\x03")
    with pytest.raises(ValueError, match="not a swarmpath timeline"):
        read_timeline(tmp_path)


class _NoSwarm:
    """A hub and keys that fail the test if a refused control reached them."""

    def __getattr__(self, name: str) -> Any:
        raise AssertionError(f"a refused control used the swarm ({name})")


async def test_live_controls_are_checked_before_they_reach_the_swarm(view: SwarmView) -> None:
    async def spawn(_ids: list[int]) -> str:
        raise AssertionError("no robot was added")

    live = LiveSwarm(_NoSwarm(), _NoSwarm(), view, spawn)  # type: ignore[arg-type]
    for bad in (
        {"action": "door", "name": "nowhere", "closed": True},
        {"action": "door", "name": "upper", "closed": "yes"},
        {"action": "kill", "id": 10_000},
        {"action": "kill", "id": True},
        {"action": "add", "x": 1e9, "y": 0.0},
        {"action": "add", "x": float("nan"), "y": 0.0},
        {"action": "loss", "probability": 1.5},
        {"action": "explode"},
    ):
        with pytest.raises(ControlError):
            await live.control(bad)
    messages = live.tick()
    assert [m["type"] for m in messages] == ["update"] and len(messages[0]["rows"]) == 89
    assert live.tick() == []  # nothing changed: nothing pushed


async def test_server_needs_its_token_and_serves_page_status_and_websocket(tmp_path: Path) -> None:
    _record(tmp_path)
    server = ViewServer(Replay(tmp_path))
    async with TestClient(TestServer(server._runner.app)) as client:
        page = await client.get("/")
        assert page.status == 200 and "<canvas" in await page.text()
        assert (await client.get("/view.js")).status == 200
        assert (await client.get("/api/status")).status == 403
        assert (await client.get("/api/status?token=wrong")).status == 403
        token = f"token={server.token}"
        status = await (await client.get(f"/api/status?{token}")).json()
        assert status["mode"] == "replay" and status["path"]
        robot = await client.get(f"/api/robot/0?{token}")
        assert robot.status == 200 and (await robot.json())["id"] == 0
        assert (await client.get(f"/api/robot/999?{token}")).status == 404
        refused = await client.post("/api/control", json={"action": "loss", "probability": 0.1},
                                    headers={"X-Swarmpath-Token": server.token})  # fmt: skip
        assert refused.status == 400 and "replay" in (await refused.json())["error"]
        async with client.ws_connect(f"/ws?{token}") as ws:
            kinds = [(await ws.receive_json())["type"] for _ in range(3)]
            assert kinds == ["hello", "world", "update"]
            await ws.send_json({"seek": 3})
            got = [await ws.receive_json(), await ws.receive_json()]
            assert got[-1]["full"] and got[-1]["at"] == 3 and got[-1]["dead"] == [3]


def test_replay_ends_with_what_result_json_says_the_timeline_missed(tmp_path: Path) -> None:
    view, folder = _record(tmp_path)
    _planned(view)  # the door's change undone in the rows, after the last record
    result = view.result(converged=True, wall_s=0.0)
    (folder / "result.json").write_text(json.dumps(result))
    replay = Replay(folder)
    assert len(replay.records) == 5 and replay.records[-1]["rows"]
    client: dict[str, Any] = {}
    replay.opening(client)
    replay.on_message(client, {"seek": 4})
    assert client["scene"].status()["path"] == result["path"]
    (folder / "result.json").write_text(json.dumps({**result, "robots": result["robots"][:0]}))
    assert len(Replay(folder).records) == 4  # nothing more to say: no record added


async def test_a_page_elsewhere_cannot_borrow_a_browser_that_holds_the_token(tmp_path: Path) -> None:
    """The attacks of issue 26 on the view, replayed with the token in hand (a browser that has it):
    a cross-origin text/plain or form POST, a WebSocket from a foreign Origin, a rebound DNS name."""
    _record(tmp_path)
    server = ViewServer(Replay(tmp_path))
    async with TestClient(TestServer(server._runner.app)) as client:
        token = {"X-Swarmpath-Token": server.token}
        own = f"http://{client.host}:{client.port}"
        control = '{"action": "loss", "probability": 0.5}'
        plain = await client.post(
            "/api/control", data=control, headers={**token, "Content-Type": "text/plain"}
        )
        assert plain.status == 415
        form = await client.post("/api/control", data={"action": "loss"}, headers=token)
        assert form.status == 415
        foreign = {**token, "Origin": "http://evil.example", "Content-Type": "application/json"}
        assert (await client.post("/api/control", data=control, headers=foreign)).status == 403
        preflight = {"Origin": "http://evil.example", "Access-Control-Request-Method": "POST"}
        assert (await client.options("/api/control", headers=preflight)).status in (403, 405)  # not answered
        with pytest.raises(aiohttp.WSServerHandshakeError) as refused:
            await client.ws_connect(f"/ws?token={server.token}", origin="http://evil.example")
        assert refused.value.status == 403
        rebound = await client.get(f"/api/status?token={server.token}", headers={"Host": "evil.example"})
        assert rebound.status == 403
        # the page itself, by any of its addresses, still works
        mine = {**token, "Origin": own, "Content-Type": "application/json"}
        answered = await client.post("/api/control", data=control, headers=mine)
        assert answered.status == 400 and "replay" in (await answered.json())["error"]
        for host in (f"localhost:{client.port}", f"127.0.0.1:{client.port}", f"[::1]:{client.port}"):
            assert (
                await client.get(f"/api/status?token={server.token}", headers={"Host": host})
            ).status == 200
        async with client.ws_connect(f"/ws?token={server.token}", origin=own) as ws:
            assert (await ws.receive_json())["type"] == "hello"


class _Subscriptions:
    """A hub that keeps what watch() subscribes, for the test to call (no Zenoh)."""

    def __init__(self) -> None:
        self.handlers: dict[str, Any] = {}

    def subscribe(self, key: str, handler: Any, **_kw: Any) -> None:
        self.handlers[key] = handler

    subscribe_samples = subscribe_alive = subscribe


async def test_the_live_page_draws_the_carried_object_from_the_worlds_announcements() -> None:
    """The world announces the object's record on world/events each time it moves: the view takes it
    without reading the truth again (a door still has it read again), the page gets it with the size."""
    import asyncio

    import msgpack

    from agent.protocol.keys import Keys
    from deploy.observe.view import watch

    keys = Keys("objview")
    view = SwarmView(_truth())
    _planned(view)
    hub, wake, refresh = _Subscriptions(), asyncio.Event(), asyncio.Event()
    watch(hub, keys, view, wake, refresh)  # type: ignore[arg-type]
    feed = LiveSwarm(hub, keys, view, lambda ids: None)  # type: ignore[arg-type]
    feed.tick()
    announce = hub.handlers[keys.events]
    moving = {"op": "object", "round": 30, "pose": [0.3, 1.1, 1.4], "status": "moving"}
    announce(msgpack.packb({"v": 1, "version": 0, "op": moving}))
    assert view.object == moving and wake.is_set() and not refresh.is_set()
    announce(msgpack.packb({"v": 1, "version": 0, "op": moving | {"round": 29, "pose": [0.0, 0.0, 0.0]}}))
    assert view.object == moving  # an older record does not win
    (update,) = feed.tick()
    obj = view.scenario.obj
    shown = update["status"]["object"]
    assert shown == {"round": 30, "pose": [0.3, 1.1, 1.4], "status": "moving"} | {
        "length": obj.length,
        "width": obj.width,
    }
    assert feed.tick() == []  # nothing new
    announce(msgpack.packb({"v": 1, "version": 1, "op": {"op": "door"}}))
    assert refresh.is_set()  # a change of the world: its truth is read again
    announce(b"\xc1")  # undecodable: read the truth again rather than miss a change
    js = (Path(__file__).parents[1] / "deploy" / "web" / "static" / "view.js").read_text()
    assert "state.status && state.status.object" in js


def test_a_replay_draws_the_carried_object_where_result_json_has_it_at_each_round(tmp_path: Path) -> None:
    _, folder = _record(tmp_path)
    poses = [[8, 0.0, 0.0, 0.1], [9, 0.1, 0.0, 0.2], [12, 0.4, 0.1, 0.3]]
    changes = [
        {"op": "object", "round": 8, "pose": [0.0, 0.0, 0.1], "status": "moving"},
        {"op": "object", "round": 12, "pose": [0.4, 0.1, 0.3], "status": "stopped", "reason": "no route"},
    ]
    result = {"status": "converged", "robots": [], "carried": {"poses": poses, "changes": changes}}
    (folder / "result.json").write_text(json.dumps(result))
    replay = Replay(folder)
    assert replay._object_at(7) is None  # before it set off
    assert replay._object_at(10) == {"op": "object", "round": 9, "pose": [0.1, 0.0, 0.2], "status": "moving"}
    assert replay._object_at(99) == changes[1]
    replay.records[-1]["round"] = 10  # the scene at the last record: the object as it was then
    shown = replay.scene_for({}).status()["object"]
    assert shown is not None and shown["pose"] == [0.1, 0.0, 0.2] and shown["status"] == "moving"
    (folder / "result.json").write_text(json.dumps({"status": "converged", "robots": []}))
    assert Replay(folder)._object_at(99) is None  # a run that carried nothing
