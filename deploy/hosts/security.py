"""Zenoh security for a deployment: mutual-TLS config fragments, and the routers' access control.

Transport (every link is `tls/...`, both ends show a certificate of the deployment's CA):

- a router listens *and* connects (to other routers), so it sets both sides under transport/link/tls:
  root_ca_certificate, listen_private_key, listen_certificate, connect_private_key, connect_certificate,
  enable_mtls: true (ask clients for a certificate), verify_name_on_connect;
- a client sets the connect side, and enable_mtls: true as well, or it sends no certificate at all.

Access control (the same `access_control` block on every router, default deny): each certificate's
common name is a subject, and a subject may do only what its role grants (ROLE_GRANTS, a table):

- a robot's agent process may put its own state, report and actuator keys (a packed process its batch,
  report batch and warm keys), declare its own liveliness
  token, ask the world for its own sensing (one robot's, or its robots' in bulk), and read what every
  robot needs (all states, the mission, ...);
- the world serves and publishes under world/**; the monitor reads everything, asks the world anything
  (its admin operations, ground truth) and writes control/**; so does a local run's operator (inject,
  the view); nobody else may do any of these;
- routers (the links between hosts) may pass everything.

A router filters what crosses it, in both directions: "ingress" is what a client sends to the router
(put, declare_subscriber, query, ...), "egress" what the router delivers to it (the puts its subscription
matches, replies, tokens). So subscribing needs ingress declare_subscriber *and* egress put; querying
needs ingress query and egress reply; serving needs ingress declare_queryable and reply, and egress query;
watching liveliness needs ingress declare_liveliness_subscriber and egress liveliness_token. (Checked
rule by rule with zenoh 1.10.2: drop one half and the delivery stops.) A session's own puts reach its own
subscribers without crossing a router, so they are never filtered.

Rate limits (the `downsampling` block of every router, `key_rate_limits`): a router takes at most
KEY_RATE puts a second of each key an agent process puts (each robot's state and report key, each
process's batch and report batch key) from one session. A key is put once a round, and rounds take a
millisecond or more; a robot's key that floods its neighbours (its own valid state, put as fast as a
stolen key can) is cut to KEY_RATE at the router it sends to, before it costs any other process
anything (docs/security.md, "Floods"). The limit is per key, not per session: a packed process puts
many keys a round.

The rules name keys only through agent.protocol.keys.Keys, the runtime's own key builders: ROLE_GRANTS says
which builder, and for which robot ids, so the ACL cannot drift from the keys the runtime uses.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Protocol

from agent.protocol.keys import Keys, batch_runs, id_spans

# A certificate directory (deploy.hosts.certs writes it): <cn>.crt and <cn>.key per identity, and the CA's.
CA_NAME = "ca"  # files ca.crt and ca.key


def cert_path(cert_dir: Path, cn: str) -> Path:
    return Path(cert_dir) / f"{cn}.crt"


def key_path(cert_dir: Path, cn: str) -> Path:
    return Path(cert_dir) / f"{cn}.key"


def ca_path(cert_dir: Path) -> Path:
    return cert_path(cert_dir, CA_NAME)


def cert_files(cert_dir: Path, cn: str) -> tuple[str, str, str]:
    """(CA certificate, certificate, private key) of identity `cn`, as config values."""
    return str(ca_path(cert_dir)), str(cert_path(cert_dir, cn)), str(key_path(cert_dir, cn))


def client_tls(cert_dir: Path, cn: str, *, verify_names: bool = True) -> dict[str, object]:
    """The transport/link/tls table of a client that dials `tls/...` endpoints with identity `cn`."""
    ca, cert, key = cert_files(cert_dir, cn)
    tls = {
        "root_ca_certificate": ca,
        "enable_mtls": True,  # without it the client presents no certificate and mTLS routers refuse it
        "connect_certificate": cert,
        "connect_private_key": key,
        "verify_name_on_connect": verify_names,
    }
    return tls


def router_tls(cert_dir: Path, cn: str, *, verify_names: bool = True) -> dict[str, object]:
    """The transport/link/tls table of a router: it listens (server side) and links to routers (client side)."""
    ca, cert, key = cert_files(cert_dir, cn)
    tls = {
        "root_ca_certificate": ca,
        "enable_mtls": True,  # listen side: require a client certificate from the CA
        "listen_certificate": cert,
        "listen_private_key": key,
        "connect_certificate": cert,
        "connect_private_key": key,
        "verify_name_on_connect": verify_names,
    }
    return tls


# What a grant lets a subject do, as the router's (flow, messages) pairs; see the module docstring.
VERBS: dict[str, tuple[tuple[str, tuple[str, ...]], ...]] = {
    "publish": (("ingress", ("put", "delete")),),
    "subscribe": (("ingress", ("declare_subscriber",)), ("egress", ("put", "delete"))),
    "query": (("ingress", ("query",)), ("egress", ("reply",))),
    # A Zenoh 1.x client learns of the subscribers matching its puts through the declarations the router
    # forwards to it, and a publisher that knows of none drops its puts at the source. The declarations
    # carry the subscriber's own key expression (the monitor's report/* for a robot's report/17), so
    # this grant is on the whole swarm's key space: it reveals who listens, never any data.
    "learn": (("egress", ("declare_subscriber", "declare_queryable")),),
    "serve": (("ingress", ("declare_queryable", "reply")), ("egress", ("query",))),
    "token": (("ingress", ("liveliness_token",)),),
    "watch": (
        ("ingress", ("declare_liveliness_subscriber", "liveliness_query")),
        ("egress", ("liveliness_token",)),
    ),
}
ALL_MESSAGES = (
    "put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
    "liveliness_token", "declare_liveliness_subscriber", "liveliness_query",
)  # fmt: skip

OWN = "own"  # the grant names Keys.<builder>(id) for each of the subject's own robot ids
# ... for each own robot that speaks alone: all of them, but in a packed process (a subject whose
# `packed` is true: one session stepping its robots as a batch, agent/run/packed/) only the robots between
# the gaps of its ids; the others speak on its batch keys, and granting each its own keys was most
# of a packed process's rules (some 900,000 key expressions, 37 MB, at 100,000 robots in two)
ALONE = "alone"
RUNS = "runs"  # ... Keys.<builder>(lo, hi) for each run of consecutive own ids (agent/protocol/keys.py batch_runs)
SPANS = "spans"  # ... as RUNS, a robot between gaps a run of its own (agent/protocol/keys.py id_spans)

# role -> (verb, Keys builder, whose ids); None: the builder is a property, one key (expression).
ROLE_GRANTS: dict[str, tuple[tuple[str, str, str | None], ...]] = {
    "agents": (
        ("publish", "state", ALONE),
        ("publish", "report", ALONE),
        ("publish", "batch", RUNS),
        ("publish", "report_batch", RUNS),
        ("publish", "warm", RUNS),  # nobody subscribes: its puts stop at the router
        ("publish", "actuator", OWN),  # its own robots' motion only (docs/transport.md)
        ("token", "alive", ALONE),
        ("token", "gone", OWN),
        ("token", "batch", RUNS),
        ("query", "sense", ALONE),
        ("subscribe", "sense", ALONE),
        ("query", "sense_bulk", SPANS),
        ("subscribe", "sense_bulk", SPANS),
        ("query", "sense_versions", SPANS),  # the check of its readings (agent/zenoh/world_sensors.py)
        ("subscribe", "state_all", None),
        ("subscribe", "batch_all", None),
        ("query", "mission", None),
        ("subscribe", "mission", None),
        ("query", "start", None),
        ("subscribe", "start", None),
        ("subscribe", "control_all", None),
        ("watch", "alive_all", None),
        ("watch", "batch_all", None),
        ("watch", "world_alive", None),
        ("learn", "all", None),
    ),
    "world": (
        ("serve", "world_all", None),
        ("publish", "world_all", None),
        ("token", "world_alive", None),
        ("subscribe", "control_all", None),
        ("subscribe", "actuator_all", None),  # the robots' move requests, each on its own key
        ("watch", "alive_all", None),
        ("learn", "all", None),
    ),
    "monitor": (
        ("subscribe", "all", None),
        ("query", "all", None),
        ("watch", "alive_all", None),
        ("watch", "batch_all", None),  # a packed process's robots live by its batch token...
        ("watch", "gone_all", None),  # ...but those it declared gone
        ("watch", "world_alive", None),
        ("publish", "control_all", None),
        ("learn", "all", None),
    ),
}
# The operator of a local run (`swarmpath inject`, the view) watches and acts as the monitor does: it
# reads everything, asks the world's admin operations and ground truth, and controls robots.
ROLE_GRANTS["operator"] = ROLE_GRANTS["monitor"]


class Subject(Protocol):
    """What the access control needs of an identity (deploy.hosts.inventory.Identity has it)."""

    @property
    def cn(self) -> str: ...
    @property
    def role(self) -> str: ...
    @property
    def robots(self) -> tuple[int, ...]: ...


def packed(subject: Subject) -> bool:
    """Does the subject step its robots as one batch (ALONE)? An identity that does not say does not."""
    return bool(getattr(subject, "packed", False))


def _exprs(
    keys: Keys, builder: str, whose: str | None, robots: Iterable[int], *, batched: bool = False
) -> list[str]:
    build = getattr(keys, builder)
    if whose == ALONE and batched:
        return [build(lo) for lo, hi in id_spans(robots) if lo == hi]
    if whose in (OWN, ALONE):
        return [build(r) for r in robots]
    if whose == RUNS:
        return [build(lo, hi) for lo, hi in batch_runs(robots)]
    if whose == SPANS:
        return [build(lo, hi) for lo, hi in id_spans(robots)]
    return [build]


def _grants(
    role: str, robots: Iterable[int], keys: Keys, *, own: bool, batched: bool = False
) -> dict[tuple[str, str], set[str]]:
    """The key expressions a role's grants allow, by (flow, message); own=True: only the id-specific
    ones (`batched`: of a packed process, ALONE). Sets by (flow, message), not a set of triples: a
    packed process of 50,000 robots had about a million of them."""
    out: dict[tuple[str, str], set[str]] = defaultdict(set)
    robots = list(robots)
    for verb, builder, whose in ROLE_GRANTS[role]:
        if (whose is not None) != own:
            continue
        exprs = _exprs(keys, builder, whose, robots, batched=batched)
        for flow, messages in VERBS[verb]:
            for m in messages:
                out[(flow, m)].update(exprs)
    return out


def _rules(prefix: str, keys_of: dict[tuple[str, str], set[str]]) -> list[dict[str, Any]]:
    """Few rules for the grants: messages of one flow that share the same keys share a rule, the
    rules in the order of (flow, sorted keys)."""
    grouped: dict[tuple[str, frozenset[str]], list[str]] = defaultdict(list)
    for (flow, message), exprs in keys_of.items():
        if exprs:
            grouped[(flow, frozenset(exprs))].append(message)
    # each group's keys sorted once (a frozenset hashes its strings' cached hashes, a tuple of them
    # would be hashed and compared whole)
    keyed = sorted(((flow, tuple(sorted(exprs))), messages) for (flow, exprs), messages in grouped.items())
    rules = []
    for n, ((flow, sorted_exprs), messages) in enumerate(keyed):
        rules.append(
            {
                "id": f"{prefix}-{flow}-{n}",
                "permission": "allow",
                "flows": [flow],
                "messages": sorted(messages),
                "key_exprs": list(sorted_exprs),
            }
        )
    return rules


KEY_RATE = 10_000.0  # [Hz] puts of one key from one session that a router lets through


def key_rate_limits(
    groups: Iterable[Iterable[int]], keys: Keys, rate: float = KEY_RATE
) -> list[dict[str, Any]]:
    """The `downsampling` block of every router of a deployment whose agent processes host `groups`
    of robot ids: at most `rate` puts a second of each key they speak on, per sending session
    (ingress). That is a robot alone's (in its process, or between the gaps of its process's ids)
    state and report keys, and a batch's batch and report batch keys. A packed robot's own keys get no
    rule: its process speaks for it on the batch keys, and every rule costs the router on every
    message it routes (20,000 rules slowed a 10,000-robot swarm's convergence by half)."""
    exprs: set[str] = set()
    for group in groups:
        for lo, hi in id_spans(group):
            if lo == hi:
                exprs.update((keys.state(lo), keys.report(lo)))
            else:
                exprs.update((keys.batch(lo, hi), keys.report_batch(lo, hi)))
    rules = [{"key_expr": e, "freq": rate} for e in sorted(exprs)]
    return [{"id": "key-rate", "flows": ["ingress"], "messages": ["put"], "rules": rules}] if rules else []


def access_control(subjects: Iterable[Subject], keys: Keys) -> dict[str, Any]:
    """The `access_control` block for every router of a deployment (default deny) of swarm keys.swarm."""
    subjects = list(subjects)
    rules: list[dict[str, Any]] = []
    subj: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    routers = sorted(s.cn for s in subjects if s.role == "router")
    if routers:
        rules.append(
            {"id": "router-all", "permission": "allow", "flows": ["ingress", "egress"],
             "messages": list(ALL_MESSAGES), "key_exprs": ["**"]}
        )  # fmt: skip
        subj.append({"id": "routers", "cert_common_names": routers})
        policies.append({"id": "routers", "rules": ["router-all"], "subjects": ["routers"]})
    shared: dict[str, list[str]] = {}
    for role in ROLE_GRANTS:
        if any(s.role == role for s in subjects):
            role_rules = _rules(role, _grants(role, (), keys, own=False))
            rules += role_rules
            shared[role] = [r["id"] for r in role_rules]
    for s in subjects:
        if s.role == "router":
            continue
        if s.role not in ROLE_GRANTS:
            raise ValueError(f"no access rules for role {s.role!r} (of {s.cn!r})")
        own_rules = _rules(s.cn, _grants(s.role, s.robots, keys, own=True, batched=packed(s)))
        rules += own_rules
        subj.append({"id": s.cn, "cert_common_names": [s.cn]})
        policies.append(
            {"id": s.cn, "rules": shared[s.role] + [r["id"] for r in own_rules], "subjects": [s.cn]}
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subj,
        "policies": policies,
    }
