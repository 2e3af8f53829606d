"""The signed formats of a robot that speaks alone: its core, the envelope, the goal's tokens.

Formats (docs/protocol.md, "Signed state"):
    core      msgpack [i, state24, next_hop | nil, heard]: robot i's round, state24 its
              agent/core/wire.encode bytes, heard the sorted ids of the neighbours of its reading
    adv sig   Ed25519 by signer_of(i) over b"swarmpath/adv/1/" + swarm + b"\0" + core
    token     [seq_full, sig]: sig by the goal's signer over
              b"swarmpath/seq/1/" + swarm + b"\0" + msgpack [goal, seq_full]
    envelope  msgpack [b"SS", 1, core, sig, token | nil, proof | nil] on state/<i>, proof = [core_j, sig_j]
              the signed core of the next hop j that i used

In a model without a claim rule (its own signer, beside this module) the core's state is its own
message, its next hop nil and the envelope has no proof; the token and the signature are as above.

Only the goal's signer can issue a sequence number, so nobody else can inflate one; every claim carries
its next hop's signed word (agent/core/paper/evidence.py says when it backs the claim).
"""

from __future__ import annotations

import operator
from collections.abc import Iterable
from typing import NamedTuple

import msgpack

from agent.core.limits import MAX_ROBOTS
from agent.core.paper import wire
from agent.core.paper.evidence import Advert
from agent.core.types import StateMessage
from agent.core.wire import WireError
from agent.signing.material import Roster, SigningKey

ENVELOPE_TAG = b"SS"


ENVELOPE_VERSION = 1


SIG_BYTES = 64


ADV_CONTEXT = b"swarmpath/adv/1/"


SEQ_CONTEXT = b"swarmpath/seq/1/"


# A robot's reading names its line-of-sight neighbours; far more than any swarm packs around one robot,
# small enough that a hostile envelope cannot make a receiver build a huge set.
MAX_HEARD = 4096


MAX_ENVELOPE = 2 * (64 + 8 * MAX_HEARD) + 256  # [bytes] two cores, two signatures, a token


_pack = msgpack.Packer().pack


CACHE_MAX = 1 << 14  # verified tokens, verified cores: entries of rounds long past are simply dropped
_parsed: dict[bytes, _Core] = {}  # core -> its fields: a core arrives from its robot and again as proofs


class Token(NamedTuple):
    seq: int  # the full sequence number
    sig: bytes


class Proof(NamedTuple):
    core: bytes
    sig: bytes


class Envelope(NamedTuple):
    """A decoded lone envelope. advert.msg carries the token's full seq."""

    advert: Advert
    core: bytes
    sig: bytes
    token: Token | None
    proof: Proof | None
    vouched: bool = False  # checked by this process's StateBus (a packed neighbour's row)


def encode_core(robot: int, state24: bytes, next_hop: int | None, heard: Iterable[int]) -> bytes:
    out: bytes = _pack([robot, state24, next_hop, sorted(heard)])
    return out


def adv_bytes(roster: Roster, core: bytes) -> bytes:
    return ADV_CONTEXT + roster.context + core


def seq_bytes(roster: Roster, goal: int, seq: int) -> bytes:
    return SEQ_CONTEXT + roster.context + _pack([goal, seq])


def sign_core(key: SigningKey, roster: Roster, core: bytes) -> Proof:
    return Proof(core, key.sign(adv_bytes(roster, core)))


def make_token(key: SigningKey, roster: Roster, goal: int, seq: int) -> Token:
    """The goal's signer's word that seq is a sequence number of this swarm."""
    return Token(seq, key.sign(seq_bytes(roster, goal, seq)))


def encode_envelope(signed: Proof, token: Token | None, proof: Proof | None) -> bytes:
    out: bytes = _pack(
        [
            ENVELOPE_TAG,
            ENVELOPE_VERSION,
            signed.core,
            signed.sig,
            None if token is None else [token.seq, token.sig],
            None if proof is None else [proof.core, proof.sig],
        ]
    )
    return out


def _is_id(x: object) -> bool:
    return type(x) is int and 0 <= x < MAX_ROBOTS  # type() is int also refuses bool


def pair_of(x: object, what: str) -> tuple[object, bytes] | None:
    if x is None:
        return None
    if type(x) is not list or len(x) != 2 or type(x[1]) is not bytes or len(x[1]) != SIG_BYTES:
        raise WireError("shape", what)
    return x[0], x[1]


_Core = tuple[int, bytes, int | None, frozenset[int]]  # robot, state24, next_hop, heard


def parse_core(
    core: bytes, near_round: int = 0, near_seq: int = 0
) -> tuple[int, bytes, int | None, frozenset[int], StateMessage]:
    """(robot, state24, next_hop, heard, message) of a core; raises WireError."""
    fields = _parsed.get(core)
    if fields is not None:
        return (*fields, wire.decode(fields[1], near_round, near_seq))
    fields = core_fields(core)
    msg = wire.decode(fields[1], near_round, near_seq)  # a core with a bad state is not cached
    remember_core(core, fields)
    return (*fields, msg)


def known_fields(core: bytes) -> _Core:
    """The fields of a core, parsed before or now (not remembered: remember_core once its state decodes);
    raises WireError."""
    fields = _parsed.get(core)
    return core_fields(core) if fields is None else fields


def remember_core(core: bytes, fields: _Core) -> None:
    if len(_parsed) >= CACHE_MAX:
        _parsed.clear()
    _parsed[core] = fields


def core_fields(core: bytes) -> _Core:
    try:
        fields = msgpack.unpackb(core, raw=True, strict_map_key=True, max_array_len=MAX_HEARD)
    except Exception as exc:  # noqa: BLE001 - msgpack raises several unrelated types for garbage
        raise WireError("undecodable", f"core {type(exc).__name__}") from None
    if type(fields) is not list or len(fields) != 4:
        raise WireError("shape", "core")
    robot, state24, next_hop, heard = fields
    if not _is_id(robot) or type(state24) is not bytes:
        raise WireError("types", "core id or state")
    if next_hop is not None and (not _is_id(next_hop) or next_hop == robot):
        raise WireError("types", "core next_hop")
    if type(heard) is not list or (heard and set(map(type, heard)) != {int}):
        raise WireError("types", "core heard")
    if heard and not (0 <= heard[0] and heard[-1] < MAX_ROBOTS and all(map(operator.lt, heard, heard[1:]))):
        raise WireError("types", "core heard not ascending ids")
    return robot, state24, next_hop, frozenset(heard)
