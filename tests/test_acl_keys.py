"""The routers' access-control table grants every key the runtime uses (agent/keys.py), role by role.

With default deny a missing grant is silent: the put or declaration is dropped and the swarm just never
converges. So the uses are listed here from the runtime's own key builders and each one is checked
against the generated rules with Zenoh's key-expression inclusion.
"""

from __future__ import annotations

import pytest
import zenoh

from agent.keys import Keys
from deploy.hosts.inventory import Identity
from deploy.hosts.security import VERBS, access_control

SWARM = "lab"
K = Keys(SWARM)
ME, OTHER = 3, 7

USES = {
    "agents": [
        ("publish", K.state(ME)), ("publish", K.report(ME)), ("token", K.alive(ME)),
        ("query", K.sense(ME)), ("subscribe", K.sense(ME)), ("subscribe", K.state(OTHER)),
        ("query", K.mission), ("query", K.start), ("subscribe", K.start),
        ("subscribe", K.control(ME)), ("watch", K.alive(OTHER)), ("learn", K.state(ME)),
        ("learn", K.report_all),  # the monitor's subscription, forwarded to the robot's publisher
        ("subscribe", K.batch(10, 19)), ("watch", K.batch_all),
    ],
    "world": [
        ("serve", K.sense_all), ("serve", K.mission), ("serve", K.start), ("serve", K.truth),
        ("serve", K.admin_all), ("publish", K.sense(OTHER)), ("publish", K.start), ("publish", K.events),
        ("learn", K.sense(OTHER)),
    ],
    "monitor": [
        ("subscribe", K.report_all), ("subscribe", K.report_batch_all), ("subscribe", K.events), ("query", K.truth), ("query", K.admin("start")),
        ("query", K.sense_all), ("watch", K.alive_all), ("publish", K.control(OTHER)), ("learn", K.control(OTHER)),
    ],
}  # fmt: skip


def allowed(acl: dict, cn: str, flow: str, message: str, key: str) -> bool:
    rules = {r["id"]: r for r in acl["rules"]}
    policy = next(p for p in acl["policies"] if p["subjects"] == [cn])
    ke = zenoh.KeyExpr(key)
    return any(
        flow in rules[r]["flows"]
        and message in rules[r]["messages"]
        and any(zenoh.KeyExpr(e).includes(ke) for e in rules[r]["key_exprs"])
        for r in policy["rules"]
    )


SUBJECTS = [
    Identity("router-a", "router", "a"),
    Identity(f"robot-{ME}", "agents", "a", (ME,)),
    Identity("world", "world", "a"),
    Identity("monitor", "monitor", "a"),
]
CN = {"agents": f"robot-{ME}", "world": "world", "monitor": "monitor"}


@pytest.mark.parametrize("role", sorted(USES))
def test_every_key_the_runtime_uses_is_granted(role):
    acl = access_control(SUBJECTS, SWARM)
    missing = [
        (verb, key, flow, m)
        for verb, key in USES[role]
        for flow, messages in VERBS[verb]
        for m in messages
        if not allowed(acl, CN[role], flow, m, key)
    ]
    assert missing == []


def test_a_robot_may_not_write_another_robots_keys():
    acl = access_control(SUBJECTS, SWARM)
    cn = CN["agents"]
    for key in (K.state(OTHER), K.report(OTHER)):
        assert not allowed(acl, cn, "ingress", "put", key)
    assert not allowed(acl, cn, "ingress", "liveliness_token", K.alive(OTHER))
    assert not allowed(acl, cn, "ingress", "put", K.start)  # only the world says the swarm runs
    assert not allowed(acl, cn, "ingress", "declare_queryable", K.sense(OTHER))  # nor impersonates it


def test_a_packed_process_may_batch_only_its_own_runs():
    packed = Identity("agents-a-0", "agents", "a", (10, 11, 12, 20))  # a run 10-12 and a robot alone
    acl = access_control([*SUBJECTS, packed], SWARM)
    for verb in ("publish", "token"):
        for flow, messages in VERBS[verb]:
            assert all(allowed(acl, packed.cn, flow, m, K.batch(10, 12)) for m in messages)
    assert allowed(acl, packed.cn, "ingress", "put", K.report_batch(10, 12))
    assert not allowed(acl, packed.cn, "ingress", "put", K.report_batch(10, 13))
    assert allowed(acl, packed.cn, "ingress", "put", K.state(20))
    for key in (K.batch(10, 13), K.batch(11, 12), K.batch(20, 21), K.batch(0, 99)):
        assert not allowed(acl, packed.cn, "ingress", "put", key)
        assert not allowed(acl, packed.cn, "ingress", "liveliness_token", key)
    assert not allowed(acl, CN["agents"], "ingress", "put", K.batch(3, 4))  # one robot batches nothing
