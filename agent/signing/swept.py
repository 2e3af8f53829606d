"""Signed mode in the swept model: its core and envelope (version 2, with claim evidence), how a robot
alone opens, screens and seals them, and how a process reads a packed neighbour's signed swept batch.

Formats (docs/protocol.md, "The signed swept state"):
    core      msgpack [i, state, nexts, heard, ranges]: state robot i's swept message
              (agent/core/swept/wire.py), nexts BINS int32 next robots (-1: none) then BINS uint8 their
              bins (255: none), little-endian; heard the sorted ids of its reading's neighbours and
              ranges its range to each [m], float32 little-endian
    envelope  msgpack [b"SS", 2, core, sig, token | nil, proofs], proofs [[core_j, sig_j], ...] the
              signed cores, as received, of the robots its bins name as next states (one each)

Signature and tokens are the paper model's (agent/signing/envelope.py). Each claimed bin is checked by
value with the swept claim rule (agent/core/swept/evidence.py) against the proof of the robot it
names; the proofs of the neighbours a robot's step chose are verified (or were taken directly from
their robots), as in the paper model. Only robots that speak alone on their own key are screened: a
packed process's rows (and its robots that speak alone between gaps of its ids) are its signer's word,
one trust unit (docs/security.md, "Swept claims").
"""

from __future__ import annotations

import itertools
import math
import struct
from collections import Counter
from collections.abc import Container, Mapping, Sequence
from typing import NamedTuple

import msgpack

from agent.core.batch_frame import BatchError
from agent.core.limits import MAX_DISTANCE
from agent.core.routes import Rule
from agent.core.swept import wire as swept_wire
from agent.core.swept.batch_wire import SweptBatch, decode_swept_batch
from agent.core.swept.evidence import Next, SweptAdvert, check_bins, screened
from agent.core.swept.node import SweptMessage, SweptNode, SweptReport
from agent.core.swept.place import BINS
from agent.core.types import CostParams, NeighborObs, SensorReading
from agent.core.wire import WireError
from agent.signing.batches import NO_SIG, BatchReader
from agent.signing.envelope import (
    CACHE_MAX,
    ENVELOPE_TAG,
    MAX_ENVELOPE,
    SIG_BYTES,
    Proof,
    Token,
    make_token,
    pair_of,
    sign_core,
)
from agent.signing.signers import HOLD_ROUNDS, Speaker
from agent.signing.verifier import Verifier

SWEPT_ENVELOPE_VERSION = 2
_NEXTS = struct.Struct(f"<{BINS}i{BINS}B")
_NO_BIN = 255
MAX_SWEPT_ENVELOPE = (BINS + 1) * (swept_wire.MAX_PAYLOAD + 64 + 12 * 4096) + MAX_ENVELOPE  # [bytes]
_pack = msgpack.Packer().pack

Core = tuple[int, bytes, tuple[Next, ...], dict[int, float]]  # robot, state, nexts, heard -> range
_parsed: dict[bytes, Core] = {}


def encode_swept_core(
    robot: int, state: bytes, nexts: Sequence[Next], neighbours: Sequence[NeighborObs]
) -> bytes:
    heard = sorted((nb.id, nb.range) for nb in neighbours)
    packed = _NEXTS.pack(
        *(-1 if n is None else n[0] for n in nexts), *(_NO_BIN if n is None else n[1] for n in nexts)
    )
    ranges = struct.pack(f"<{len(heard)}f", *(r for _, r in heard))
    out: bytes = _pack([robot, state, packed, [i for i, _ in heard], ranges])
    return out


