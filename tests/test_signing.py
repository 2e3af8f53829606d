"""Signed routing state of robots alone (agent/signing/material.py): keys, roster, envelopes, and agents using them."""

from __future__ import annotations

import asyncio
import json
import os
import queue
import stat
import sys
import tempfile
import threading
from collections import Counter
from pathlib import Path

import msgpack
import pytest
import zenoh
from processes import wait_until

from agent.core.paper.evidence import Advert
from agent.core.paper.wire import encode
from agent.core.synchronizer import SyncConfig
from agent.core.types import SafetyClass, StateMessage
from agent.core.wire import WireError
from agent.protocol.keys import Keys, robot_id
from agent.protocol.reports import Report, decode_report
from agent.run.agent import AgentConfig
from agent.signing.envelope import (
    Envelope,
    Proof,
    Token,
    encode_core,
    encode_envelope,
    make_token,
    parse_core,
    sign_core,
)
from agent.signing.material import Roster, SigningKey, verify, write_signing_material
from agent.signing.signers import LoneSigner, Signing
from agent.signing.verifier import Verifier
from agent.zenoh.config import make_config
from deploy.launch.memory.asyncmem import run_async_memory
from deploy.launch.supervisor import free_port
from sim_world.generated_worlds import generated_with_path
from sim_world.reference.paper import compare, plan
from sim_world.result import build_result
from sim_world.scenario import load_scenario
from sim_world.world import World

S = SafetyClass.S
GOAL = 0


@pytest.fixture(scope="module")
def creds(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Roster, dict[int, SigningKey]]:
    d = tmp_path_factory.mktemp("creds")
    path = write_signing_material(d, [(f"robot-{i}", [i]) for i in range(4)] + [("agents-0", [10, 11])], "t")
    roster = Roster.load(path)
    keys = {i: SigningKey.load(d / f"robot-{i}.sign") for i in range(4)}
    keys[10] = SigningKey.load(d / "agents-0.sign")
    return d, roster, keys


def _envelope(roster, keys, sender=1, cost=2.5, seq=3, next_hop=0, proof=None, token=None, tok_by=GOAL):
    msg = StateMessage(10, S, cost, hops=1, seq=seq)
    core = encode_core(sender, encode(msg), next_hop, [0, 2])
    if token is None and seq > 0:
        token = make_token(keys[tok_by], roster, GOAL, seq)
    return encode_envelope(sign_core(keys[sender], roster, core), token, proof)


def test_material_files_roster_and_keys(creds):
    d, roster, keys = creds
    for f in d.glob("*.sign"):
        assert stat.S_IMODE(os.stat(f).st_mode) == 0o600
    data = json.loads((d / "roster.json").read_text())
    assert data["version"] == 1 and data["swarm"] == "t"
    assert roster.signer_of(11) == "agents-0" and roster.signer_of(2) == "robot-2"
    assert roster.signer_of(99) is None
    assert roster.ids_of("agents-0") == (10, 11)
    assert set(roster.signers) == {"robot-0", "robot-1", "robot-2", "robot-3", "agents-0"}
    sig = keys[1].sign(b"hello")
    assert verify(roster.key_of("robot-1"), sig, b"hello")
    assert verify(keys[1].public, sig, b"hello")
    assert not verify(roster.key_of("robot-2"), sig, b"hello")
    assert not verify(roster.key_of("robot-1"), sig, b"hellp")


def test_signing_loads_only_the_key_of_its_robots(creds):
    d, _, _ = creds
    assert Signing.load(d / "roster.json", d / "agents-0.sign", [10, 11]).cn == "agents-0"
    with pytest.raises(ValueError, match="not the key"):
        Signing.load(d / "roster.json", d / "robot-2.sign", [1])
    with pytest.raises(ValueError, match="exactly one signer"):
        Signing.load(d / "roster.json", d / "robot-1.sign", [1, 2])


def test_a_bad_roster_is_refused(tmp_path):
    bad = tmp_path / "r.json"
    for data in (
        {"version": 2},
        {"version": 1, "swarm": "t", "signers": [{"cn": "a", "key": "00", "ids": [1]}]},
    ):
        bad.write_text(json.dumps(data))
        with pytest.raises(ValueError):
            Roster.load(bad)
    k = SigningKey.generate().public.hex()
    two = [{"cn": "a", "key": k, "ids": [1]}, {"cn": "b", "key": k, "ids": [1]}]
    bad.write_text(json.dumps({"version": 1, "swarm": "t", "signers": two}))
    with pytest.raises(ValueError, match="two signers"):
        Roster.load(bad)


