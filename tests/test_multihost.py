"""Three network-namespace hosts, real Zenoh processes, mutual TLS and access control from the inventory.

    h0 "a": router a, and monitor clients (a subscriber, a liveliness watcher)
    h1 "b": router b, linked to a over mTLS; robot 4's agent, a client of router b
    h2 "c": no router ("this machine is robot 3"): robot 3's agent, a client of router b over the network

Every config comes from deploy.hosts.inventory (router_config/client_config via write_configs), every
certificate from deploy.hosts.certs; the programs are plain zenoh-python (tests/zenoh_probe.py). The lease is
set to LEASE_MS (transport/link/tx/lease) so a cut link is noticed in about that long. Skipped unless
root with iproute2.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from child_output import ChildOutput
from netns import NetnsLab, sweep_stale, unavailable_reason

from deploy.hosts.certs import issue_for_inventory
from deploy.hosts.inventory import load_inventory, write_configs

PROBE = str(Path(__file__).with_name("zenoh_probe.py"))
LEASE_MS = 2000
SWARM = "t"
KEY = f"swarmpath/{SWARM}"
READY_S = 15.0  # generous: namespaces, TLS handshakes, a loaded CI machine

_reason = unavailable_reason()
pytestmark = pytest.mark.skipif(_reason is not None, reason=_reason or "")


def _event(line: str) -> dict:
    try:
        return json.loads(line)
    except json.JSONDecodeError:
        return {"event": "noise", "line": line}


class Probe(ChildOutput[dict]):
    """A running zenoh_probe.py: its JSON events."""

    def __init__(self, popen: subprocess.Popen, name: str, err: Path) -> None:
        super().__init__(popen, name, _event, err)


def is_(event: str, key: str | None = None, payload_prefix: str | None = None) -> Callable[[dict], bool]:
    def pred(ev: dict) -> bool:
        return (
            ev["event"] == event
            and (key is None or ev.get("key") == key)
            and (payload_prefix is None or str(ev.get("payload", "")).startswith(payload_prefix))
        )

    return pred


INVENTORY = """
swarm = "{swarm}"
[security]
mode = "tls"
cert_dir = "certs"
[zenoh]
lease_ms = {lease}
retry_max_ms = 500
[monitor]
host = "a"
[[hosts]]
name = "a"
address = "{a}"
[[hosts]]
name = "b"
address = "{b}"
connect = ["a"]
robot = 4
[[hosts]]
name = "c"
address = "{c}"
router = false
connect = ["b"]
robot = 3
"""


class Deployment:
    def __init__(self, lab: NetnsLab, root: Path) -> None:
        self.lab, self.root = lab, root
        text = INVENTORY.format(
            swarm=SWARM, lease=LEASE_MS, a=lab.address(0), b=lab.address(1), c=lab.address(2)
        )
        (root / "inventory.toml").write_text(text)
        self.inv = load_inventory(root / "inventory.toml")
        issue_for_inventory(self.inv, root / "certs")
        self.cfg = {h: write_configs(self.inv, h, root / "cfg" / h) for h in ("a", "b", "c")}
        self.ns = {"a": 0, "b": 1, "c": 2}
        self.started = 0

    def start(self, host: str, cfg: str | Path, role: str, *keys: str, name: str = "") -> Probe:
        path = self.cfg[host][cfg] if isinstance(cfg, str) else cfg
        argv = [sys.executable, PROBE, "--cfg", str(path), role, *keys]
        name = name or f"{host}-{role}"
        self.started += 1
        err = self.root / "logs" / f"{self.started:02d}-{name}.err"
        err.parent.mkdir(exist_ok=True)
        with err.open("w") as f:  # the child keeps its own copy of the descriptor
            popen = self.lab.run_in(self.ns[host], argv, stderr=f)
        return Probe(popen, name, err)

    def start_ready(self, *args, **kw) -> Probe:
        p = self.start(*args, **kw)
        p.wait_for(is_("ready"), READY_S, "ready")
        return p


@pytest.fixture(scope="module")
def lab():
    sweep_stale()
    net = NetnsLab(3)
    try:
        net.start()
        yield net
    finally:
        net.close()
        assert net.leftovers() == [], "namespaces left behind"


@pytest.fixture(scope="module")
def dep(lab, tmp_path_factory):
    d = Deployment(lab, tmp_path_factory.mktemp("deploy"))
    d.start_ready("a", "router", "router")
    d.start_ready("b", "router", "router")
    d.monitor_sub = d.start_ready("a", "monitor", "sub", f"{KEY}/**", name="monitor-sub")
    d.watch = d.start_ready("a", "monitor", "watch", f"{KEY}/alive/*", name="monitor-watch")
    return d


@pytest.mark.netns
@pytest.mark.zenoh
def test_plan_matches_the_namespaces(dep):
    """The inventory gives what each namespace host starts."""
    assert set(dep.cfg["a"]) == {"router", "monitor"}
    assert set(dep.cfg["b"]) == {"router", "agents-0"}
    assert set(dep.cfg["c"]) == {"agents-0"}  # a robot's own computer: no router
    robot3 = json.loads(dep.cfg["c"]["agents-0"].read_text())
    assert robot3["connect"]["endpoints"] == [f"tls/{dep.lab.address(1)}:7447"]
    assert robot3["transport"]["link"]["tls"]["connect_certificate"].endswith("robot-3.crt")


@pytest.mark.netns
@pytest.mark.zenoh
def test_mtls_pub_sub_across_two_routers(dep):
    """Robot 3 on host c publishes; the monitor on host a receives it through router b and router a."""
    pub = dep.start_ready("c", "agents-0", "pub", f"{KEY}/state/3", f"{KEY}/report/3", name="robot3-pub")
    try:
        dep.monitor_sub.wait_for(is_("sample", f"{KEY}/state/3"), READY_S, "state/3 from robot 3")
        dep.monitor_sub.wait_for(is_("sample", f"{KEY}/report/3"), READY_S, "report/3 from robot 3")
    finally:
        dep.lab.stop(pub.p)


@pytest.mark.netns
@pytest.mark.zenoh
def test_robot_cannot_publish_another_robots_state(dep):
    """robot-3's certificate putting on state/4 is dropped by router b; its own state/3, interleaved, is not."""
    forger = dep.start_ready(
        "c", "agents-0", "pub", f"{KEY}/state/3", f"{KEY}/state/4", f"{KEY}/alive/9", name="forger"
    )
    try:
        sub = dep.monitor_sub
        sub.wait_new(is_("sample", f"{KEY}/state/3"), READY_S, "robot 3's own state")
        # 20 more of its own puts arrive; each was followed by a forged one at once
        for _ in range(20):
            sub.wait_new(is_("sample", f"{KEY}/state/3"), 5.0, "robot 3's own state")
    finally:
        dep.lab.stop(forger.p)
    received = [ev["key"] for ev in sub.pump() if ev["event"] == "sample"]
    assert f"{KEY}/state/4" not in received
    assert f"{KEY}/alive/9" not in received
    # the key itself is routable: robot 4's own certificate may put on it
    legit = dep.start_ready("b", "agents-0", "pub", f"{KEY}/state/4", name="robot4-pub")
    try:
        sub.wait_new(is_("sample", f"{KEY}/state/4"), READY_S, "robot 4's own state")
    finally:
        dep.lab.stop(legit.p)


