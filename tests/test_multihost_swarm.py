"""The whole swarm on three network-namespace hosts, each started by `swarmpath host` from one inventory.

    h0 "a": router a, world service, monitor
    h1 "b": router b (linked to a over mTLS), robots 0-15 in one agent process
    h2 "c": router c (linked to a over mTLS), robots 16-31 in one agent process

Checked against the centralized reference planner, robot by robot:
1. the monitor's result.json (over mTLS and the routers' access control, the robots signing what they
   advertise);
2. with a forger holding c's real certificate re-publishing b's robots' states with cost 0, and a
   client with a certificate of another CA: the tree is still the reference;
3. c's cable cut: c's robots drop out (lease), the others' tree is the reference without c's robots;
4. the cable back: c's robots rejoin, the original tree returns.
Every `swarmpath host` is then ended by SIGTERM and must exit 0 leaving no process in its namespace.
Skipped unless root with iproute2.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from child_output import ChildOutput, starts
from netns import NetnsLab, _pids_in, sweep_stale, unavailable_reason
from worlds import random_scenario

from deploy.hosts.certs import CertSpec, issue, issue_for_inventory
from deploy.hosts.host import HostOptions, plan_slots
from deploy.hosts.inventory import load_inventory
from sim_world.reference.paper import compare, plan
from sim_world.scenario import parse_scenario
from sim_world.world import World

HERE = Path(__file__).parent
SWARM = "ms"
N = 32
B_IDS, C_IDS = list(range(16)), list(range(16, 32))
LEASE_MS = 2000
WAIT_S = 60.0

_reason = unavailable_reason()
pytestmark = pytest.mark.skipif(_reason is not None, reason=_reason or "")

INVENTORY = """
swarm = "{swarm}"
robot_count = {n}
[security]
mode = "tls"
cert_dir = "certs"
[zenoh]
lease_ms = {lease}
retry_max_ms = 500
[world]
host = "a"
scenario = "./world.json"
[monitor]
host = "a"
[[hosts]]
name = "a"
address = "{a}"
[[hosts]]
name = "b"
address = "{b}"
connect = ["a"]
robots = "0-15"
agents_per_process = 16
[[hosts]]
name = "c"
address = "{c}"
connect = ["a"]
robots = "16-31"
agents_per_process = 16
"""


def scenario_dict() -> dict:
    d = random_scenario(1, N, 2.0, 0.5, "euclidean", False)
    d["comm_range"] = 1.6  # [m] dense enough that cutting c off still leaves a tree of b's robots
    return d


class Lab:
    def __init__(self, net: NetnsLab, root: Path, inventory: str = INVENTORY) -> None:
        self.net, self.root = net, root
        (root / "world.json").write_text(json.dumps(scenario_dict()))
        text = inventory.format(swarm=SWARM, n=N, lease=LEASE_MS, a=net.address(0), b=net.address(1),
                                c=net.address(2))  # fmt: skip
        (root / "inventory.toml").write_text(text)
        self.inv = load_inventory(root / "inventory.toml")
        issue_for_inventory(self.inv, root / "certs")
        self.ns = {"a": 0, "b": 1, "c": 2}
        self.hosts: dict[str, ChildOutput[str]] = {}
        self.n_started = 0

    def run(self, host: str, argv: list[str], name: str) -> ChildOutput[str]:
        self.n_started += 1
        log = self.root / "logs" / f"{self.n_started:02d}-{name}.err"
        log.parent.mkdir(exist_ok=True)
        with log.open("w") as err:
            p = self.net.run_in(self.ns[host], argv, stderr=err, cwd=str(HERE))
        return ChildOutput(p, name, str, log)

    def start_host(self, host: str) -> ChildOutput[str]:
        argv = [sys.executable, "-m", "deploy.cli", "host", "--inventory", str(self.root / "inventory.toml"),
                "--name", host, "--out", str(self.root / host)]  # fmt: skip
        self.hosts[host] = h = self.run(host, argv, f"host-{host}")
        return h

    def observe(self, alive: int, tag: str) -> dict:
        """The tree of the `alive` live robots, as an observer on host a writes it."""
        out = self.root / tag
        argv = [sys.executable, "-m", "deploy.observe.observer", "--cfg", str(self.root / "a" / "cfg" / "monitor.json5"),
                "--swarm", SWARM, "--alive", str(alive), "--out", str(out), "--wait", str(WAIT_S)]  # fmt: skip
        obs = self.run("a", argv, f"observe-{tag}")
        obs.wait_for(starts("result "), WAIT_S + 10)
        assert obs.p.wait(timeout=10) == 0
        return json.loads((out / "result.json").read_text())


def reference(without: list[int] = ()):
    s = parse_scenario(scenario_dict())
    world = World(s)
    for i in without:
        world.remove_robot(i)
    return plan(world, s.obj, s.cost, s.goal)


def three_hosts(tmp_path: Path, make: Callable[[NetnsLab, Path], Lab] = Lab) -> Iterator[Lab]:
    """The three namespace hosts with the lab `make` builds on them, torn down whatever happens."""
    sweep_stale()
    net = NetnsLab(3)
    try:
        net.start()
        yield make(net, tmp_path)
    finally:
        net.close()
        assert net.leftovers() == [], "namespaces left behind"


@pytest.fixture
def lab(tmp_path):
    yield from three_hosts(tmp_path)


@pytest.mark.slow
@pytest.mark.netns
@pytest.mark.zenoh
def test_three_hosts_over_mtls_forgery_partition_and_heal(lab, record_property):
    t0 = time.monotonic()
    for host in ("a", "b", "c"):  # by hand, in any order: the monitor starts the swarm when all are alive
        lab.start_host(host)
    for host, h in lab.hosts.items():
        h.wait_for(starts("ready host"), 90)
    line = lab.hosts["a"].wait_for(starts("result "), WAIT_S)
    summary = json.loads(line.partition(" ")[2])
    assert summary["converged"], summary
    result = json.loads((lab.root / "a" / "result.json").read_text())
    full = reference()
    assert sum(r.cost is not None for r in full.robots.values()) > N // 2  # a real tree, not a trivial one
    assert compare(result, full) == []
    converged_s = time.monotonic() - t0
    tls = json.loads((lab.root / "b" / "cfg" / "agents-0.json5").read_text())["transport"]["link"]["tls"]
    assert tls["enable_mtls"] and tls["connect_certificate"].endswith("agents-b-0.crt")
    signed = plan_slots(lab.inv, "b", HostOptions(out=lab.root / "plan"))[-1].argv  # as `host` started it
    assert signed[signed.index("--sign-key") + 1].endswith("agents-b-0.sign") and "--roster" in signed

    # --- forgery: c's own certificate lying about b's robots, and a certificate of another CA ---------
    rogue = lab.root / "rogue"
    issue([CertSpec("agents-c-0")], rogue)  # the right name, the wrong CA
    cfg_c = json.loads((lab.root / "c" / "cfg" / "agents-0.json5").read_text())
    cfg_c["transport"]["link"]["tls"].update(
        connect_certificate=str(rogue / "agents-c-0.crt"), connect_private_key=str(rogue / "agents-c-0.key")
    )
    (lab.root / "rogue.json5").write_text(json.dumps(cfg_c))
    forge = [sys.executable, str(HERE / "forger.py"), "--swarm", SWARM, "--victims", "1-15", "--cfg"]
    forger = lab.run("c", [*forge, str(lab.root / "c" / "cfg" / "agents-0.json5")], "forger")
    outsider = lab.run("c", [*forge, str(lab.root / "rogue.json5")], "outsider")
    forger.wait_for(starts('{"event": "ready"'), 20)
    forger.wait_for(
        starts('{"event": "forged"'), 20
    )  # it does receive b's states (reading is allowed) and lies
    assert outsider.p.wait(timeout=20) == 1  # no session without a certificate of the deployment's CA
    assert compare(lab.observe(N, "forged"), full) == []
    lab.net.stop(forger.p)

    # --- partition: cut c's cable -------------------------------------------------------------------
    t_cut = time.monotonic()
    lab.net.link_down(2)
    cut = lab.observe(len(B_IDS), "cut")
    partition_s = time.monotonic() - t_cut
    assert {r["id"] for r in cut["robots"]} == set(B_IDS)
    assert compare(cut, reference(without=C_IDS)) == []

    # --- heal ---------------------------------------------------------------------------------------
    t_heal = time.monotonic()
    lab.net.link_up(2)
    healed = lab.observe(N, "healed")
    heal_s = time.monotonic() - t_heal
    assert compare(healed, full) == []

    # --- SIGTERM ends every host and everything it started --------------------------------------------
    for host, h in lab.hosts.items():
        assert lab.net.stop(h.p) == 0, f"host {host} did not exit cleanly on SIGTERM"
        assert _pids_in(lab.net.hosts[lab.ns[host]]) == [], f"processes left in host {host}'s namespace"
    for name, value in {"converged_s": converged_s, "partition_s": partition_s, "heal_s": heal_s}.items():
        record_property(name, round(value, 2))
    print(f"3 hosts, {N} robots, mTLS: converged {converged_s:.1f} s after launch; cut c -> reference "
          f"without c in {partition_s:.1f} s; heal -> original tree in {heal_s:.1f} s")  # fmt: skip