def test_an_envelope_round_trips(creds):
    _, roster, keys = creds
    proof = sign_core(keys[0], roster, encode_core(0, encode(StateMessage(9, S, 0.0, seq=3)), None, [1]))
    payload = _envelope(roster, keys, proof=proof)
    env = Verifier(roster, GOAL).open(payload, 1, 10, 0, check_sig=True)
    assert env.advert == Advert(1, StateMessage(10, S, 2.5, hops=1, seq=3), 0, frozenset({0, 2}))
    assert env.proof == proof and env.token is not None and env.token.seq == 3
    assert parse_core(proof.core, 10, 3)[4].cost == 0.0


def test_the_full_seq_comes_from_the_token(creds):
    _, roster, keys = creds
    env = Verifier(roster, GOAL).open(_envelope(roster, keys, seq=300), 1, 10, 0)
    assert env.advert.msg.seq == 300  # the wire's 8 bits say 44


def _refusal(v: Verifier, payload: bytes, sender: int = 1, check_sig: bool = True) -> str:
    with pytest.raises(WireError) as err:
        v.open(payload, sender, 10, 0, check_sig=check_sig)
    return err.value.reason


def test_every_tampered_byte_is_refused(creds):
    _, roster, keys = creds
    payload = _envelope(roster, keys)
    for k in range(len(payload)):
        bad = bytearray(payload)
        bad[k] ^= 0x01
        v = Verifier(roster, GOAL)
        with pytest.raises(WireError):
            v.open(bytes(bad), 1, 10, 0, check_sig=True)


def test_refusals_by_reason(creds):
    _, roster, keys = creds
    v = Verifier(roster, GOAL)
    assert _refusal(v, _envelope(roster, keys), sender=2) == "signer"  # robot 1's core on robot 2's key
    assert _refusal(v, _envelope(roster, keys, sender=1)[:-1]) == "undecodable"
    signed = msgpack.unpackb(_envelope(roster, keys), raw=True)
    signed[3] = keys[2].sign(b"swarmpath/adv/1/t\0" + signed[2])  # signed by the wrong signer
    assert _refusal(v, msgpack.packb(signed)) == "signature"
    # seq tokens: missing, signed by someone else than the goal, of another seq
    no_token = msgpack.unpackb(_envelope(roster, keys), raw=True)
    no_token[4] = None
    assert _refusal(v, msgpack.packb(no_token), check_sig=False) == "seq_token"
    assert _refusal(v, _envelope(roster, keys, tok_by=1), check_sig=False) == "seq_token"
    other = make_token(keys[GOAL], roster, GOAL, 4)
    assert _refusal(v, _envelope(roster, keys, token=other), check_sig=False) == "seq_token"
    same_low_bits = make_token(keys[GOAL], roster, GOAL, 3 + 256)
    assert _refusal(v, _envelope(roster, keys, token=Token(3, same_low_bits.sig))) == "seq_token"
    # an unknown robot, a bad shape, a wrong version
    assert _refusal(v, _envelope(roster, keys).replace(b"\xc4\x02SS", b"\xc4\x02SX")) == "shape"
    wrong = msgpack.unpackb(_envelope(roster, keys), raw=True)
    wrong[1] = 2
    assert _refusal(v, msgpack.packb(wrong)) == "version"


def test_a_seq_zero_needs_no_token_and_a_token_is_verified_once(creds):
    _, roster, keys = creds
    v = Verifier(roster, GOAL)
    assert v.open(_envelope(roster, keys, seq=0), 1, 10, 0).advert.msg.seq == 0
    for _ in range(5):
        v.open(_envelope(roster, keys, seq=5), 1, 10, 0)
    assert v.verified == 1  # the token once; the sender's own signature is not checked without check_sig


def test_caches_stay_bounded(creds):
    _, roster, keys = creds
    v = Verifier(roster, GOAL, cache_max=4)
    for seq in range(1, 20):
        assert v.token_ok(make_token(keys[GOAL], roster, GOAL, seq))
        assert v.core_ok(
            sign_core(keys[1], roster, encode_core(1, encode(StateMessage(seq, S, 1.0)), 0, [0])), 1
        )
    assert len(v._tokens) <= 4 and len(v._cores) <= 4


