"""The object carried in a run (deploy/launch/memory/carry.py, `swarmpath run --carry`): it sets off
once the tree settles, follows it as it re-forms after a door closes, stops with the reason when no
route is left, and result.json and the pictures show what it did."""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest

from deploy.cli import main as cli_main
from deploy.launch.carry import spec_of
from deploy.launch.memory.carry import carry_memory
from sim_world.scenario import load_scenario, parse_scenario
from sim_world.transport.carried import Carrying
from sim_world.world import World
from tests.test_transport import touches

UPPER_CLOSES = [{"action": "close_door", "door": "upper", "round": 25}]
BOTH_CLOSE = [*UPPER_CLOSES, {"action": "close_door", "door": "lower", "round": 26}]


@cache
def fig8(model: str, events: str, make_way: bool = False) -> tuple[World, Carrying, list[dict[str, Any]]]:
    """fig8_doors carried at 0.02 m per round with these events (JSON), in memory; the robots stay
    where they are unless `make_way` (tests/test_makeway.py has the door closing while they make way)."""
    doc = load_scenario("fig8_doors").with_model(model).to_json()
    doc["events"] = json.loads(events)
    doc["transport"] = {"speed": 0.02, "make_way": make_way}
    scn = parse_scenario(doc)
    world = World(scn)
    outcome, carrying = carry_memory(world, scn.mission, spec_of(scn), events=scn.events)
    return world, carrying, outcome.events


def executed(carrying: Carrying) -> np.ndarray:
    return np.array([p[1:] for p in carrying.poses], dtype=float)


def test_with_the_door_ahead_closing_the_object_takes_the_other_door_and_arrives() -> None:
    world, carrying, events = fig8("swept", json.dumps(UPPER_CLOSES))
    block = carrying.block()
    assert block["status"] == "arrived", block["reason"]
    assert block["start_round"] < 25 < block["arrival_round"]
    # it went through the lower door (y < 0.55 at the wall), and never touched anything: the poses are
    # checked against the world as it ends, with the upper door closed
    poses = executed(carrying)
    at_wall = poses[np.abs(poses[:, 0] - 1.625) < 0.05]
    assert len(at_wall) and np.all(at_wall[:, 1] < 0.55)
    assert not touches(poses, world.scenario.obj, world)
    assert block["min_clearance"] > 0.0
    # it waited where it was while the tree re-formed, then moved on
    assert [c["status"] for c in block["changes"]] == ["moving", "waiting", "moving", "arrived"]
    assert events[0]["path"] and events[0]["fired_round"] == 25


def test_with_both_doors_closed_it_stops_and_says_why() -> None:
    _, carrying, events = fig8("swept", json.dumps(BOTH_CLOSE))
    block = carrying.block()
    assert block["status"] == "stopped"
    assert "has no route to the goal" in block["reason"]
    assert block["arrival_round"] is None
    assert events[-1]["path"] == []


def test_while_robots_make_way_an_event_given_a_round_fires_at_it_and_both_doors_stop_it() -> None:
    """Robots making way keep the swarm from settling while the object moves: the lower door, given
    round 26, closes then (it once waited for the swarm to settle after the upper one, and fired after
    the object had arrived), the upper one's record says it had not settled, and the object stops."""
    _, carrying, events = fig8("swept", json.dumps(BOTH_CLOSE), make_way=True)
    block = carrying.block()
    assert [e["fired_round"] for e in events] == [25, 26]
    assert not events[0]["converged"] and events[1]["converged"]
    assert events[0]["cut_short"] and "cut_short" not in events[1]  # the run is judged by the last
    assert block["status"] == "stopped" and "has no route to the goal" in block["reason"]
    assert block["robots_moved"] > 0 and block["overlaps"] == 0


def test_the_paper_models_box_stops_where_the_lower_door_is_too_tight() -> None:
    _, carrying, _ = fig8("paper", json.dumps(UPPER_CLOSES))
    block = carrying.block()
    assert block["status"] == "stopped"
    assert "would touch an obstacle" in block["reason"]
    assert block["min_clearance"] > 0.0


def offline_world(scn: Any, journal_path: Path) -> tuple[Any, Any]:
    """A world service on a journal, whose pushes go nowhere (no Zenoh): (service, its journal), for
    what its admin operations keep and what a service started again from the journal has."""
    from agent.protocol.keys import Keys
    from sim_world.service import Journal, WorldService

    class Puts:
        session = None

        def __init__(self) -> None:
            self.puts: list[tuple[str, bytes]] = []  # what the service put, for the test to read

        def put(self, key: str, payload: bytes, **kw: object) -> None:
            self.puts.append((key, payload))

    hub = Puts()
    hub.session = hub  # type: ignore[assignment]
    journal = Journal(journal_path, scn.name)
    return WorldService(scn, hub, Keys("t"), journal), journal  # type: ignore[arg-type]