def parse_swept_core(core: bytes) -> Core:
    """(robot, state, nexts, heard) of a swept core; raises WireError."""
    known = _parsed.get(core)
    if known is not None:
        return known
    try:
        fields = msgpack.unpackb(core, raw=True, strict_map_key=True, max_array_len=4096)
    except Exception as exc:  # noqa: BLE001 - msgpack raises several unrelated types for garbage
        raise WireError("undecodable", f"core {type(exc).__name__}") from None
    if type(fields) is not list or len(fields) != 5:
        raise WireError("shape", "swept core")
    robot, state, nexts_raw, ids, ranges_raw = fields
    if type(robot) is not int or not 0 <= robot < 1 << 32 or type(state) is not bytes:
        raise WireError("types", "core id or state")
    if type(nexts_raw) is not bytes or len(nexts_raw) != _NEXTS.size:
        raise WireError("shape", "core nexts")
    values = _NEXTS.unpack(nexts_raw)
    nexts: list[Next] = []
    for j, b in zip(values[:BINS], values[BINS:], strict=True):
        if j == -1 and b == _NO_BIN:
            nexts.append(None)
        elif 0 <= j < 1 << 31 and j != robot and b < BINS:
            nexts.append((j, b))
        else:
            raise WireError("types", "core next state")
    if type(ids) is not list or any(type(i) is not int for i in ids):
        raise WireError("types", "core heard")
    if any(not 0 <= a < b for a, b in itertools.pairwise(ids)) or (ids and ids[0] < 0):
        raise WireError("types", "core heard not ascending ids")
    if type(ranges_raw) is not bytes or len(ranges_raw) != 4 * len(ids):
        raise WireError("shape", "core ranges")
    ranges = struct.unpack(f"<{len(ids)}f", ranges_raw)
    if not all(math.isfinite(r) and 0.0 <= r <= MAX_DISTANCE for r in ranges):
        raise WireError("range", "core range")
    out: Core = (robot, state, tuple(nexts), dict(zip(ids, ranges, strict=True)))
    if len(_parsed) >= CACHE_MAX:
        _parsed.clear()
    _parsed[core] = out
    return out


def encode_swept_envelope(signed: Proof, token: Token | None, proofs: Sequence[Proof]) -> bytes:
    out: bytes = _pack(
        [
            ENVELOPE_TAG,
            SWEPT_ENVELOPE_VERSION,
            signed.core,
            signed.sig,
            None if token is None else [token.seq, token.sig],
            [[p.core, p.sig] for p in proofs],
        ]
    )
    return out


class SweptEnvelope(NamedTuple):
    """A decoded lone envelope of the swept model. msg carries the token's full seq."""

    msg: SweptMessage
    core: bytes
    sig: bytes
    token: Token | None
    nexts: tuple[Next, ...] = (None,) * BINS
    proofs: tuple[Proof, ...] = ()
    vouched: bool = False  # its signer's word (a packed row, or a packed robot speaking alone)

    def advert(self, sender: int) -> SweptAdvert:
        return SweptAdvert(sender, self.msg, self.nexts, {})


def _fields(payload: bytes) -> tuple[bytes, bytes, Token | None, tuple[Proof, ...]]:
    if type(payload) is not bytes:
        raise WireError("types", f"payload {type(payload).__name__}")
    if len(payload) > MAX_SWEPT_ENVELOPE:
        raise WireError("oversize", f"{len(payload)} bytes")
    try:
        fields = msgpack.unpackb(payload, raw=True, strict_map_key=True, max_array_len=BINS + 1)
    except Exception as exc:  # noqa: BLE001 - msgpack raises several unrelated types for garbage
        raise WireError("undecodable", type(exc).__name__) from None
    if type(fields) is not list or len(fields) != 6 or fields[0] != ENVELOPE_TAG:
        raise WireError("shape", "envelope")
    _, version, core, sig, tok, prf = fields
    if type(version) is not int or version != SWEPT_ENVELOPE_VERSION:
        raise WireError("version", f"swept envelope {version!r}")
    if type(core) is not bytes or type(sig) is not bytes or len(sig) != SIG_BYTES:
        raise WireError("types", "core or signature")
    token_pair = pair_of(tok, "token")
    token = None
    if token_pair is not None:
        if type(token_pair[0]) is not int:
            raise WireError("types", "token seq")
        token = Token(token_pair[0], token_pair[1])
    if type(prf) is not list or len(prf) > BINS:
        raise WireError("shape", "proofs")
    proofs = []
    for p in prf:
        pair = pair_of(p, "proof")
        if pair is None or type(pair[0]) is not bytes:
            raise WireError("types", "proof")
        proofs.append(Proof(pair[0], pair[1]))
    return core, sig, token, tuple(proofs)


