"""The routers' access-control table grants every key the runtime uses (agent/protocol/keys.py), role by role.

With default deny a missing grant is silent: the put or declaration is dropped and the swarm just never
converges. So the uses are listed here from the runtime's own key builders and each one is checked
against the generated rules with Zenoh's key-expression inclusion.
"""

from __future__ import annotations

import pytest
import zenoh

from agent.protocol.keys import Keys
from deploy.hosts.inventory import Identity
from deploy.hosts.security import VERBS, access_control

SWARM = "lab"
K = Keys(SWARM)
ME, OTHER = 3, 7

# role -> (verb, Keys builder, its arguments): every use of a key, named by the runtime's own builder.
USES = {
    "agents": [
        ("publish", "state", ME), ("publish", "report", ME), ("token", "alive", ME),
        ("query", "sense", ME), ("subscribe", "sense", ME), ("subscribe", "state", OTHER),
        ("query", "mission"), ("query", "start"), ("subscribe", "start"),
        ("subscribe", "control", ME), ("watch", "alive", OTHER), ("watch", "world_alive"), ("learn", "state", ME),
        ("learn", "report_all"),  # the monitor's subscription, forwarded to the robot's publisher
        ("subscribe", "batch", 10, 19), ("watch", "batch_all"), ("subscribe", "state_all"),
        ("query", "sense_bulk", ME, ME), ("subscribe", "sense_bulk", ME, ME), ("token", "gone", ME),
        ("publish", "actuator", ME), ("query", "sense_versions", ME, ME),
    ],
    "world": [
        ("serve", "sense_all"), ("serve", "mission"), ("serve", "start"), ("serve", "truth"),
        ("serve", "admin_all"), ("serve", "admin", "door"), ("publish", "sense", OTHER), ("publish", "start"),
        ("publish", "events"), ("token", "world_alive"), ("learn", "sense", OTHER), ("serve", "world_all"),
        ("serve", "sense_bulk_all"), ("publish", "sense_bulk", 10, 19), ("subscribe", "actuator_all"),
        ("subscribe", "actuator", OTHER), ("serve", "sense_versions_all"),
    ],
    "monitor": [
        ("subscribe", "report_all"), ("subscribe", "report_batch_all"), ("subscribe", "events"),
        ("query", "truth"), ("query", "admin", "start"), ("query", "sense_all"), ("watch", "alive_all"),
        ("publish", "control", OTHER), ("publish", "control_all"), ("learn", "control", OTHER), ("subscribe", "all"),
        ("watch", "batch_all"), ("watch", "gone_all"), ("watch", "gone", OTHER),
    ],
}  # fmt: skip
# Keys of a packed process, checked with its own identity below.
PACKED_USES = [("publish", "batch", 10, 12), ("token", "batch", 10, 12), ("publish", "report_batch", 10, 12),
               ("query", "sense_bulk", 10, 12), ("subscribe", "sense_bulk", 10, 12), ("query", "sense_bulk", 20, 20),
               ("publish", "actuator", 11), ("query", "sense_versions", 10, 12), ("publish", "warm", 10, 12)]  # fmt: skip


def key_of(builder: str, *args: object) -> str:
    member = getattr(K, builder)
    return member(*args) if args else member


def builders() -> set[str]:
    """Every key builder of Keys (methods and properties), whatever is added to it later."""
    return {
        name
        for name, member in vars(Keys).items()
        if not name.startswith("_") and (isinstance(member, property) or callable(member))
    }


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
    acl = access_control(SUBJECTS, K)
    missing = [
        (verb, builder, args, flow, m)
        for verb, builder, *args in USES[role]
        for flow, messages in VERBS[verb]
        for m in messages
        if not allowed(acl, CN[role], flow, m, key_of(builder, *args))
    ]
    assert missing == []


def test_every_key_builder_is_checked_against_the_rules():
    """A key added to agent/protocol/keys.py fails here until its uses are in USES (and so granted)."""
    used = {builder for uses in USES.values() for _, builder, *_ in uses}
    used |= {builder for _, builder, *_ in PACKED_USES}
    assert builders() - used == set()


def test_a_robot_may_not_write_another_robots_keys():
    acl = access_control(SUBJECTS, K)
    cn = CN["agents"]
    for key in (K.state(OTHER), K.report(OTHER), K.actuator(OTHER)):
        assert not allowed(acl, cn, "ingress", "put", key)
    assert not allowed(acl, cn, "ingress", "liveliness_token", K.alive(OTHER))
    assert not allowed(acl, cn, "ingress", "put", K.start)  # only the world says the swarm runs
    assert not allowed(acl, cn, "ingress", "declare_queryable", K.sense(OTHER))  # nor impersonates it


def test_a_packed_process_may_batch_only_its_own_runs():
    packed = Identity("agents-a-0", "agents", "a", (10, 11, 12, 20))  # a run 10-12 and a robot alone
    acl = access_control([*SUBJECTS, packed], K)
    for verb, builder, *args in PACKED_USES:
        for flow, messages in VERBS[verb]:
            assert all(allowed(acl, packed.cn, flow, m, key_of(builder, *args)) for m in messages)
    assert not allowed(acl, packed.cn, "ingress", "put", K.report_batch(10, 13))
    assert not allowed(acl, packed.cn, "ingress", "put", K.actuator(13))  # another process's robot
    for key in (K.sense_bulk(10, 13), K.sense_bulk(11, 12), K.sense_bulk(10, 20), K.sense_bulk_all):
        assert not allowed(acl, packed.cn, "ingress", "query", key)  # nor another robot's readings
    for message in ("put", "declare_queryable"):  # nor push or answer as the world would
        assert not allowed(acl, packed.cn, "ingress", message, K.sense_bulk(10, 12))
    assert allowed(acl, packed.cn, "ingress", "put", K.state(20))
    for key in (K.batch(10, 13), K.batch(11, 12), K.batch(20, 21), K.batch(0, 99)):
        assert not allowed(acl, packed.cn, "ingress", "put", key)
        assert not allowed(acl, packed.cn, "ingress", "liveliness_token", key)
    assert not allowed(acl, CN["agents"], "ingress", "put", K.batch(3, 4))  # one robot batches nothing