def test_a_lone_signer_screens_claims_and_checks_the_chosen_proof(creds):
    _, roster, keys = creds
    me = LoneSigner(2, roster, keys[2], GOAL)
    goal_core = encode_core(0, encode(StateMessage(9, S, 0.0, seq=3)), None, [1, 2])
    goal_signed = sign_core(keys[0], roster, goal_core)
    honest = _envelope(roster, keys, cost=2.5, proof=goal_signed)
    three = sign_core(keys[3], roster, encode_core(3, encode(StateMessage(9, S, 3.0, seq=3)), 0, [1]))
    below = _envelope(roster, keys, cost=2.5, next_hop=3, proof=three)  # cheaper than its next hop
    inbox = {1: me.open(1, honest, 10, 0)}
    assert me.screen(inbox) == inbox
    assert me.chosen_ok(1, inbox)  # the goal's core verified by its signature
    inbox = {1: me.open(1, below, 10, 0)}
    assert me.screen(inbox)[1].cost is None and me.counters["below_proof"] == 1
    # a core of the goal that the goal never signed (it hears robot 3 too), signed by robot 1 itself
    fake = encode_core(0, encode(StateMessage(9, S, 0.0, seq=3)), None, [1, 2, 3])
    forged = Proof(fake, keys[1].sign(b"swarmpath/adv/1/t\0" + fake))
    inbox = {1: me.open(1, _envelope(roster, keys, proof=forged), 10, 0)}
    assert me.screen(inbox) == inbox  # the values are fine ...
    assert not me.chosen_ok(1, inbox)  # ... the signature is not
    assert me.counters["proof_signature"] == 1


def test_a_proof_repeating_a_verified_one_but_for_its_round_needs_no_crypto(creds):
    _, roster, keys = creds
    v = Verifier(roster, GOAL)
    said = StateMessage(9, S, 4.0, hops=2, seq=3)

    def proof(rnd: int, key: SigningKey) -> tuple[Proof, Advert]:
        core = encode_core(3, encode(said._replace(round=rnd)), 0, [1, 2])
        return Proof(core, key.sign(b"swarmpath/adv/1/t\0" + core)), parse_advert(core, rnd)

    assert v.proof_ok(*proof(9, keys[3]), claim_round=10) and v.verified == 1
    assert v.proof_ok(*proof(10, keys[1]), claim_round=11)  # would pass on round 9's proof anyway
    assert v.verified == 1
    assert not v.proof_ok(*proof(30, keys[1]), claim_round=30)  # round 9 is too old for this claim
    assert not v.proof_ok(
        *proof(9, keys[1])[:1],
        parse_advert(encode_core(3, encode(said._replace(cost=3.0)), 0, [1, 2]), 9),
        claim_round=10,
    )


def parse_advert(core: bytes, rnd: int) -> Advert:
    robot, _, next_hop, heard, msg = parse_core(core, rnd, 3)
    return Advert(robot, msg, next_hop, heard)


def _signed_run(name: str, tamper=None):
    world = World(load_scenario(name))
    ids = world.robot_ids()
    d = Path(tempfile.mkdtemp())
    roster = Roster.load(write_signing_material(d, [(f"robot-{i}", [i]) for i in ids], "mem"))
    goal = world.scenario.goal
    signers = {i: LoneSigner(i, roster, SigningKey.load(d / f"robot-{i}.sign"), goal) for i in ids}
    if tamper is not None:
        tamper(signers, roster)
    cfg = AgentConfig(sync=SyncConfig(timeout=60.0))
    out = asyncio.run(run_async_memory(world, world.scenario.mission, config=cfg, signers=signers))
    scn = world.scenario
    res = build_result(
        world, out.reports, converged=out.converged, rounds=out.rounds, messages=0, bytes_sent=0,
        wall_s=out.wall_s, transport="memory",
    )  # fmt: skip
    counts: Counter[str] = Counter()
    for s in signers.values():
        counts.update(s.counters)
    return out, compare(res, plan(world, scn.obj, scn.cost, scn.goal)), counts


def test_a_signed_swarm_matches_the_reference():
    out, diffs, counts = _signed_run("fig8_doors")
    assert out.converged and diffs == [] and not counts