def open_envelope(
    verifier: Verifier,
    payload: bytes,
    sender: int,
    near_round: int = 0,
    near_seq: int = 0,
    check_sig: bool = False,
) -> SweptEnvelope:
    """Verifier.open for the swept model: its core, token and proofs (not yet checked: screen)."""
    core, sig, token, proofs = _fields(payload)
    robot, state, nexts, _ = parse_swept_core(core)
    msg = swept_wire.decode(state, near_round, near_seq)
    verifier.check_sender(robot, sender)
    msg = msg._replace(seq=verifier.full_seq(msg.seq, token))
    verifier.check_sig(core, sig, sender, check_sig)
    return SweptEnvelope(msg, core, sig, token, nexts, proofs)


def proof_adverts(env: SweptEnvelope) -> dict[int, tuple[SweptAdvert, Proof]]:
    """The envelope's proofs by robot, their counters read near the claim's; raises WireError."""
    out: dict[int, tuple[SweptAdvert, Proof]] = {}
    for p in env.proofs:
        robot, state, nexts, heard = parse_swept_core(p.core)
        msg = swept_wire.decode(state, env.msg.round, env.msg.seq)
        if robot in out:
            raise WireError("shape", "two proofs of one robot")
        out[robot] = (SweptAdvert(robot, msg, nexts, heard), p)
    return out


def verdicts_of(
    env: SweptEnvelope, sender: int, goal: int, cost: CostParams, same_seq: bool
) -> tuple[tuple[str | None, ...], dict[int, tuple[SweptAdvert, Proof]]]:
    """Per bin, the claim rule's verdict on env's claims (by value), and its proofs."""
    try:
        proofs = proof_adverts(env)
    except WireError:
        return tuple(None if c is None else "proof_malformed" for c in env.msg.costs), {}
    adverts = {j: a for j, (a, _) in proofs.items()}
    return check_bins(env.advert(sender), adverts, goal, cost, same_seq), proofs


def open_batch(reader: BatchReader, payload: bytes, run: tuple[int, int]) -> tuple[SweptBatch, Counter[str]]:
    """BatchReader.open for a swept batch (version 11, full or delta): its signature and tokens as the paper's."""
    batch = decode_swept_batch(payload, *run)
    if batch.signed is None or batch.tokens is None:
        raise BatchError("unsigned")
    sent, counts = reader.checked(run, batch.ids, batch.sent, batch.msgs.seq, batch.tokens, batch.signed)
    return batch._replace(sent=sent), counts


def lone_rows(
    reader: BatchReader, payload: bytes, run: tuple[int, int], watched: Container[int]
) -> tuple[list[tuple[int, SweptEnvelope]], Counter[str]]:
    """The rows of a signed swept batch that robots alone watch, each as a SweptEnvelope vouched for by
    the batch's signature (a packed process's rows are its signer's word), with its cert as its signed
    core where the batch carries one (what a robot alone relays as the proof of its claims through
    it). BatchError: refused whole."""
    batch, counts = open_batch(reader, payload, run)
    certs: dict[int, Proof] = {}
    for core, sig in batch.certs or ():
        try:
            robot = parse_swept_core(core)[0]
        except WireError:
            continue
        certs[robot] = Proof(core, sig)
    entries: list[tuple[int, SweptEnvelope]] = []
    for k, rid in enumerate(batch.ids.tolist()):
        if rid not in watched or not batch.sent[k]:
            continue
        msg = batch.msgs.message(k, batch.round)
        token = None if msg.seq <= 0 else Token(msg.seq, reader.tokens[msg.seq])
        cert = certs.get(rid)
        if cert is None:
            cert = Proof(encode_swept_core(rid, swept_wire.encode(msg), (None,) * BINS, ()), NO_SIG)
        else:
            reader.verifier.trust(cert)  # under the batch's signature
        entries.append((rid, SweptEnvelope(msg, cert.core, cert.sig, token, vouched=True)))
    return entries, counts