def test_a_packed_process_has_its_robots_own_keys_only_where_they_speak_alone():
    """A process stepping its robots as a batch (a run's packed identity) speaks for them on its batch
    keys: its robots' own state, report, alive and sense keys are granted only for a robot between the
    gaps of its ids; actuator and gone stay every robot's. The same robots run one by one (a process
    with a session per robot, an inventory's identity) keep every robot's own keys."""
    from deploy.launch.credentials import Identity as RunIdentity

    ids = (10, 11, 12, 20)  # a run 10-12 and a robot alone
    batched, each = RunIdentity("agents-0", "agents", ids, True), RunIdentity("agents-1", "agents", ids)
    for ident in (batched, each):
        acl = access_control([*SUBJECTS, ident], K)
        for verb, builder, *args in PACKED_USES:
            for flow, messages in VERBS[verb]:
                assert all(allowed(acl, ident.cn, flow, m, key_of(builder, *args)) for m in messages)
        for rid in (10, 11, 20):
            assert allowed(acl, ident.cn, "ingress", "put", K.actuator(rid))
            assert allowed(acl, ident.cn, "ingress", "liveliness_token", K.gone(rid))
        for rid, mine in ((11, ident is each), (20, True), (13, False)):
            assert allowed(acl, ident.cn, "ingress", "put", K.state(rid)) is mine
            assert allowed(acl, ident.cn, "ingress", "put", K.report(rid)) is mine
            assert allowed(acl, ident.cn, "ingress", "liveliness_token", K.alive(rid)) is mine
            assert allowed(acl, ident.cn, "ingress", "query", K.sense(rid)) is mine
            assert allowed(acl, ident.cn, "egress", "put", K.sense(rid)) is mine
    big = RunIdentity("agents-2", "agents", tuple(range(50_000)), True)
    own = [r for r in access_control([big], K)["rules"] if r["id"].startswith("agents-2-")]
    assert sum(len(r["key_exprs"]) for r in own) < 2 * 50_000 + 20  # actuator and gone per robot


def _spec_rules(
    prefix: str, role: str, robots: tuple[int, ...], own: bool, batched: bool = False
) -> list[dict[str, object]]:
    """The rules as first written, triple by triple: the specification of security._grants/_rules."""
    from collections import defaultdict

    from deploy.hosts.security import ROLE_GRANTS, _exprs

    triples = set()
    for verb, builder, whose in ROLE_GRANTS[role]:
        if (whose is not None) != own:
            continue
        exprs = _exprs(K, builder, whose, robots, batched=batched)
        for flow, messages in VERBS[verb]:
            triples |= {(flow, m, e) for m in messages for e in exprs}
    keys_of: dict[tuple[str, str], set[str]] = defaultdict(set)
    for flow, message, expr in triples:
        keys_of[(flow, message)].add(expr)
    grouped: dict[tuple[str, tuple[str, ...]], list[str]] = defaultdict(list)
    for (flow, message), exprs_of in keys_of.items():
        grouped[(flow, tuple(sorted(exprs_of)))].append(message)
    return [
        {"id": f"{prefix}-{flow}-{n}", "permission": "allow", "flows": [flow], "messages": sorted(messages),
         "key_exprs": list(sorted_exprs)}
        for n, ((flow, sorted_exprs), messages) in enumerate(sorted(grouped.items()))
    ]  # fmt: skip


def test_the_rules_are_those_of_the_triples():
    """The grants gathered by (flow, message) give the same rules, in the same order, as the set of
    triples they replaced (a packed process of 50,000 robots spent seconds on those)."""
    from deploy.hosts.security import ROLE_GRANTS, _grants, _rules

    subjects = [
        ("agents-0", "agents", (0, 1, 2, 5, 7, 8, 9, 12)),
        ("robot-17", "agents", (17,)),
        ("agents-1", "agents", tuple(range(100, 350))),
    ]
    for cn, role, robots in subjects:
        for batched in (False, True):
            got = _rules(cn, _grants(role, robots, K, own=True, batched=batched))
            assert got == _spec_rules(cn, role, robots, True, batched)
    for role in ROLE_GRANTS:
        assert _rules(role, _grants(role, (), K, own=False)) == _spec_rules(role, role, (), False)


def test_a_runs_router_config_reads_in_zenoh_as_its_json_does(tmp_path):
    """The launcher writes the router's config as one line of JSON named .yaml (credentials.ROUTER_CFG:
    Zenoh's YAML parser is the fast one): Zenoh reads it to the same config as the same text as JSON5."""
    from deploy.launch import credentials

    creds = credentials.make_credentials(tmp_path, SWARM, [("agents-0", [0, 1, 2, 5]), ("robot-9", [9])])
    creds.write_configs("tls/127.0.0.1:7447")
    path = creds.cfg(credentials.ROUTER)
    assert path.name == credentials.ROUTER_CFG
    text = path.read_text()
    assert str(zenoh.Config.from_file(str(path))) == str(zenoh.Config.from_json5(text))
    assert zenoh.Config.from_file(str(path)).get_json("access_control/default_permission") == '"deny"'