class _Liar(LoneSigner):
    """Advertises half its cost (keeping its honest proof): below what its next hop signed."""

    def seal(self, state24, msg, next_hop, heard, inbox):
        if msg.cost:
            msg = msg._replace(cost=msg.cost / 2)
        return super().seal(encode(msg), msg, next_hop, heard, inbox)


def test_a_claim_below_its_proof_is_refused_and_nobody_routes_through_it():
    liar = 40

    def tamper(signers, _roster):
        s = signers[liar]
        signers[liar] = _Liar(liar, s.roster, s.key, s.goal)

    out, _diffs, counts = _signed_run("fig8_doors", tamper)
    assert counts["below_proof"] > 0
    costs = {i: r.cost for i, r in out.reports.items()}
    assert all(r.next_hop != liar for r in out.reports.values())  # nobody takes the lie
    assert costs[liar] is not None


def test_an_envelope_object_from_the_bus_is_taken_as_checked(creds):
    _, roster, keys = creds
    me = LoneSigner(2, roster, keys[2], GOAL)
    msg = StateMessage(10, S, 7.0, hops=3, seq=0)
    env = Envelope(Advert(11, msg, 10, frozenset({2})), b"c", bytes(64), None, None, vouched=True)
    inbox = {11: me.open(11, env, 10, 0)}
    assert me.screen(inbox) == inbox and me.chosen_ok(11, inbox)


# --- over Zenoh: one process per robot, signed ------------------------------------------------------

N_ZENOH = 24
SWARMPATH = [sys.executable, "-m", "deploy.cli"]
PATIENT = ["--timeout", "30"]  # correctness must not depend on how busy the machine is


def _signed_agents(
    procs, scenario: Path, creds_dir: Path, conn: list[str], skip: frozenset[int] = frozenset()
):
    world = World(load_scenario(scenario))
    ids = world.robot_ids()
    roster = write_signing_material(creds_dir, [(f"robot-{i}", [i]) for i in ids], conn[-1])
    started = {}
    for i in ids:
        if i not in skip:
            key = ["--roster", str(roster), "--sign-key", str(creds_dir / f"robot-{i}.sign")]
            argv = [*SWARMPATH, "agent", "--id", str(i), *key, *PATIENT, *conn]
            started[i] = procs.start(f"agent-{i}", argv, wait_ready=False)
    for i, p in started.items():
        assert p.stdout.readline().startswith(b"ready"), f"agent {i}"
    return world, Roster.load(roster)


