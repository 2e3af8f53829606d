"""The routers' access control: as data (who may do what), then live on loopback through a TLS router."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from agent.protocol.keys import Keys
from deploy.hosts.certs import issue_for_inventory
from deploy.hosts.inventory import (
    Identity,
    client_config,
    identities,
    parse_inventory,
    router_config,
)
from deploy.hosts.security import (
    ALONE,
    KEY_RATE,
    OWN,
    ROLE_GRANTS,
    RUNS,
    SPANS,
    VERBS,
    access_control,
    client_tls,
    router_tls,
)

PROBE = str(Path(__file__).with_name("zenoh_probe.py"))
S = "swarmpath/lab"


def allowed(acl: dict, cn: str, flow: str, message: str, key: str) -> bool:
    """What the router would decide (default deny): some policy of a subject naming cn allows it."""
    subjects = {s["id"] for s in acl["subjects"] if cn in s.get("cert_common_names", [])}
    rules = {r["id"]: r for r in acl["rules"]}
    for pol in acl["policies"]:
        if subjects & set(pol["subjects"]):
            for rid in pol["rules"]:
                r = rules[rid]
                if (
                    flow in r["flows"]
                    and message in r["messages"]
                    and any(zenoh.KeyExpr(e).includes(zenoh.KeyExpr(key)) for e in r["key_exprs"])
                ):
                    return r["permission"] == "allow"
    return acl["default_permission"] == "allow"


@pytest.fixture(scope="module")
def acl():
    subjects = [
        Identity("router-a", "router", "a"),
        Identity("robot-3", "agents", "c", (3,)),
        Identity("agents-b-0", "agents", "b", (10, 11)),
        Identity("world", "world", "a"),
        Identity("monitor", "monitor", "a"),
        Identity("operator", "operator", "a"),
    ]
    return access_control(subjects, Keys("lab"))


def test_acl_is_well_formed(acl):
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    ids = [r["id"] for r in acl["rules"]]
    assert len(ids) == len(set(ids))
    subjects = {s["id"] for s in acl["subjects"]}
    for pol in acl["policies"]:
        assert set(pol["rules"]) <= set(ids) and set(pol["subjects"]) <= subjects
    for r in acl["rules"]:
        for e in r["key_exprs"]:
            zenoh.KeyExpr(e)  # a valid key expression
    json.dumps(acl)


@pytest.mark.parametrize(
    "cn, flow, message, key, ok",
    [
        # a robot writes only its own keys
        ("robot-3", "ingress", "put", f"{S}/state/3", True),
        ("robot-3", "ingress", "put", f"{S}/report/3", True),
        ("robot-3", "ingress", "put", f"{S}/state/4", False),
        ("robot-3", "ingress", "delete", f"{S}/state/4", False),
        ("robot-3", "ingress", "put", f"{S}/report/4", False),
        ("robot-3", "ingress", "put", f"{S}/world/mission", False),
        ("robot-3", "ingress", "put", f"{S}/control/stop", False),
        ("robot-3", "ingress", "liveliness_token", f"{S}/alive/3", True),
        ("robot-3", "ingress", "liveliness_token", f"{S}/alive/4", False),
        ("robot-3", "ingress", "declare_queryable", f"{S}/world/sense/3", False),  # no fake world
        # ... and reads what it needs
        ("robot-3", "ingress", "declare_subscriber", f"{S}/state/*", True),
        ("robot-3", "egress", "put", f"{S}/state/4", True),
        ("robot-3", "ingress", "query", f"{S}/world/sense/3", True),
        ("robot-3", "egress", "reply", f"{S}/world/sense/3", True),
        ("robot-3", "ingress", "query", f"{S}/world/sense/4", False),  # not another robot's senses
        ("robot-3", "ingress", "query", f"{S}/world/mission", True),
        ("robot-3", "ingress", "declare_liveliness_subscriber", f"{S}/alive/*", True),
        ("robot-3", "egress", "liveliness_token", f"{S}/alive/4", True),
        ("robot-3", "ingress", "declare_subscriber", f"{S}/report/*", False),
        ("robot-3", "ingress", "put", "swarmpath/other/state/3", False),  # another swarm
        # a packed process writes the keys of each of its robots
        ("agents-b-0", "ingress", "put", f"{S}/state/10", True),
        ("agents-b-0", "ingress", "put", f"{S}/state/11", True),
        ("agents-b-0", "ingress", "put", f"{S}/state/12", False),
        ("agents-b-0", "ingress", "liveliness_token", f"{S}/alive/11", True),
        # the world serves, it does not speak for robots
        ("world", "ingress", "declare_queryable", f"{S}/world/sense/*", True),
        ("world", "egress", "query", f"{S}/world/sense/3", True),
        ("world", "ingress", "reply", f"{S}/world/sense/3", True),
        ("world", "ingress", "put", f"{S}/world/mission", True),
        ("world", "ingress", "put", f"{S}/state/3", False),
        # the monitor reads everything and writes only control
        ("monitor", "ingress", "declare_subscriber", f"{S}/**", True),
        ("monitor", "egress", "put", f"{S}/report/3", True),
        ("monitor", "ingress", "put", f"{S}/control/stop", True),
        ("monitor", "ingress", "put", f"{S}/state/3", False),
        ("monitor", "ingress", "liveliness_token", f"{S}/alive/3", False),
        # world admin, ground truth and robot control: the monitor's and the operator's alone
        ("monitor", "ingress", "query", f"{S}/world/admin/remove", True),
        ("operator", "ingress", "query", f"{S}/world/admin/remove", True),
        ("operator", "ingress", "query", f"{S}/world/truth", True),
        ("operator", "ingress", "put", f"{S}/control/3", True),
        ("operator", "ingress", "put", f"{S}/state/3", False),
        ("operator", "ingress", "liveliness_token", f"{S}/alive/3", False),
        ("robot-3", "ingress", "query", f"{S}/world/admin/remove", False),
        ("robot-3", "ingress", "query", f"{S}/world/truth", False),
        ("robot-3", "ingress", "put", f"{S}/control/3", False),
        ("robot-3", "ingress", "put", f"{S}/world/sense/4", False),
        ("robot-3", "ingress", "liveliness_token", f"{S}/gone/4", False),
        ("world", "ingress", "query", f"{S}/world/admin/remove", False),
        # routers pass everything between hosts; a stranger nothing
        ("router-a", "ingress", "put", f"{S}/state/3", True),
        ("router-a", "egress", "liveliness_token", f"{S}/alive/3", True),
        ("robot-99", "ingress", "put", f"{S}/state/99", False),
        ("stranger", "ingress", "declare_subscriber", f"{S}/**", False),
    ],
)
def test_who_may_do_what(acl, cn, flow, message, key, ok):
    assert allowed(acl, cn, flow, message, key) is ok


def test_the_rules_take_every_key_from_the_runtimes_keys():
    class FleetKeys(Keys):
        def state(self, rid: int) -> str:
            return f"fleet/{self.swarm}/s/{rid}"

    acl = access_control([Identity("robot-3", "agents", "c", (3,))], FleetKeys("x"))
    assert allowed(acl, "robot-3", "ingress", "put", "fleet/x/s/3")
    assert not allowed(acl, "robot-3", "ingress", "put", "swarmpath/x/state/3")
    for role, grants in ROLE_GRANTS.items():
        for verb, builder, whose in grants:
            member = getattr(Keys, builder)
            assert verb in VERBS and whose in (OWN, ALONE, RUNS, SPANS, None), (role, verb, builder)
            assert isinstance(member, property) == (whose is None), (role, builder)  # ids only for a method


def test_tls_fragments():
    c = client_tls(Path("/c"), "robot-3")
    assert c == {
        "root_ca_certificate": "/c/ca.crt",
        "enable_mtls": True,
        "connect_certificate": "/c/robot-3.crt",
        "connect_private_key": "/c/robot-3.key",
        "verify_name_on_connect": True,
    }
    r = router_tls(Path("/c"), "router-a", verify_names=False)
    assert r["listen_certificate"] == r["connect_certificate"] == "/c/router-a.crt"
    assert r["enable_mtls"] is True and r["verify_name_on_connect"] is False


# ---------------------------------------------------------------------------------------------------------
# Live, on loopback (no root needed): one TLS router with the access control, clients in this process.


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def loopback(tmp_path_factory):
    root = tmp_path_factory.mktemp("loopback")
    port = _free_port()
    data = {
        "swarm": "lab",
        "security": {"mode": "tls", "cert_dir": str(root / "certs")},
        "world": {"host": "a"},
        "monitor": {"host": "a"},
        "hosts": [
            {"name": "a", "address": "127.0.0.1", "listen": [f"tls/127.0.0.1:{port}"], "robots": "3-4"},
        ],
    }
    inv = parse_inventory(data, base=root)
    issue_for_inventory(inv, root / "certs")
    (root / "router.json5").write_text(json.dumps(router_config(inv, "a")))
    router = subprocess.Popen(
        [sys.executable, PROBE, "--cfg", str(root / "router.json5"), "router"],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert router.stdout is not None
        line = router.stdout.readline()
        assert '"ready"' in line, line
        yield inv
    finally:
        router.terminate()
        router.wait(timeout=10)
        if router.stdout is not None:
            router.stdout.close()


def _open(inv, cn: str) -> zenoh.Session:
    return zenoh.open(zenoh.Config.from_json5(json.dumps(client_config(inv, "a", cn))))


class Inbox:
    """Collects samples on Zenoh's thread (append only) and waits on the test's thread."""

    def __init__(self) -> None:
        self.items: list[tuple[str, str]] = []
        self.payloads: list[tuple[str, str]] = []  # (key, payload)
        self._cv = threading.Condition()

    def __call__(self, sample: zenoh.Sample) -> None:
        with self._cv:
            self.items.append((str(sample.kind), str(sample.key_expr)))
            self.payloads.append((str(sample.key_expr), sample.payload.to_string()))
            self._cv.notify_all()

    def wait_for(self, item: tuple[str, str], timeout: float = 5.0) -> None:
        with self._cv:
            assert self._cv.wait_for(lambda: item in self.items, timeout), f"{item} not in {self.items}"

    def wait_for_payload(self, item: tuple[str, str], timeout: float = 5.0) -> None:
        with self._cv:
            assert self._cv.wait_for(lambda: item in self.payloads, timeout), f"{item} not in {self.payloads}"

    def wait_for_any(self, timeout: float) -> None:
        with self._cv:
            self._cv.wait(timeout)


def _until_seen(session: zenoh.Session, key: str, inbox: Inbox, timeout: float = 10.0) -> None:
    """Put "warm" on key until inbox has it: the path from session to that subscriber is up."""
    deadline = time.monotonic() + timeout
    while ("SampleKind.PUT", key) not in inbox.items:
        assert time.monotonic() < deadline, f"{key} never arrived"
        session.put(key, b"warm")
        inbox.wait_for_any(0.05)


@pytest.mark.zenoh
def test_live_acl_through_a_tls_router(loopback):
    inv = loopback
    assert [i.cn for i in identities(inv)] == ["router-a", "robot-3", "robot-4", "world", "monitor"]
    with (
        _open(inv, "world") as world,
        _open(inv, "monitor") as mon,
        _open(inv, "robot-3") as r3,
        _open(inv, "robot-4") as r4,
    ):

        def sense(query: zenoh.Query) -> None:
            query.reply(query.key_expr, b"reading")
            query.drop()

        queryable = world.declare_queryable(f"{S}/world/sense/*", sense)
        seen, alive, r3_seen = Inbox(), Inbox(), Inbox()
        sub = mon.declare_subscriber(f"{S}/**", seen)
        watch = mon.liveliness().declare_subscriber(f"{S}/alive/*", alive, history=True)
        r3_sub = r3.declare_subscriber(f"{S}/state/*", r3_seen)
        _until_seen(r3, f"{S}/state/3", seen)
        _until_seen(r4, f"{S}/state/4", seen)
        _until_seen(r4, f"{S}/state/4", r3_seen)
        # forged first, rightful last: what one session sends crosses the router in order, so once the
        # rightful one has arrived, the forged one had every chance to arrive before it
        tokens = [
            r3.liveliness().declare_token(f"{S}/alive/4"),
            r3.liveliness().declare_token(f"{S}/alive/3"),
        ]
        alive.wait_for(("SampleKind.PUT", f"{S}/alive/3"))
        before = len(seen.payloads)
        for _ in range(5):
            r3.put(f"{S}/state/4", b"forged")
            world.put(f"{S}/state/3", b"world-forged")
            mon.put(f"{S}/state/4", b"monitor-forged")
            r3.put(f"{S}/state/3", b"own")
            r4.put(f"{S}/state/4", b"own")
            # a round apart, as a robot puts its key: the router passes at most KEY_RATE puts a second
            # of one key from one session (deploy/hosts/security.py key_rate_limits), timed as they
            # reach it, and a session's transport sends puts queued together in one frame
            time.sleep(100 / KEY_RATE)
        r3.put(f"{S}/state/3", b"end")
        r4.put(f"{S}/state/4", b"end")
        world.put(f"{S}/world/mission", b"end")  # the world may put under world/**
        for key in (f"{S}/state/3", f"{S}/state/4", f"{S}/world/mission"):
            seen.wait_for_payload((key, "end"))
        own = [r.ok.payload.to_string() for r in r3.get(f"{S}/world/sense/3", timeout=3) if r.ok]
        other = [r.ok.payload.to_string() for r in r3.get(f"{S}/world/sense/4", timeout=3) if r.ok]
        del tokens, queryable, sub, watch, r3_sub
    assert own == ["reading"] and other == []
    assert ("SampleKind.PUT", f"{S}/alive/4") not in alive.items  # robot 3's forged token never arrived
    # only the rightful owners' puts crossed the router (the monitor's own puts reach its own subscriber
    # without crossing it: a session's local delivery is never filtered). A "warm" put of _until_seen
    # may still have been on its way at `before`: it is a rightful owner's, and not what is counted.
    crossed = [(key, payload) for key, payload in seen.payloads[before:] if payload != "warm"]
    assert all(key in (f"{S}/state/3", f"{S}/state/4") for key, payload in seen.payloads if payload == "warm")
    assert sorted(crossed) == sorted(
        [(f"{S}/state/3", "own")] * 5 + [(f"{S}/state/4", "own")] * 5 + [(f"{S}/state/4", "monitor-forged")] * 5
        + [(f"{S}/state/3", "end"), (f"{S}/state/4", "end"), (f"{S}/world/mission", "end")]
    )  # fmt: skip