def _client_cfg(dep: Deployment, name: str, tls: dict | None, endpoint: str | None = None) -> Path:
    cfg = json.loads(dep.cfg["c"]["agents-0"].read_text())
    if tls is None:
        cfg["transport"]["link"].pop("tls")
    else:
        cfg["transport"]["link"]["tls"].update(tls)
    if endpoint:
        cfg["connect"]["endpoints"] = [endpoint]
    path = dep.root / f"{name}.json5"
    path.write_text(json.dumps(cfg))
    return path


@pytest.mark.netns
@pytest.mark.zenoh
def test_clients_without_a_valid_certificate_cannot_connect(dep):
    """A certificate from another CA, no certificate, or plain TCP: the session does not open."""
    from deploy.hosts.certs import CertSpec, issue

    rogue_dir = dep.root / "rogue"
    issue([CertSpec("robot-3")], rogue_dir)  # right name, wrong CA
    b = dep.lab.address(1)
    cases = {
        "rogue-ca": _client_cfg(
            dep, "rogue-ca",
            {"connect_certificate": str(rogue_dir / "robot-3.crt"), "connect_private_key": str(rogue_dir / "robot-3.key")},
        ),
        "no-cert": _client_cfg(dep, "no-cert", {"enable_mtls": False, "connect_certificate": None, "connect_private_key": None}),
        "plain-tcp": _client_cfg(dep, "plain-tcp", None, endpoint=f"tcp/{b}:7447"),
    }  # fmt: skip
    before = len(dep.monitor_sub.pump())
    probes = {
        name: dep.start("c", path, "pub", f"{KEY}/state/3", f"{KEY}/report/3", name=name)
        for name, path in cases.items()
    }
    for name, p in probes.items():
        rc = p.wait_exit(READY_S)
        assert rc == 1, f"{name}: expected the session to fail to open, exit {rc}, events {p.seen}"
        assert [ev["event"] for ev in p.seen] == ["error"] and p.ended, f"{name}: {p.seen}"
    # they never opened a session, so they sent nothing; the subscriber confirms it
    assert [ev for ev in dep.monitor_sub.pump()[before:] if ev["event"] == "sample"] == []