class _Held:
    """A neighbour's envelope of one round and, once screened, the verdicts on its bins."""

    __slots__ = ("env", "proofs", "verdicts")

    def __init__(self, env: SweptEnvelope) -> None:
        self.env = env
        self.verdicts: tuple[str | None, ...] | None = None
        self.proofs: dict[int, tuple[SweptAdvert, Proof]] = {}


def _refused_all(msg: SweptMessage) -> SweptMessage:
    return msg._replace(costs=(None,) * BINS, hops=(0,) * BINS)


class SweptSigner(Speaker):
    """The signed state of one robot of the swept model that speaks alone.

    In: each neighbour's envelope is opened (token checked) and kept by round; at the step the bins of
    every neighbour that speaks alone on its own key are screened with the swept claim rule, and the
    proofs of the neighbours the node chose are verified (screen, then _chosen_bad). Out: seal() signs
    this round's core (its next states, its neighbours and their ranges) and attaches the token of its
    seq and the signed cores of the robots its bins name."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self._envs: dict[int, dict[int, _Held]] = {}
        self._alone: dict[int, bool] = {}

    def forget(self, keep: frozenset[int]) -> None:
        for j in [j for j in self._envs if j not in keep]:
            del self._envs[j]

    def _speaks_alone(self, j: int) -> bool:
        known = self._alone.get(j)
        if known is None:
            cn = self.roster.signer_of(j)
            known = self._alone[j] = cn is not None and list(self.roster.ids_of(cn)) == [j]
        return known

    def open(self, sender: int, payload: object, near_round: int, near_seq: int) -> SweptMessage:
        """The swept message of sender's envelope (kept for the step); raises WireError. A SweptEnvelope
        object comes from this process's StateBus, which checked it (a packed neighbour's row)."""
        if isinstance(payload, SweptEnvelope):
            env = payload
        elif not isinstance(payload, bytes):
            raise WireError("types", "another model's row in the swept model")
        else:
            env = open_envelope(self.verifier, payload, sender, near_round, near_seq, self.verify_direct)
            if not self._speaks_alone(sender):
                env = env._replace(vouched=True)
        if env.token is not None:
            self._learn(env.token)
        rounds = self._envs.setdefault(sender, {})
        rounds[env.msg.round] = _Held(env)
        if len(rounds) > HOLD_ROUNDS:
            del rounds[min(rounds)]
        return env.msg

    def _entry(self, j: int, msg: SweptMessage) -> _Held | None:
        """The held envelope msg came in (msg itself, or as screened: some bins without a route)."""
        rounds = self._envs.get(j)
        h = None if rounds is None else rounds.get(msg.round)
        if h is None or (h.env.msg != msg and h.env.msg._replace(costs=msg.costs, hops=msg.hops) != msg):
            return None
        return h

    def screen(self, node: SweptNode, inbox: dict[int, SweptMessage]) -> dict[int, SweptMessage]:
        """The inbox with every bin the claim rule refuses turned into no route (counted by reason)."""
        out = inbox
        mission = node.mission
        for j, msg in inbox.items():
            if all(c is None for c in msg.costs):
                continue
            h = self._entry(j, msg)
            if h is None:
                verdicts: tuple[str | None, ...] = tuple(None if c is None else "unheld" for c in msg.costs)
            elif h.env.vouched:
                continue
            else:
                if h.verdicts is None:
                    same_seq = node.rule is Rule.FEASIBLE
                    h.verdicts, h.proofs = verdicts_of(h.env, j, self.goal, mission.cost, same_seq)
                verdicts = h.verdicts
            if any(v is not None for v in verdicts):
                self.counters.update(v for v in verdicts if v is not None)
                if out is inbox:
                    out = dict(inbox)
                out[j] = screened(msg, verdicts)
        return out

    def _chosen_bad(self, report: SweptReport, inbox: Mapping[int, SweptMessage]) -> int | None:
        """The first neighbour the node chose whose relayed proofs do not verify (counted), if any."""
        for j in sorted({n[0] for n in report.next if n is not None}):
            h = self._entry(j, inbox[j])
            if h is None or h.env.vouched or j == self.goal:
                continue
            assert h.verdicts is not None, "screened before the step"
            claimed = zip(h.env.nexts, h.verdicts, h.env.msg.costs, strict=True)
            used = {n[0] for n, v, c in claimed if n is not None and v is None and c is not None}
            for k in sorted(used):
                advert, proof = h.proofs[k]
                if not (self._held_directly(k, proof.core) or self.verifier.core_ok(proof, advert.sender)):
                    h.verdicts = tuple(None if c is None else "proof_signature" for c in h.env.msg.costs)
                    self.counters["proof_signature"] += 1
                    return j
        return None

    def _held_directly(self, j: int, core: bytes) -> bool:
        rounds = self._envs.get(j)
        return rounds is not None and any(h.env.core == core and not h.env.vouched for h in rounds.values())

    def checked_step(
        self, node: SweptNode, rnd: int, reading: SensorReading, inbox: dict[int, SweptMessage]
    ) -> tuple[SweptReport, SweptMessage, dict[int, SweptMessage]]:
        """The node's step on the bins the claim rule admits; a chosen neighbour whose proofs do not
        verify is refused whole and the step redone from the state before it. Also the inbox used."""
        saved = node.seq, list(node.fd)
        inbox = self.screen(node, inbox)
        report, msg = node.step(rnd, reading, inbox)
        while (bad := self._chosen_bad(report, inbox)) is not None:
            node.seq, node.fd = saved[0], list(saved[1])
            inbox = {**inbox, bad: _refused_all(inbox[bad])}
            report, msg = node.step(rnd, reading, inbox)
        return report, msg, inbox

    def seal(
        self,
        msg: SweptMessage,
        nexts: Sequence[Next],
        reading: SensorReading,
        inbox: Mapping[int, SweptMessage],
    ) -> bytes:
        """This round's envelope: the signed core, the token of msg's seq, the proofs of its bins."""
        core = encode_swept_core(self.id, swept_wire.encode(msg), nexts, reading.neighbors)
        signed = sign_core(self.key, self.roster, core)
        token = None
        if msg.seq > 0:
            token = self._tokens.get(msg.seq)
            if token is None and self.id == self.goal:
                token = make_token(self.key, self.roster, self.goal, msg.seq)
                self._learn(token)
        proofs = []
        for j in sorted({n[0] for n in nexts if n is not None}):
            h = None if j not in inbox else self._entry(j, inbox[j])
            if h is not None and h.env.sig != NO_SIG:
                proofs.append(Proof(h.env.core, h.env.sig))
        return encode_swept_envelope(signed, token, proofs)

    def step(
        self,
        node: SweptNode,
        rnd: int,
        reading: SensorReading,
        inbox: dict[int, SweptMessage],
        heard: frozenset[int],
    ) -> tuple[SweptReport, bytes]:
        """The checked step and its envelope."""
        report, msg, inbox = self.checked_step(node, rnd, reading, inbox)
        return report, self.seal(msg, report.next, reading, inbox)

    @staticmethod
    def batch_rows(
        reader: BatchReader, payload: bytes, run: tuple[int, int], watched: Container[int]
    ) -> tuple[list[tuple[int, SweptEnvelope]], Counter[str]]:
        """The rows of a signed swept batch that robots alone here watch (lone_rows)."""
        return lone_rows(reader, payload, run, watched)

    def lying(self) -> SweptSigner:
        """The liar's signer in its place (agent/run/liar.py): agent/signing/liars/swept.py."""
        from agent.signing.liars.swept import SweptLiarSigner

        return SweptLiarSigner(self)
