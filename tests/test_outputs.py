"""Honest outputs: a run's folder holds only that run's files, written whole, and a failed run says so."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import stat
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from deploy.cli import build_parser
from deploy.launch import run as run_module
from deploy.launch.memory.lockstep import run_memory
from deploy.launch.supervisor import ChildFailed, LaunchError
from deploy.launch.swarm import SwarmRun
from deploy.observe import monitor
from sim_world.generated_worlds import generated_with_path
from sim_world.modes import SHARED_FILE
from sim_world.outputs import summary
from sim_world.result import (
    FAILED,
    NOT_CONVERGED,
    clear_outputs,
    failed_result,
    write_atomically,
    write_result,
)
from sim_world.scenario import load_scenario
from sim_world.world import World

SWARMPATH = [sys.executable, "-m", "deploy.cli"]


class Failed(ChildFailed):
    """A ChildFailed with the given message, however ChildFailed builds its own."""

    def __init__(self, text: str) -> None:
        RuntimeError.__init__(self, text)


def _stale_run(out: Path) -> None:
    """What an earlier run of another scenario left: its result, picture, snapshots and logs."""
    (out / "logs").mkdir(parents=True)
    (out / "events").mkdir()
    (out / "result.json").write_text(json.dumps({"scenario": "another", "status": "converged"}))
    (out / "network.png").write_bytes(b"old picture")
    (out / "events" / "before.json").write_text("{}")
    (out / "events" / "event-0.json").write_text("{}")
    for name in ("router.log", "agents-41.log", "pids"):
        (out / "logs" / name).write_text("old\n")


def _temps(out: Path) -> list[Path]:
    return sorted(out.glob(".*.tmp"))


def test_concurrent_atomic_writes_into_one_folder_never_collide(tmp_path):
    results = [{"writer": k, "robots": list(range(2000))} for k in range(4)]
    torn: list[str] = []
    done = threading.Event()

    def write(result: dict) -> None:
        for _ in range(40):
            write_result(tmp_path, result)

    def read() -> None:  # a reader sees a whole file, never half of one
        while not done.is_set():
            try:
                json.loads((tmp_path / "result.json").read_text())
            except FileNotFoundError:
                pass
            except ValueError as exc:
                torn.append(str(exc))

    reader = threading.Thread(target=read)
    reader.start()
    writers = [threading.Thread(target=write, args=(r,)) for r in results]
    for t in writers:
        t.start()
    for t in writers:
        t.join()
    done.set()
    reader.join()
    assert torn == []
    assert json.loads((tmp_path / "result.json").read_text()) in results
    assert _temps(tmp_path) == []


def test_a_failed_atomic_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = write_atomically(tmp_path / "network.png", lambda f: f.write(b"old"), SHARED_FILE)
    assert stat.S_IMODE(path.stat().st_mode) == SHARED_FILE  # a picture is there to be shared

    def fail(f: object) -> None:
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        write_atomically(path, fail)
    assert path.read_bytes() == b"old" and _temps(tmp_path) == []


def test_clearing_removes_a_runs_files_and_nothing_else(tmp_path):
    _stale_run(tmp_path)
    (tmp_path / "notes.txt").write_text("mine")
    (tmp_path / "logs" / "notes.txt").write_text("mine too")
    old_tmp, young_tmp = tmp_path / ".result.json.abc.tmp", tmp_path / ".network.png.def.tmp"
    old_tmp.write_text("killed writer")
    young_tmp.write_text("another run, renaming it any moment")
    os.utime(old_tmp, (0, 0))
    clear_outputs(tmp_path)
    left = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*"))
    assert left == [".network.png.def.tmp", "logs", "logs/notes.txt", "notes.txt"]


def test_clearing_without_logs_keeps_the_launchers_logs(tmp_path):
    _stale_run(tmp_path)
    clear_outputs(tmp_path, logs=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["logs"]
    assert len(list((tmp_path / "logs").iterdir())) == 3


def test_the_monitor_keeps_the_logs_of_the_launcher_that_logs_it(tmp_path, monkeypatch):
    logs = tmp_path / "logs"
    logs.mkdir()
    with open(logs / "monitor.log", "w") as err:
        monkeypatch.setattr(sys, "stderr", err)
        assert monitor._logging_into(logs)
    with open(tmp_path / "elsewhere.log", "w") as err:
        monkeypatch.setattr(sys, "stderr", err)
        assert not monitor._logging_into(logs)


def _run_args(scenario: str, out: Path, *flags: str) -> object:
    return build_parser().parse_args(["run", scenario, "--out", str(out), *flags])


def test_a_memory_run_that_does_not_settle_says_so_and_leaves_nothing_stale(tmp_path, capsys):
    _stale_run(tmp_path)
    args = _run_args("fig5_simple", tmp_path, "--transport", "memory", "--max-rounds", "1")
    assert run_module.run_command(args) == 1
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["version"] == 4 and result["scenario"] == load_scenario("fig5_simple").name
    assert result["status"] == NOT_CONVERGED and not result["converged"]
    assert result["reason"] == "the swarm did not settle within --max-rounds 1"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["network.png", "result.json"]
    assert "NOT converged" in capsys.readouterr().out


def test_a_converged_memory_run_has_status_converged_and_no_reason(tmp_path):
    assert run_module.run_command(_run_args("fig5_simple", tmp_path, "--transport", "memory")) == 0
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["status"] == "converged" and result["reason"] is None and result["totals"] == {}


def _zenoh_args(out: Path) -> object:
    return _run_args("fig5_simple", out)


@pytest.mark.parametrize(
    ("raised", "reason"),
    [
        (
            Failed("agents-3 exited with status 1 before it was ready\n  agents-3| Traceback"),
            "agents-3 exited with status 1 before it was ready",
        ),
        (
            ExceptionGroup(
                "unhandled errors in a TaskGroup",
                [Failed(f"agents-{k} was not ready after 180 s\n  tail") for k in range(3)],
            ),
            "agents-0 was not ready after 180 s (and 2 more)",
        ),
        (KeyboardInterrupt(), "the run was interrupted"),
    ],
)
def test_a_launch_that_fails_before_the_monitor_wrote_leaves_a_failed_result(
    tmp_path, monkeypatch, raised, reason
):
    async def failing_run_swarm(*args: object, **kwargs: object) -> SwarmRun:
        raise raised

    monkeypatch.setattr("deploy.launch.swarm.run_swarm", failing_run_swarm)
    _stale_run(tmp_path)
    if isinstance(raised, LaunchError):  # the launcher's own failures end the command with its status
        assert run_module.run_command(_zenoh_args(tmp_path)) == raised.exit_status
    else:
        with pytest.raises(type(raised)):
            run_module.run_command(_zenoh_args(tmp_path))
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["status"] == FAILED and result["reason"] == reason and result["transport"] == "zenoh"
    assert result["scenario"] == load_scenario("fig5_simple").name and result["path"] == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.json"]


def test_a_monitor_that_wrote_nothing_leaves_a_failed_result(tmp_path, monkeypatch, capsys):
    async def silent_run_swarm(*args: object, **kwargs: object) -> SwarmRun:
        return SwarmRun(None, {}, 1.0, 1, exit_status=1)

    monkeypatch.setattr("deploy.launch.swarm.run_swarm", silent_run_swarm)
    assert run_module.run_command(_zenoh_args(tmp_path)) == 1
    result = json.loads((tmp_path / "result.json").read_text())
    assert (result["status"], result["reason"]) == (
        FAILED,
        "the monitor exited with status 1 before it wrote a result",
    )
    assert "wrote no result" in capsys.readouterr().err


def test_a_failed_result_keeps_every_field_and_sums_up_in_one_line():
    world = World(load_scenario("fig5_simple"))
    result = failed_result(world, "agents-3 exited with status 1 before it was ready", transport="zenoh")
    ok = World(load_scenario("fig5_simple"))
    from deploy.launch.memory.lockstep import run_memory

    converged = run_memory(ok, ok.scenario.mission).result(ok)
    assert set(result) == set(converged)
    assert all(r["cost"] is None and r["next_hop"] is None for r in result["robots"])
    assert (
        summary(result) == f"{world.scenario.name}: FAILED: agents-3 exited with status 1 before it was ready"
    )


@pytest.mark.slow
@pytest.mark.zenoh
def test_a_run_whose_monitor_gives_up_writes_why_over_an_earlier_runs_files(tmp_path):
    scenario = tmp_path / "small.json"
    scenario.write_text(json.dumps(generated_with_path(24, seed=3)))
    out = tmp_path / "run"
    _stale_run(out)
    proc = subprocess.run(
        [*SWARMPATH, "run", str(scenario), "--out", str(out), "--swarm", "outputs1"]
        + ["--agents-per-process", "24", "--max-wait", "0.01", "--period", "0.5", "--timeout", "30"],
        check=False,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert proc.returncode == 1, proc.stdout + proc.stderr
    result = json.loads((out / "result.json").read_text())
    assert result["status"] == NOT_CONVERGED and result["scenario"] == load_scenario(scenario).name
    assert result["reason"].startswith("the monitor gave up 0.01 s after the start: ")
    assert {"unresolved", "refused_reports", "bad_reasons"} <= set(result["totals"])
    logs = out / "logs"
    assert not (logs / "agents-41.log").exists() and (logs / "router.log").read_text() != "old\n"
    assert not (out / "events").exists()
    assert "not settled" in (out / "logs" / "monitor.log").read_text()


@pytest.mark.slow
@pytest.mark.zenoh
def test_a_hand_started_monitor_clears_an_earlier_run_and_says_when_it_was_stopped(tmp_path, procs):
    from deploy.launch.supervisor import free_port

    ep = f"tcp/127.0.0.1:{free_port()}"
    conn = ["--connect", ep, "--swarm", "outputs2"]
    procs.start("router", [*SWARMPATH, "router", "--listen", ep])
    procs.start("world", [*SWARMPATH, "world", "fig5_simple", *conn])
    out = tmp_path / "hand"
    _stale_run(out)
    mon = procs.start("monitor", [*SWARMPATH, "monitor", "--out", str(out), "--no-start", *conn])
    assert not (out / "result.json").exists() and not (out / "logs").exists()  # another run's logs
    mon.send_signal(signal.SIGTERM)  # before any robot planned
    assert mon.wait(30) == 1
    result = json.loads((out / "result.json").read_text())
    assert (
        result["status"] == FAILED
        and result["reason"] == "the monitor was stopped before the swarm converged"
    )
    assert result["scenario"] == load_scenario("fig5_simple").name


def test_a_memory_run_that_breaks_leaves_a_failed_result_naming_the_error(tmp_path, monkeypatch):
    def broken(*args: object, **kwargs: object) -> None:
        raise OverflowError("math range error")

    monkeypatch.setattr("deploy.launch.memory.lockstep.run_memory", broken)  # imported when run
    _stale_run(tmp_path)
    with pytest.raises(OverflowError):
        run_module.run_command(_run_args("fig5_simple", tmp_path, "--transport", "memory"))
    result = json.loads((tmp_path / "result.json").read_text())
    assert (result["status"], result["reason"], result["transport"]) == (
        FAILED,
        "OverflowError: math range error",
        "memory",
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.json"]


def test_event_snapshots_and_sensor_logs_are_written_atomically_and_observers_clear(tmp_path, monkeypatch):
    from types import SimpleNamespace

    from agent.protocol.keys import Keys
    from deploy.observe import faults, observer
    from deploy.observe.view import SwarmView

    scn = load_scenario("fig11a_rotation_penalty")
    view = SwarmView({"v": 1, "scenario": scn.to_json(), "ops": [], "version": 0, "sv": {}, "started": True})
    written: list[Path] = []

    def spy(path: Path, write):  # type: ignore[no-untyped-def]
        written.append(path)
        return write_atomically(path, write)

    monkeypatch.setattr("sim_world.result.write_atomically", spy)
    faults.snapshot(view, tmp_path, "before", True)
    assert written == [tmp_path / "events" / "before.json"]
    assert json.loads(written[0].read_text())["scenario"] == scn.name
    abandoned = tmp_path / "events" / ".event-0.json.x1.tmp"  # a snapshot writer killed midway
    abandoned.write_text("{")
    os.utime(abandoned, (0, 0))
    clear_outputs(tmp_path)
    assert not (tmp_path / "events").exists()

    _stale_run(tmp_path)

    def no_router(conf: object) -> None:
        raise RuntimeError("no router")

    monkeypatch.setattr(observer, "zenoh", SimpleNamespace(open=no_router))  # its own name only
    with pytest.raises(RuntimeError):
        asyncio.run(observer.observe(None, Keys("t"), tmp_path, alive=1))  # type: ignore[arg-type]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["logs"]  # the earlier result went first


PHASE_KEYS = ["parse", "world_up", "ready", "converged", "verify", "pictures"]


def test_a_memory_run_prints_and_keeps_the_time_of_each_phase(tmp_path, capsys):
    assert (
        run_module.run_command(_run_args("fig5_simple", tmp_path, "--transport", "memory", "--verify")) == 0
    )
    phases = json.loads((tmp_path / "result.json").read_text())["phases"]
    assert list(phases) == PHASE_KEYS
    assert all(isinstance(s, float) and s >= 0.0 for s in phases.values())
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("phases: ")]
    assert len(lines) == 1 and ", world up " in lines[0] and lines[0].endswith(" s")


def test_a_run_without_verify_has_no_verify_phase(tmp_path, capsys):
    assert run_module.run_command(_run_args("fig5_simple", tmp_path, "--transport", "memory")) == 0
    assert json.loads((tmp_path / "result.json").read_text())["phases"]["verify"] is None
    assert "verify -, pictures " in capsys.readouterr().out


def test_a_zenoh_run_keeps_the_phases_of_the_launcher_and_the_monitor(tmp_path, monkeypatch, capsys):
    world = World(load_scenario("fig5_simple"))
    done = run_memory(world, world.scenario.mission)
    written = {**done.result(world, transport="zenoh"), "totals": {}}
    seen = {"world up": 1.5, "ready": 2.0, "converged": 3.0}

    async def run_swarm(*args: object, **kwargs: object) -> SwarmRun:
        return SwarmRun(written, {"pictures_s": 0.25}, 3.5, 1, 0, seen)

    monkeypatch.setattr("deploy.launch.swarm.run_swarm", run_swarm)
    assert run_module.run_command(_run_args("fig5_simple", tmp_path, "--verify")) == 0
    phases = json.loads((tmp_path / "result.json").read_text())["phases"]
    assert list(phases) == PHASE_KEYS
    assert (phases["world_up"], phases["ready"], phases["converged"], phases["pictures"]) == (
        1.5,
        2.0,
        3.0,
        0.25,
    )
    assert phases["parse"] >= 0.0 and phases["verify"] >= 0.0
    assert "phases: parse " in capsys.readouterr().out
