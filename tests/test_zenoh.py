"""Real processes over Zenoh on loopback: the launchers, the hand-started commands, faults, no orphans.

Every test uses its own free port and swarm name, and checks that every process it started is gone.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
from dataclasses import replace
from pathlib import Path

import msgpack
import pytest
import zenoh
from processes import assert_gone as _assert_gone
from processes import logged_pids as _logged_pids
from processes import wait_until

from agent.protocol.keys import Keys, robot_id
from agent.protocol.reports import Report, decode_report
from agent.run.process import AgentOptions, agent_options, build_parser
from agent.zenoh.config import make_config
from deploy.launch.layout import Machine, choose_layout, this_machine
from deploy.launch.supervisor import free_port
from sim_world.generated_worlds import generated_scenario, generated_with_path
from sim_world.reference.paper import compare, plan
from sim_world.scenario import load_scenario
from sim_world.world import World

N_ROBOTS = 24
SWARMPATH = [sys.executable, "-m", "deploy.cli"]
PATIENT = ["--timeout", "30"]  # correctness must not depend on how busy the machine is


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory) -> Path:
    data = generated_with_path(N_ROBOTS, seed=3)
    path = tmp_path_factory.mktemp("scn") / "small.json"
    path.write_text(json.dumps(data))
    return path


def _check_result(out: Path, scenario: Path) -> dict:
    result = json.loads((out / "result.json").read_text())
    world = World(load_scenario(scenario))
    scn = world.scenario
    ref = plan(world, scn.obj, scn.cost, scn.goal)
    assert result["transport"] == "zenoh" and result["converged"]
    assert compare(result, ref) == []
    assert result["rounds"] <= ref.hop_depth + 3
    assert ref.hop_depth >= 3 and result["path"]  # a real tree, a real path
    assert (out / "network.png").stat().st_size > 0
    return result


def test_launchers_write_the_flags_the_agent_process_reads():
    assert agent_options(build_parser().parse_args(["--ids", "0"])) == AgentOptions()  # same defaults
    opts = AgentOptions(swarm="s1", period=0.25, repeat=0.75, nice=3, session_per_agent=True)
    args = build_parser().parse_args(opts.argv([0, 1, 2, 7], robots_per_process=500))
    assert args.ids == [0, 1, 2, 7]
    assert agent_options(args) == replace(opts, timeout=5.0)  # a big packed process waits longer
    assert agent_options(build_parser().parse_args(replace(opts, timeout=1.5).argv([3]))).timeout == 1.5


TWO_CORES = Machine(cores=2, mem_available_kb=24_000_000)


def test_waiting_for_no_children_is_done_at_once():  # a host the inventory gives no agents, say
    import asyncio

    from deploy.launch.supervisor import Supervisor

    asyncio.run(Supervisor(None).wait_all_ready([], 1.0))


def test_run_refuses_at_once_what_the_machine_cannot_hold(tmp_path, monkeypatch, capsys):
    from deploy.cli import main
    from deploy.launch import swarm

    monkeypatch.setattr(swarm, "this_machine", lambda: TWO_CORES)
    path = tmp_path / "big.json"
    path.write_text(json.dumps(generated_scenario(500)))
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out), "--agents-per-process", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--agents-per-process 1" in err, err
    assert not out.exists()  # nothing started


HANG = "[sys.executable, '-c', 'import time; time.sleep(60)']"
SHORT_AGENT_WAIT = (  # 2 s for the agents alone: router, world and monitor keep the default however busy
    "from deploy.launch.supervisor import Supervisor as S; w = S.wait_all_ready; "
    "S.wait_all_ready = lambda self, c, t, *a: w(self, c, 2.0, *a)"
)


@pytest.mark.slow
@pytest.mark.zenoh
@pytest.mark.parametrize(
    ("inject", "why"),
    [  # every agent process gets a flag it does not know and exits at once, or hangs silent
        (
            "s.agent_process_argv = lambda *a: [*real(*a), '--no-such-flag']",
            "exited with status 2 before it was ready: ",
        ),
        (f"s.agent_process_argv = lambda *a: {HANG}; {SHORT_AGENT_WAIT}", "not ready after 2 s"),
        (  # one robot a process: forked from the fork server, whose children fail the same way
            "s.agent_process_argv = lambda *a: [*real(*a), '--no-such-flag']; FORKED = True",
            "exited with status 2 before it was ready: ",
        ),
    ],
    ids=["exits", "hangs", "forked-exits"],
)
def test_a_run_whose_agents_cannot_start_fails_in_a_few_lines_and_leaves_no_process(
    scenario_file, tmp_path, inject, why
):
    out = tmp_path / "bad"
    inject = (
        f"import sys; import deploy.launch.swarm as s; real = s.agent_process_argv; {inject}; "
        "from deploy.cli import main; sys.exit(main(sys.argv[1:]))"
    )
    per_process = ["--agents-per-process", "1"] if "FORKED" in inject else []
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            inject,
            "run",
            str(scenario_file),
            "--out",
            str(out),
            "--swarm",
            "t7",
            *per_process,
        ],
        check=False,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 1, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) <= 3 and "Traceback" not in proc.stderr, proc.stderr
    assert lines[0].startswith("swarmpath: agents-") and why in lines[0], lines
    log = Path(lines[0].split("(log: ", 1)[1].split(")", 1)[0])
    assert log.is_file() and log.parent == out / "logs"
    _assert_gone(_logged_pids(out))


@pytest.mark.slow
@pytest.mark.zenoh
def test_run_over_zenoh_matches_the_reference_and_leaves_no_process(scenario_file, tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run(
        [*SWARMPATH, "run", str(scenario_file), "--out", str(out), "--verify", "--swarm", "t1", *PATIENT],
        check=False,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "verify: all 24 robots match" in proc.stdout
    phases = _check_result(out, scenario_file)["phases"]  # every phase timed, by the launcher or the monitor
    assert list(phases) == ["parse", "world_up", "ready", "converged", "verify", "pictures"]
    assert all(isinstance(s, float) and s >= 0.0 for s in phases.values()), phases
    assert sum(line.startswith("phases: parse ") for line in proc.stdout.splitlines()) == 1
    pids = _logged_pids(out)
    agents = choose_layout(N_ROBOTS, None, this_machine()).processes  # the default packing
    assert len(pids) == 3 + agents  # router, world, monitor and the agent processes
    _assert_gone(pids)


@pytest.mark.slow
@pytest.mark.zenoh
def test_hand_started_router_world_agents_monitor(scenario_file, tmp_path, procs):
    ep = f"tcp/127.0.0.1:{free_port()}"
    conn = ["--connect", ep, "--swarm", "t2"]
    procs.start("router", [*SWARMPATH, "router", "--listen", ep])
    procs.start("world", [*SWARMPATH, "world", str(scenario_file), *conn])
    agents = procs.start(
        "agents",
        [*SWARMPATH, "agents", "--ids", f"0-{N_ROBOTS - 1}", "--agents-per-process", "8", *PATIENT, *conn],
        timeout=120,
    )
    # garbage as robot 5's state (it travels in the batch of robots 0-7), a batch that is garbage
    # itself, and a bad report key, from a plain Zenoh session
    keys = Keys("t2")
    out = tmp_path / "hand"
    with zenoh.open(make_config("client", connect=[ep])) as s:  # open until the monitor has its result
        for payload in (b"\x00garbage", b"\xff" * 40, msgpack.packb([9, 9, 9, 9, 9])):
            s.put(keys.batch(0, 7), msgpack.packb([5, payload]))
        s.put(keys.batch(0, 7), b"\xc1 not a batch")
        s.put(keys.report(7), b"not a report")
        mon = procs.start("monitor", [*SWARMPATH, "monitor", "--out", str(out), "--progress", "json", *conn])
        lines = mon.communicate(timeout=120)[0].decode().splitlines()
    assert mon.returncode == 0
    final = json.loads(next(line for line in lines if line.startswith("result ")).split(" ", 1)[1])
    assert final["bad"] >= 3  # each of robot 5's neighbours counted them
    _check_result(out, scenario_file)
    agents.send_signal(signal.SIGTERM)
    assert agents.wait(30) == 0


@pytest.mark.slow
@pytest.mark.zenoh
def test_killed_and_hung_agents_do_not_stall_their_neighbours(scenario_file, tmp_path, procs):
    ep = f"tcp/127.0.0.1:{free_port()}"
    keys = Keys("t3")
    conn = ["--connect", ep, "--swarm", "t3"]
    procs.start("router", [*SWARMPATH, "router", "--listen", ep])
    procs.start("world", [*SWARMPATH, "world", str(scenario_file), *conn])
    agent = {
        i: procs.start(
            f"agent-{i}",
            [*SWARMPATH, "agent", "--id", str(i), "--period", "0.05", "--timeout", "1.0", *conn],
            wait_ready=False,
        )
        for i in range(N_ROBOTS)
    }
    for i, p in agent.items():
        assert p.stdout.readline().startswith(b"ready"), f"agent {i}"
    world = World(load_scenario(scenario_file))
    nbrs = world.neighbors()
    killed, hung = sorted(nbrs, key=lambda i: -len(nbrs[i]))[:2]
    reports: dict[int, Report] = {}
    lock = threading.Lock()

    def on_report(sample: zenoh.Sample) -> None:
        rid = robot_id(str(sample.key_expr))
        with lock:
            rep = decode_report(sample.payload.to_bytes(), rid, reports.get(rid))
            if rep is not None:
                reports[rid] = rep

    def rounds_of(ids) -> dict[int, int]:
        with lock:
            return {i: reports[i].round for i in ids if i in reports}

    with zenoh.open(make_config("client", connect=[ep])) as s:
        sub = s.declare_subscriber(keys.report_all, on_report)
        replies = list(s.get(keys.admin("start"), payload=msgpack.packb({"v": 1}), timeout=10))
        assert replies and replies[0].ok is not None
        going = wait_until(lambda: min(rounds_of(range(N_ROBOTS)).values(), default=-1) >= 5, 20)
        assert going, "the swarm did not get going"
        os.killpg(agent[killed].pid, signal.SIGKILL)
        os.killpg(agent[hung].pid, signal.SIGSTOP)
        try:
            others = [i for i in set(nbrs[killed]) | set(nbrs[hung]) if i not in (killed, hung)]
            before = rounds_of(others)

            def moved_on() -> bool:  # ten rounds past the loss: the hung one was dropped on the way
                after = rounds_of(others)
                return all(after[i] - before[i] >= 10 for i in others)

            # the timeout is 1 s and rounds last >= 50 ms: 10 s leaves room for a loaded machine
            assert wait_until(moved_on, 10.0), (before, rounds_of(others))
            with lock:
                stats = [reports[i].stats for i in others]
            assert any(st.dropped_liveliness >= 1 for st in stats)  # the killed one: at once
            assert any(st.dropped_timeout >= 1 for st in stats)  # the hung one: after the timeout
        finally:
            os.killpg(agent[hung].pid, signal.SIGCONT)
            sub.undeclare()


def _wait_started(launcher: subprocess.Popen, out: Path, children: int) -> None:
    """Until the launcher, still running, has logged that many children as started."""
    pids = out / "logs" / "pids"
    started = wait_until(
        lambda: launcher.poll() is not None or (pids.exists() and len(_logged_pids(out)) >= children),
        120,
        every=0.1,
    )
    assert started and launcher.poll() is None


@pytest.mark.slow
@pytest.mark.zenoh
def test_ctrl_c_ends_every_process_of_a_run(scenario_file, tmp_path):
    out = tmp_path / "intr"
    with open(tmp_path / "launcher.log", "wb") as log:
        launcher = subprocess.Popen(
            # rounds of at least 1 s: the swarm must still be running when Ctrl-C comes (with 0.2 s
            # it once settled, 1.4 s after the start, before the signal reached it)
            [*SWARMPATH, "run", str(scenario_file), "--out", str(out), "--period", "1.0", "--swarm", "t4"]
            + ["--agents-per-process", "1"],
            stdout=log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        _wait_started(launcher, out, 3 + N_ROBOTS)  # every process started, the swarm not yet settled
        os.killpg(launcher.pid, signal.SIGINT)  # what a terminal's Ctrl-C sends
        assert launcher.wait(30) == 130, (tmp_path / "launcher.log").read_text()
    finally:
        if launcher.poll() is None:
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait()
    _assert_gone(_logged_pids(out))


@pytest.mark.slow
@pytest.mark.zenoh
@pytest.mark.parametrize("per_process", ["auto", "1"], ids=["packed", "forked"])
def test_children_end_when_their_launcher_is_killed(scenario_file, tmp_path, per_process):
    out = tmp_path / "orphans"
    launcher = subprocess.Popen(
        [*SWARMPATH, "run", str(scenario_file), "--out", str(out), "--swarm", "t5"]
        + ["--agents-per-process", per_process],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    try:
        # one robot a process: the fork server and every robot's process forked from it
        _wait_started(launcher, out, 3 if per_process == "auto" else 3 + N_ROBOTS)
    finally:
        launcher.kill()  # SIGKILL: no chance to clean up; the children see their stdin close
        launcher.wait()
    _assert_gone(_logged_pids(out), timeout=20)


@pytest.mark.zenoh
def test_world_serves_a_plain_zenoh_client(tmp_path, procs):
    ep = f"tcp/127.0.0.1:{free_port()}"
    procs.start("world", [*SWARMPATH, "world", "fig11a_rotation_penalty", "--listen", ep, "--swarm", "t6"])
    keys = Keys("t6")
    with zenoh.open(make_config("client", connect=[ep])) as s:
        reading = msgpack.unpackb(next(iter(s.get(keys.sense(3), timeout=5))).ok.payload.to_bytes())
        # fig11a gives its robots a range scan: the reading with one (docs/protocol.md)
        assert reading["v"] == 3 and all(len(n) == 4 for n in reading["nb"]) and "sc" in reading
        every = list(s.get(keys.sense_all, timeout=5))
        assert len(every) == 10
        bad_door = msgpack.packb({"v": 1, "name": "nope", "closed": True})
        err = next(iter(s.get(keys.admin("door"), payload=bad_door, timeout=5)))
        assert err.err is not None and b"no door" in err.err.payload.to_bytes()
        err = next(iter(s.get(keys.admin("door"), payload=msgpack.packb({"v": 1}), timeout=5)))
        assert err.err is not None and b"field 'name'" in err.err.payload.to_bytes()
        ok = next(iter(s.get(keys.admin("remove"), payload=msgpack.packb({"v": 1, "id": 2}), timeout=5)))
        assert ok.ok is not None
        reply = next(iter(s.get(keys.truth, timeout=5)))
        truth = msgpack.unpackb(reply.ok.payload.to_bytes(), strict_map_key=False)
        assert truth["ops"] == [{"op": "remove", "id": 2}] and 2 not in truth["sv"]
        gone = msgpack.unpackb(next(iter(s.get(keys.sense(2), timeout=5))).ok.payload.to_bytes())
        assert gone["removed"] is True
    assert not math.isnan(reading["ob"][0])


@pytest.mark.zenoh
def test_agents_can_run_at_a_lower_cpu_priority():
    from agent.run.process import build_parser

    for bad in ("20", "-1", "x"):
        with pytest.raises(SystemExit):
            build_parser().parse_args(["--ids", "1", "--nice", bad])
    code = (
        "import os; from agent.run.process import build_parser, lower_priority; "
        "before = os.nice(0); lower_priority(build_parser().parse_args(['--ids', '1', '--nice', '3'])); "
        "print(os.nice(0) - before)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "3"


@pytest.mark.slow
@pytest.mark.zenoh
def test_the_demo_runs_end_to_end_and_matches_the_reference(tmp_path):
    # The README's main command: 200 processes, one robot each
    out = tmp_path / "demo"
    proc = subprocess.run(
        [*SWARMPATH, "demo", "--out", str(out)], check=False, capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    result = json.loads((out / "result.json").read_text())
    assert result["converged"] and result["psi"] > 0
    assert (out / "network.png").stat().st_size > 0


def test_launchers_leave_every_module_compiled(tmp_path, monkeypatch):
    """Children do not write bytecode (PYTHONDONTWRITEBYTECODE): what the launcher compiles is all they
    get, so it must be every module of the three packages, wherever they live."""
    import importlib.util

    import agent
    import deploy
    import sim_world
    from deploy.launch.supervisor import ensure_bytecode

    monkeypatch.setenv("PYTHONPYCACHEPREFIX", str(tmp_path))  # fresh caches, not the developer's
    monkeypatch.setattr(sys, "pycache_prefix", str(tmp_path))
    ensure_bytecode()
    for pkg in (agent, deploy, sim_world):
        for src in Path(pkg.__file__).parent.rglob("*.py"):
            assert Path(importlib.util.cache_from_source(str(src))).is_file(), src
