"""`swarmpath run` supervises its world service: a world that dies is started again from its journal,
the swarm goes on, and the run still ends with the reference's tree of the world after its events. A
world that keeps dying ends the run with a line that says so."""

from __future__ import annotations

import asyncio
import io
import os
import shutil
import signal
from pathlib import Path
from typing import Any

import pytest

from deploy.launch.supervisor import ChildFailed, RestartBudget
from deploy.launch.swarm import SwarmOptions, run_swarm
from sim_world.outputs import verify
from sim_world.scenario import load_scenario
from sim_world.world import World


def test_a_restart_budget_allows_so_many_restarts_within_its_window() -> None:
    budget = RestartBudget(restarts=2, window=10.0)
    assert budget.spend(0.0) and budget.spend(1.0) and not budget.spend(2.0)
    assert budget.spend(10.5)  # the first one has left the window
    assert budget.total == 3 and str(budget) == "2 times in 10 s"


def _world_pid(out: Path, name: str) -> int:
    for line in (out / "logs" / "pids").read_text().splitlines():
        child, _, pid = line.partition(" ")
        if child == name:
            return int(pid)
    raise AssertionError(f"no {name} in the pids file")


@pytest.mark.slow
@pytest.mark.zenoh
def test_a_world_killed_mid_run_is_started_again_and_the_run_ends_right(tmp_path: Path) -> None:
    """The world is SIGKILLed as soon as every agent process is ready, before the door event of
    fig8_doors fires; the restarted world keeps the journal's changes and fires the event, and the tree
    is the reference's of the world with the door closed."""
    out = tmp_path / "out"
    scn = load_scenario("fig8_doors")
    notes: list[str] = []

    def on_progress(kind: str, data: dict[str, Any]) -> None:
        text = data.get("text", "")
        notes.append(text)
        if kind == "phase" and text.startswith("all ") and "agent processes ready" in text:
            os.killpg(_world_pid(out, "world"), signal.SIGKILL)  # ours: this run started it

    ids = list(range(len(scn.robots)))
    run = asyncio.run(
        run_swarm(
            "fig8_doors",
            ids,
            out,
            SwarmOptions(insecure=True),
            on_progress=on_progress,
        )
    )
    assert any(
        n.startswith("the world service exited with status -9: started again from its journal") for n in notes
    )
    assert (out / "logs" / "world.1.log").exists()
    result = run.result
    assert result is not None and result["converged"]
    world = World(scn)
    for ev in scn.events:
        ev.apply(world)
    report = io.StringIO()
    assert verify(result, world, report), report.getvalue()


@pytest.mark.slow
@pytest.mark.zenoh
def test_a_world_that_keeps_dying_ends_the_run_with_a_line_that_says_so(tmp_path: Path, monkeypatch) -> None:
    """Its journal's folder is made a file, so that every restart fails at once."""
    out = tmp_path / "out"

    def on_progress(kind: str, data: dict[str, Any]) -> None:
        text = data.get("text", "")
        if kind == "phase" and text.startswith("all ") and "agent processes ready" in text:
            shutil.rmtree(out / "state")
            (out / "state").write_text("not a folder")
            os.killpg(_world_pid(out, "world"), signal.SIGKILL)

    monkeypatch.setattr("deploy.launch.swarm.RestartBudget", lambda: RestartBudget(restarts=2, window=60.0))
    scn = load_scenario("fig11a_rotation_penalty")
    with pytest.raises(ChildFailed, match=r"^world\.2 exited 2 times in 60 s: the run gives up"):
        asyncio.run(run_swarm("fig11a_rotation_penalty", list(range(len(scn.robots))), out,
                              SwarmOptions(insecure=True), on_progress=on_progress))  # fmt: skip
    assert _running(out) == []


def _running(out: Path) -> list[int]:
    """The pids of the run's children that still exist."""
    alive = []
    for line in (out / "logs" / "pids").read_text().splitlines():
        pid = int(line.split()[1])
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            continue
        alive.append(pid)
    return alive


@pytest.mark.zenoh
def test_a_router_port_taken_meanwhile_starts_router_and_world_again_on_another(
    tmp_path: Path, monkeypatch
) -> None:
    """The world service starts beside the router, before it listens: when the router cannot listen
    (its port taken between its choice and its start), both go and come back on another port."""
    import socket

    from deploy.launch import supervisor

    taken = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    ports = iter([taken.getsockname()[1]])
    monkeypatch.setattr("deploy.launch.swarm.free_port", lambda: next(ports, None) or supervisor.free_port())
    out = tmp_path / "out"
    scn = load_scenario("fig11a_rotation_penalty")
    try:
        run = asyncio.run(
            run_swarm(
                "fig11a_rotation_penalty", list(range(len(scn.robots))), out, SwarmOptions(insecure=True)
            )
        )
    finally:
        taken.close()
    names = [line.split()[0] for line in (out / "logs" / "pids").read_text().splitlines()]
    assert names[:4] == ["router", "world", "router-1", "world-1"]
    assert run.result is not None and run.result["converged"]
    report = io.StringIO()
    assert verify(run.result, World(scn), report), report.getvalue()
    assert _running(out) == []