def cut_and_heal(dep: Deployment, host: int, key: str, also: str | None = None) -> tuple[float, float]:
    """Cut host's cable: key's token (and also's) goes; restore it: they return. (detect, heal) [s]."""
    lab, watch = dep.lab, dep.watch

    def after(event: str, k: str, t: float) -> Callable[[dict], bool]:
        return lambda ev: is_(event, k)(ev) and ev["t"] > t

    cut = time.time()
    lab.link_down(host)
    gone = watch.wait_new(is_("gone", key), 3 * LEASE_MS / 1000, f"{key} gone")
    if also:
        watch.wait_for(after("gone", also, cut), 2.0, f"{also} gone")
    healed = time.time()
    lab.link_up(host)
    back = watch.wait_new(is_("alive", key), 5 * LEASE_MS / 1000, f"{key} back")
    if also:
        watch.wait_for(after("alive", also, healed), 5.0, f"{also} back")
    return gone["t"] - cut, back["t"] - healed


@pytest.mark.netns
@pytest.mark.zenoh
def test_cut_link_drops_the_token_within_the_lease_and_heal_restores_it(dep, record_property):
    """Cut c's cable: robot 3's token is gone at a after ~lease; b's robot stays; restore: it returns.
    Then cut b (a router link): both robots' tokens go; restore: both return."""
    lab, watch = dep.lab, dep.watch
    t3 = dep.start_ready("c", "agents-0", "token", f"{KEY}/alive/3", name="robot3-token")
    t4 = dep.start_ready("b", "agents-0", "token", f"{KEY}/alive/4", name="robot4-token")
    try:
        watch.wait_for(is_("alive", f"{KEY}/alive/3"), READY_S, "robot 3 alive")
        watch.wait_for(is_("alive", f"{KEY}/alive/4"), READY_S, "robot 4 alive")

        detect_c, heal_c = cut_and_heal(dep, 2, f"{KEY}/alive/3")
        assert [ev for ev in watch.pump() if ev["event"] == "gone" and ev["key"] == f"{KEY}/alive/4"] == []
        detect_b, heal_b = cut_and_heal(dep, 1, f"{KEY}/alive/4", also=f"{KEY}/alive/3")
    finally:
        lab.stop(t3.p)
        lab.stop(t4.p)
    measured = {"detect_client_cut_s": detect_c, "heal_client_s": heal_c}
    measured |= {"detect_router_cut_s": detect_b, "heal_router_s": heal_b}
    for name, value in measured.items():
        record_property(name, round(value, 3))
    print(
        f"lease {LEASE_MS} ms: client cut seen in {detect_c:.2f} s, back {heal_c:.2f} s after heal; "
        f"router cut seen in {detect_b:.2f} s, back {heal_b:.2f} s after heal"
    )
    # the lease is what notices a silent link: not much sooner than it, and well within two of them
    assert 0.5 * LEASE_MS / 1000 <= detect_c <= 2 * LEASE_MS / 1000 + 0.5
    assert 0.5 * LEASE_MS / 1000 <= detect_b <= 2 * LEASE_MS / 1000 + 0.5