def test_the_world_service_keeps_and_journals_the_objects_pose(tmp_path) -> None:
    from agent.protocol.keys import Keys
    from sim_world.world_ops import OpError

    scn = load_scenario("fig8_doors")
    svc, journal = offline_world(scn, tmp_path / "world.journal")
    assert svc.truth()["object"] is None
    svc.admin("object", {"round": 12, "pose": [0.26, 1.14, 1.38], "status": "moving"})
    svc.admin("object", {"round": 40, "pose": [0.5, 1.2, 1.5], "status": "waiting", "reason": "no route"})
    announced = [msgpack.unpackb(p)["op"] for k, p in svc.hub.puts if k == Keys("t").events]
    assert announced[-2:] == [  # whole, for the views (tests/test_web.py): they read no truth for it
        {"op": "object", "round": 12, "pose": [0.26, 1.14, 1.38], "status": "moving"},
        {"op": "object", "round": 40, "pose": [0.5, 1.2, 1.5], "status": "waiting", "reason": "no route"},
    ]
    for bad in (
        {"round": -1, "pose": [0, 0, 0], "status": "moving"},
        {"round": 1, "pose": [0, 0], "status": "moving"},
        {"round": 1, "pose": [0, 0, float("nan")], "status": "moving"},
        {"round": 1, "pose": [0, 0, 0], "status": "flying"},
        {"round": 1, "pose": [0, 0, 0], "status": "moving", "reason": 3},
    ):
        with pytest.raises(OpError, match="^object: field"):
            svc.admin("object", bad)
    journal.close()
    again, journal = offline_world(scn, tmp_path / "world.journal")
    journal.close()
    assert again.truth()["object"] == {
        "op": "object",
        "round": 40,
        "pose": [0.5, 1.2, 1.5],
        "status": "waiting",
        "reason": "no route",
    }


def test_run_carry_writes_the_carried_block_and_draws_it(tmp_path, capsys) -> None:
    doc = load_scenario("fig8_doors").to_json() | {"events": [], "transport": {"speed": 0.05}}
    path = tmp_path / "fig8.json"
    path.write_text(json.dumps(doc))
    out = tmp_path / "out"
    argv = ["run", str(path), "--out", str(out), "--transport", "memory", "--carry", "--verify"]
    code = cli_main([*argv, "--model", "paper"])  # the carry's own run; the default model: test_model_choice
    printed = capsys.readouterr().out
    assert code == 0, printed
    assert "carried: arrived at round" in printed
    result = json.loads((out / "result.json").read_text())
    carried = result["carried"]
    assert carried["status"] == "arrived" and carried["reason"] is None
    assert carried["ratio"] == pytest.approx(1.0, abs=1e-6)
    assert (
        carried["poses"][0][0] == carried["start_round"]
        and carried["poses"][-1][0] == carried["arrival_round"]
    )
    assert (out / "network.png").stat().st_size > 0 and (out / "transport.gif").stat().st_size > 0


@pytest.mark.parametrize("transport", ["memory", "zenoh"])
def test_run_carry_refuses_what_it_cannot_do_in_one_line(transport, tmp_path, capsys) -> None:
    doc = load_scenario("fig8_doors").to_json() | {"object": {"length": 9.0, "width": 0.2}}
    path = tmp_path / "huge.json"
    path.write_text(json.dumps(doc))
    argv = ["run", str(path), "--out", str(tmp_path / "out"), "--carry", "--transport", transport]
    code = cli_main(argv)
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("swarmpath: ") and err.count("\n") == 1, err
    assert not (tmp_path / "out").exists()


@pytest.mark.zenoh
def test_over_zenoh_the_monitor_carries_the_object_and_the_world_journals_it(tmp_path) -> None:
    """fig11a with the swept model (--carry's default), packed processes: the object arrives along the
    swarm's tree as it did in memory, the robots on its way make way (their requests the world's
    journaled moves) and none is ever under it, and the world service's journal holds its poses."""
    import subprocess
    import sys

    out = tmp_path / "run"
    argv = ["run", "fig11a_rotation_penalty", "--carry", "--out", str(out)]  # the swept model: the default
    proc = subprocess.run(
        [sys.executable, "-m", "deploy.cli", *argv, "--swarm", "carry-z", "--timeout", "30"],
        check=False, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "--carry: planning with the swept model" in proc.stdout
    assert "carried: arrived at round" in proc.stdout
    result = json.loads((out / "result.json").read_text())
    carried = result["carried"]
    assert carried["status"] == "arrived"
    assert carried["ratio"] == pytest.approx(1.0, abs=1e-6) and carried["min_clearance"] > 0.0
    # the final tree's `carry` has no path (its start robot made way): the memory run is the yardstick
    from tests.test_makeway import carried as in_memory

    memory = in_memory("fig11a_rotation_penalty", "swept")[1].block()
    assert carried["min_clearance"] == pytest.approx(memory["min_clearance"], abs=2e-3)
    assert carried["overlaps"] == 0 and carried["robots_moved"] > 0
    journal = [json.loads(line) for line in (out / "state" / "world.journal").read_text().splitlines()]
    assert sum(r.get("op") == "move" for r in journal) == carried["moves"]
    told = [r for r in journal if r.get("op") == "object"]
    assert told[0]["status"] == "moving" and told[-1]["status"] == "arrived"
    assert told[-1]["pose"][:2] == pytest.approx(carried["poses"][-1][1:3])