@pytest.fixture(scope="module")
def small_scenario(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("scn") / "small.json"
    path.write_text(json.dumps(generated_with_path(N_ZENOH, seed=3)))
    return path


@pytest.mark.slow
@pytest.mark.zenoh
def test_a_signed_swarm_over_zenoh_matches_the_reference(small_scenario, tmp_path, procs):
    ep = f"tcp/127.0.0.1:{free_port()}"
    conn = ["--connect", ep, "--swarm", "sg1"]
    procs.start("router", [*SWARMPATH, "router", "--listen", ep])
    procs.start("world", [*SWARMPATH, "world", str(small_scenario), *conn])
    _signed_agents(procs, small_scenario, tmp_path / "creds", conn)
    out = tmp_path / "out"
    mon = procs.start("monitor", [*SWARMPATH, "monitor", "--out", str(out), "--progress", "json", *conn])
    lines = mon.communicate(timeout=120)[0].decode().splitlines()
    assert mon.returncode == 0, lines[-5:]
    final = json.loads(next(line for line in lines if line.startswith("result ")).split(" ", 1)[1])
    assert final["bad"] == 0
    result = json.loads((out / "result.json").read_text())
    world = World(load_scenario(small_scenario))
    scn = world.scenario
    ref = plan(world, scn.obj, scn.cost, scn.goal)
    assert result["converged"] and compare(result, ref) == []


class _Forger:
    """Speaks for robots whose agents are not running, with their real keys, from the test process:
    `below` claims half the cost of its neighbour's genuine signed core (carried as its proof); `forged`
    carries a core of that neighbour rewritten to a quarter of its cost, signed with its own key."""

    def __init__(self, session, keys, roster, creds, goal, below, forged, nbrs) -> None:
        self.session, self.keys, self.roster, self.goal = session, keys, roster, goal
        self.below, self.forged, self.nbrs = below, forged, nbrs
        self.key = {i: SigningKey.load(creds / f"robot-{i}.sign") for i in (below, forged)}
        self.queue: queue.Queue = queue.Queue()
        self.sent = 0
        self.subs = []
        for liar in (below, forged):
            for j in nbrs[liar]:
                if j not in (below, forged):
                    cb = lambda s, j=j, liar=liar: self.queue.put((liar, j, s.payload.to_bytes()))
                    self.subs.append(session.declare_subscriber(keys.state(j), cb))

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            try:
                liar, j, payload = self.queue.get(timeout=0.1)
            except queue.Empty:
                continue
            fields = msgpack.unpackb(payload, raw=True)
            core, sig, token = fields[2], fields[3], fields[4]
            _, _, nh, heard, msg = parse_core(core)
            if msg.cost is None or msg.cost <= 0.0 or j == self.goal:
                continue
            if liar == self.below:
                cost, proof = msg.cost / 2, Proof(core, sig)
            else:
                fake = encode_core(j, encode(msg._replace(cost=msg.cost / 4)), nh, heard | {liar})
                cost, proof = (
                    msg.cost / 4,
                    Proof(fake, self.key[liar].sign(b"swarmpath/adv/1/" + self.roster.context + fake)),
                )
            claim = msg._replace(cost=cost, hops=msg.hops + 1)
            mine = encode_core(liar, encode(claim), j, self.nbrs[liar])
            tok = None if token is None else Token(token[0], token[1])
            env = encode_envelope(sign_core(self.key[liar], self.roster, mine), tok, proof)
            self.session.put(self.keys.state(liar), env)
            self.sent += 1


@pytest.mark.slow
@pytest.mark.zenoh
def test_forged_proofs_and_claims_below_their_proof_are_refused_over_zenoh(small_scenario, tmp_path, procs):
    ep = f"tcp/127.0.0.1:{free_port()}"
    swarm = "sg2"
    conn = ["--connect", ep, "--swarm", swarm]
    world = World(load_scenario(small_scenario))
    goal, nbrs = world.scenario.goal, world.neighbors()
    inner = [i for i in sorted(nbrs, key=lambda i: -len(nbrs[i])) if i not in (goal, world.scenario.start)]
    below, forged = inner[0], next(i for i in inner[1:] if i not in nbrs[inner[0]])
    procs.start("router", [*SWARMPATH, "router", "--listen", ep])
    procs.start("world", [*SWARMPATH, "world", str(small_scenario), *conn])
    creds = tmp_path / "creds"
    _, roster = _signed_agents(procs, small_scenario, creds, conn, skip=frozenset({below, forged}))
    keys = Keys(swarm)
    reports: dict[int, Report] = {}
    lock = threading.Lock()

    def on_report(sample: zenoh.Sample) -> None:
        rid = robot_id(str(sample.key_expr))
        with lock:
            rep = decode_report(sample.payload.to_bytes(), rid, reports.get(rid))
            if rep is not None:
                reports[rid] = rep

    honest = [i for i in world.robot_ids() if i not in (below, forged)]
    stop = threading.Event()
    with zenoh.open(make_config("client", connect=[ep])) as s:
        sub = s.declare_subscriber(keys.report_all, on_report)
        forger = _Forger(s, keys, roster, creds, goal, below, forged, nbrs)
        worker = threading.Thread(target=forger.run, args=(stop,), daemon=True)
        worker.start()
        try:
            replies = list(s.get(keys.admin("start"), payload=msgpack.packb({"v": 1}), timeout=10))
            assert replies and replies[0].ok is not None

            def refused() -> Counter[str]:
                c: Counter[str] = Counter()
                with lock:
                    for i in honest:
                        if i in reports and reports[i].stats.bad_reasons:
                            c.update(reports[i].stats.bad_reasons)
                return c

            def done() -> bool:
                with lock:
                    far = all(i in reports and reports[i].round >= 40 for i in honest)
                c = refused()
                return far and c["below_proof"] > 0 and c["proof_signature"] > 0

            assert wait_until(done, 90), (refused(), forger.sent)
            with lock:
                hops = {i: reports[i].node.next_hop for i in honest}
            assert not {below, forged} & set(hops.values()), hops
        finally:
            stop.set()
            worker.join(5)
            for x in [sub, *forger.subs]:
                x.undeclare()
