"""Signed mode in the swept model: its envelope, how a robot alone opens and seals them, and how a
process reads a packed neighbour's signed swept batch (version 4).

The core's state is the swept message (agent/core/swept/wire.py), its next hop nil and the envelope
has no proof: no claim is screened, the claim rule is the paper model's (docs/security.md, "Limits").
The signature and the goal's tokens are checked as in the paper model (agent/signing/verifier.py,
agent/signing/batches.py).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Container
from typing import NamedTuple

from agent.core.batch_frame import BatchError
from agent.core.swept import wire as swept_wire
from agent.core.swept.batch_wire import SweptBatch, decode_swept_batch
from agent.core.swept.node import SweptMessage, SweptNode, SweptReport
from agent.core.types import SensorReading
from agent.core.wire import WireError
from agent.signing.batches import NO_SIG, BatchReader
from agent.signing.envelope import Token, encode_core, encode_envelope, known_fields, remember_core
from agent.signing.signers import Speaker
from agent.signing.verifier import Verifier


class SweptEnvelope(NamedTuple):
    """A decoded lone envelope of the swept model. msg carries the token's full seq."""

    msg: SweptMessage
    core: bytes
    sig: bytes
    token: Token | None
    vouched: bool = False  # checked by this process's StateBus (a packed neighbour's row)


def open_envelope(
    verifier: Verifier,
    payload: bytes,
    sender: int,
    near_round: int = 0,
    near_seq: int = 0,
    check_sig: bool = False,
) -> SweptEnvelope:
    """Verifier.open for the swept model: the core's state is a swept message and there is neither a
    next hop nor a proof (no claim evidence for swept claims yet)."""
    core, sig, token, proof = verifier.fields(payload)
    fields = known_fields(core)
    robot, state, next_hop, _ = fields
    if next_hop is not None or proof is not None:
        raise WireError("shape", "a swept envelope with a next hop or a proof")
    msg = swept_wire.decode(state, near_round, near_seq)
    remember_core(core, fields)
    verifier.check_sender(robot, sender)
    msg = msg._replace(seq=verifier.full_seq(msg.seq, token))
    verifier.check_sig(core, sig, sender, check_sig)
    return SweptEnvelope(msg, core, sig, token)


def open_batch(reader: BatchReader, payload: bytes, run: tuple[int, int]) -> tuple[SweptBatch, Counter[str]]:
    """BatchReader.open for a swept batch (version 4): its signature and tokens as the paper's."""
    batch = decode_swept_batch(payload, *run)
    if batch.signed is None or batch.tokens is None:
        raise BatchError("unsigned")
    sent, counts = reader.checked(run, batch.ids, batch.sent, batch.msgs.seq, batch.tokens, batch.signed)
    return batch._replace(sent=sent), counts


def lone_rows(
    reader: BatchReader, payload: bytes, run: tuple[int, int], watched: Container[int]
) -> tuple[list[tuple[int, SweptEnvelope]], Counter[str]]:
    """The rows of a signed swept batch that robots alone watch, each as a SweptEnvelope vouched for by
    the batch's signature (no claim is screened in the swept model). BatchError: refused whole."""
    batch, counts = open_batch(reader, payload, run)
    entries: list[tuple[int, SweptEnvelope]] = []
    for k, rid in enumerate(batch.ids.tolist()):
        if rid not in watched or not batch.sent[k]:
            continue
        msg = batch.msgs.message(k, batch.round)
        token = None if msg.seq <= 0 else Token(msg.seq, reader.tokens[msg.seq])
        core = encode_core(rid, swept_wire.encode(msg), None, ())
        entries.append((rid, SweptEnvelope(msg, core, NO_SIG, token, vouched=True)))
    return entries, counts


class SweptSigner(Speaker):
    """The signed state of one robot of the swept model that speaks alone: every envelope opened
    (token checked, as in the paper model), its own messages sealed with the token of their seq. No
    claim is screened: the claim rule is the paper model's (docs/security.md, "Limits")."""

    def open(self, sender: int, payload: object, near_round: int, near_seq: int) -> SweptMessage:
        """The swept message of sender's envelope; raises WireError. A SweptEnvelope object comes from
        this process's StateBus, which checked it (a packed neighbour's row)."""
        if isinstance(payload, SweptEnvelope):
            env = payload
        elif not isinstance(payload, bytes):
            raise WireError("types", "another model's row in the swept model")
        else:
            env = open_envelope(self.verifier, payload, sender, near_round, near_seq, self.verify_direct)
        if env.token is not None:
            self._learn(env.token)
        return env.msg

    def seal(self, state: bytes, msg: SweptMessage, heard: frozenset[int]) -> bytes:
        """This round's envelope: the signed core and the token of msg's seq."""
        signed, token = self._signed(state, msg.seq, None, heard)
        return encode_envelope(signed, token, None)

    def step(
        self,
        node: SweptNode,
        rnd: int,
        reading: SensorReading,
        inbox: dict[int, SweptMessage],
        heard: frozenset[int],
    ) -> tuple[SweptReport, bytes]:
        """The node's step and its envelope (no claim to check)."""
        report, msg = node.step(rnd, reading, inbox)
        return report, self.seal(swept_wire.encode(msg), msg, heard)

    @staticmethod
    def batch_rows(
        reader: BatchReader, payload: bytes, run: tuple[int, int], watched: Container[int]
    ) -> tuple[list[tuple[int, SweptEnvelope]], Counter[str]]:
        """The rows of a signed swept batch that robots alone here watch (lone_rows)."""
        return lone_rows(reader, payload, run, watched)
