"""`swarmpath host` on loopback (plain TCP, no root): it starts what the inventory assigns, in order,
restarts a child that dies, and ends everything on SIGTERM."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from child_output import ChildOutput, starts
from processes import assert_gone, logged_pids

from deploy.hosts.certs import issue_for_inventory
from deploy.hosts.host import HostOptions, plan_slots
from deploy.hosts.inventory import InventoryError, load_inventory
from deploy.launch.supervisor import free_port
from sim_world.reference.paper import compare, plan
from sim_world.scenario import load_scenario
from sim_world.world import World

SCENARIO = "fig11a_rotation_penalty"

INVENTORY = """
swarm = "lo"
[security]
mode = "tcp"
[world]
host = "a"
scenario = "{scenario}"
[monitor]
host = "a"
[[hosts]]
name = "a"
address = "127.0.0.1"
listen = ["tcp/127.0.0.1:{port}"]
robots = "0-9"
agents_per_process = 5
"""


def write_inventory(tmp: Path, per_process: int = 5) -> Path:
    path = tmp / "inventory.toml"
    text = INVENTORY.format(scenario=SCENARIO, port=free_port())
    path.write_text(text.replace("agents_per_process = 5", f"agents_per_process = {per_process}"))
    return path


def test_plan_gives_each_child_its_config_and_the_routers_endpoints(tmp_path):
    inv = load_inventory(write_inventory(tmp_path))
    slots = plan_slots(inv, "a", HostOptions(out=tmp_path / "out"))
    assert [s.proc.name for s in slots] == ["router", "world", "agents-0", "agents-1", "monitor"]
    router = slots[0].argv
    assert router[router.index("--listen") + 1] == str(inv.host("a").listen[0])
    agents = slots[2].argv
    assert agents[agents.index("--ids") + 1] == "0-4" and "--stdin-eof-exit" in agents
    assert agents[agents.index("--ready-timeout") + 1] == "180.0"  # it waits for the world as long
    patient = plan_slots(inv, "a", HostOptions(out=tmp_path / "out", ready_timeout=42.0))[2].argv
    assert patient[patient.index("--ready-timeout") + 1] == "42.0"
    cfg = json.loads(Path(agents[agents.index("--cfg") + 1]).read_text())
    assert cfg["mode"] == "client" and cfg["connect"]["endpoints"] == [str(inv.host("a").endpoint)]


@pytest.mark.parametrize("per_process", [1, 5])
def test_the_world_serves_the_witness_scan_where_a_robot_speaks_alone(tmp_path, per_process):
    """deploy/launch/witness_scan.py: a one-robot agent process anywhere in the inventory makes the world
    serve its scenario with the default scan (its file names none); packed robots only, as written."""
    path = write_inventory(tmp_path, per_process)
    path.write_text(path.read_text().replace(SCENARIO, "fig8_doors"))
    inv = load_inventory(path)
    world = plan_slots(inv, "a", HostOptions(out=tmp_path / "out"))[1].argv
    served = world[world.index("world") + 1]
    if per_process == 5:
        assert served == "fig8_doors"
        return
    assert served == str(tmp_path / "out" / "witness-scenario.json")
    assert json.loads(Path(served).read_text())["sensing"]["scan"]["beams"] == 90
    assert load_scenario(served).robots == load_scenario("fig8_doors").robots


def test_a_tls_hosts_agents_sign_with_their_own_key(tmp_path):
    text = tmp_path / "inventory.toml"
    text.write_text(
        INVENTORY.format(scenario=SCENARIO, port=free_port())
        .replace('mode = "tcp"', 'mode = "tls"\ncert_dir = "certs"')
        .replace("tcp/127.0.0.1", "tls/127.0.0.1")
    )
    inv = load_inventory(text)
    with pytest.raises(InventoryError, match="no roster.json in .*swarmpath certs"):
        plan_slots(inv, "a", HostOptions(out=tmp_path / "out"))
    issue_for_inventory(inv, tmp_path / "certs")
    agents = plan_slots(inv, "a", HostOptions(out=tmp_path / "out"))[3].argv
    assert agents[agents.index("--roster") + 1] == str(tmp_path / "certs" / "roster.json")
    assert agents[agents.index("--sign-key") + 1] == str(tmp_path / "certs" / "agents-a-1.sign")


def start_host(tmp: Path, per_process: int = 5) -> subprocess.Popen:
    """`swarmpath host --name a` of the loopback inventory, its output under tmp/a."""
    return _host(write_inventory(tmp, per_process), "a", tmp / "a")


def _host(inv: Path, name: str, out: Path) -> subprocess.Popen:
    argv = ["host", "--inventory", str(inv), "--name", name, "--out", str(out)]
    return subprocess.Popen(
        [sys.executable, "-m", "deploy.cli", *argv],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip


@contextmanager
def running_host(tmp: Path, per_process: int = 5) -> Iterator[tuple[subprocess.Popen, ChildOutput[str]]]:
    """start_host's process and its output, killed (its whole group) if a test leaves it running."""
    p = start_host(tmp, per_process)
    try:
        yield p, ChildOutput(p, "host a", str)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
        p.stdout.close()
        p.stderr.close()


