"""`swarmpath host` on loopback (plain TCP, no root): it starts what the inventory assigns, in order,
restarts a child that dies, and ends everything on SIGTERM."""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from deploy.hosts.host import HostOptions, plan_slots
from deploy.hosts.inventory import load_inventory
from deploy.launch.supervisor import free_port
from sim_world.reference import compare, plan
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


def write_inventory(tmp: Path) -> Path:
    path = tmp / "inventory.toml"
    path.write_text(INVENTORY.format(scenario=SCENARIO, port=free_port()))
    return path


def test_plan_gives_each_child_its_config_and_the_routers_endpoints(tmp_path):
    inv = load_inventory(write_inventory(tmp_path))
    slots = plan_slots(inv, "a", HostOptions(out=tmp_path / "out"))
    assert [s.proc.name for s in slots] == ["router", "world", "agents-0", "agents-1", "monitor"]
    router = slots[0].argv
    assert router[router.index("--listen") + 1] == str(inv.host("a").listen[0])
    agents = slots[2].argv
    assert agents[agents.index("--ids") + 1] == "0-4" and "--stdin-eof-exit" in agents
    cfg = json.loads(Path(agents[agents.index("--cfg") + 1]).read_text())
    assert cfg["mode"] == "client" and cfg["connect"]["endpoints"] == [str(inv.host("a").endpoint)]


def _lines(p: subprocess.Popen) -> queue.Queue:
    q: queue.Queue = queue.Queue()

    def read() -> None:
        assert p.stdout is not None
        for line in p.stdout:
            q.put(line.rstrip("\n"))
        q.put(None)

    threading.Thread(target=read, daemon=True).start()
    return q


def _wait(q: queue.Queue, prefix: str, timeout: float) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            line = q.get(timeout=0.2)
        except queue.Empty:
            continue
        assert line is not None, f"host exited before printing {prefix!r}"
        if line.startswith(prefix):
            return line
    raise AssertionError(f"no {prefix!r} within {timeout:g} s")


def test_host_runs_the_swarm_restarts_a_dead_child_and_ends_all_on_sigterm(tmp_path):
    inv = write_inventory(tmp_path)
    out = tmp_path / "a"
    p = subprocess.Popen(
        [sys.executable, "-m", "deploy.cli", "host", "--inventory", str(inv), "--name", "a", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    try:
        q = _lines(p)
        _wait(q, "ready host a", 60)
        _wait(q, "result ", 60)
        assert _wait(q, "exit monitor", 20) == "exit monitor 0"  # an observer that is done: not restarted
        s = load_scenario(SCENARIO)
        world = World(s)
        assert (
            compare(json.loads((out / "result.json").read_text()), plan(world, s.obj, s.cost, s.goal)) == []
        )
        children = [int(x) for x in subprocess.run(["pgrep", "-P", str(p.pid)], capture_output=True,
                                                   text=True, check=False).stdout.split()]  # fmt: skip
        assert len(children) == 4  # router, world, two agent processes (the monitor has finished)
        agents = [c for c in children if "agent.agent_process" in Path(f"/proc/{c}/cmdline").read_text()]
        os.kill(agents[0], signal.SIGKILL)
        _wait(q, "restart agents-", 10)
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=20) == 0
        for c in children:
            assert not Path(f"/proc/{c}").exists() or "zombie" in Path(f"/proc/{c}/status").read_text()
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
        p.stdout.close()
        p.stderr.close()