@pytest.mark.slow
@pytest.mark.zenoh
def test_host_runs_the_swarm_restarts_a_dead_child_and_ends_all_on_sigterm(tmp_path):
    out = tmp_path / "a"
    with running_host(tmp_path) as (p, out_a):
        out_a.wait_for(starts("ready host a"), 60)
        out_a.wait_for(starts("result "), 60)
        assert (
            out_a.wait_for(starts("exit monitor"), 20) == "exit monitor 0"
        )  # an observer that is done: not restarted
        s = load_scenario(SCENARIO)
        world = World(s)
        assert (
            compare(json.loads((out / "result.json").read_text()), plan(world, s.obj, s.cost, s.goal)) == []
        )
        children = _children(p.pid)
        assert len(children) == 4  # router, world, two agent processes (the monitor has finished)
        os.kill(_agents(children)[0], signal.SIGKILL)
        out_a.wait_for(starts("restart agents-"), 10)
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=20) == 0
        for c in children:
            assert not Path(f"/proc/{c}").exists() or "zombie" in Path(f"/proc/{c}/status").read_text()


@pytest.mark.zenoh
def test_sigterm_while_starting_ends_what_was_started_and_exits_0(tmp_path):
    p = start_host(tmp_path)
    pids = tmp_path / "a" / "logs" / "pids"
    try:
        deadline = time.monotonic() + 30
        while not (pids.exists() and "world" in pids.read_text()):  # the router is up, the world starting
            assert time.monotonic() < deadline and p.poll() is None, "the host never started its world"
            time.sleep(0.05)  # a file has no event to wait on
        p.send_signal(signal.SIGTERM)
        stdout, _ = p.communicate(timeout=20)
        assert p.returncode == 0
        assert "ready host" not in stdout
        assert_gone(logged_pids(tmp_path / "a"))
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def _children(pid: int) -> list[int]:
    found = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True, check=False)
    return [int(x) for x in found.stdout.split()]


def _cmdline(pid: int) -> str:
    """A process's command line; empty once it is gone (a child listed a moment ago may have ended:
    the monitor, once it has written the result)."""
    try:
        return Path(f"/proc/{pid}/cmdline").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return ""


def _agents(pids: list[int]) -> list[int]:
    return [c for c in pids if "agent.run.process" in _cmdline(c)]


@pytest.mark.slow
@pytest.mark.zenoh
def test_one_robot_agents_are_forked_and_outlive_their_fork_server_in_interpreters_of_their_own(tmp_path):
    with running_host(tmp_path, per_process=1) as (p, out_a):
        out_a.wait_for(starts("ready host a"), 60)
        out_a.wait_for(starts("result "), 60)
        s = load_scenario(SCENARIO)
        result = json.loads((tmp_path / "a" / "result.json").read_text())
        assert compare(result, plan(World(s), s.obj, s.cost, s.goal)) == []
        servers = [c for c in _children(p.pid) if "agent.run.forkserver" in _cmdline(c)]
        assert len(servers) == 1 and not _agents(_children(p.pid))  # every agent is the server's child
        assert len(_children(servers[0])) == 10  # forked: each has the server's command line
        os.kill(servers[0], signal.SIGKILL)  # its children die with it, and are started again
        assert out_a.wait_for(starts("exit forks"), 10) == f"exit forks {-signal.SIGKILL}"
        deadline = time.monotonic() + 30
        while len(_agents(_children(p.pid))) < 10:  # each in an interpreter of its own, the host's child
            assert time.monotonic() < deadline and p.poll() is None, _children(p.pid)
            time.sleep(0.1)  # processes have no event to wait on
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=20) == 0
        assert_gone(logged_pids(tmp_path / "a"))


GAPS = """
swarm = "gaps"
robot_count = 10
[security]
mode = "tcp"
[world]
host = "a"
scenario = "{scenario}"
[monitor]
host = "a"
[[hosts]]
name = "a"
address = "127.0.0.1"
listen = ["tcp/127.0.0.1:{port_a}"]
robots = ["0-2", "4", "6-9"]
agents_per_process = 8
[[hosts]]
name = "b"
address = "127.0.0.1"
listen = ["tcp/127.0.0.1:{port_b}"]
connect = ["a"]
robots = ["3", "5"]
agents_per_process = 2
"""


@pytest.mark.slow
@pytest.mark.zenoh
def test_robots_between_the_gaps_of_a_packed_process_come_up_and_the_swarm_plans(tmp_path):
    """Host a's process hosts 0-2, 4 and 6-9, host b's 3 and 5: robots 3, 4 and 5 speak alone from
    packed processes. They were never seen alive (no token of their own), and the swarm never
    started; now the monitor starts it at once and its tree is the reference's."""
    inv = tmp_path / "inventory.toml"
    inv.write_text(GAPS.format(scenario=SCENARIO, port_a=free_port(), port_b=free_port()))
    hosts = {name: _host(inv, name, tmp_path / name) for name in ("a", "b")}
    try:
        out_a = ChildOutput(hosts["a"], "host a", str)
        started = out_a.wait_for(starts("started "), 60)
        assert json.loads(started.split(" ", 1)[1])["alive"] == 10
        out_a.wait_for(starts("result "), 30)
        s = load_scenario(SCENARIO)
        result = json.loads((tmp_path / "a" / "result.json").read_text())
        assert compare(result, plan(World(s), s.obj, s.cost, s.goal)) == []
    finally:
        for p in hosts.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in hosts.values():
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
            p.stdout.close()
            p.stderr.close()
