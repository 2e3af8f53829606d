"""Signed routing state: keys, the roster, and the signed formats of a robot that speaks alone.

A signer is an agent process identity (`robot-<id>` for a process hosting one robot, `agents-...` for a
packed one) holding one Ed25519 key. The public roster maps each signer to its key and to the robot ids
it hosts, so every robot id has exactly one signer.

Formats (docs/protocol.md, "Signed state"):
    core      msgpack [i, state24, next_hop | nil, heard]: robot i's round, state24 its
              agent/core/wire.encode bytes, heard the sorted ids of the neighbours of its reading
    adv sig   Ed25519 by signer_of(i) over b"swarmpath/adv/1/" + swarm + b"\\0" + core
    token     [seq_full, sig]: sig by the goal's signer over
              b"swarmpath/seq/1/" + swarm + b"\\0" + msgpack [goal, seq_full]
    envelope  msgpack [b"SS", 1, core, sig, token | nil, proof | nil] on state/<i>, proof = [core_j, sig_j]
              the signed core of the next hop j that i used

In the swept model (SweptSigner) the core's state is the agent/core/swept/wire.py message, its next hop
nil and the envelope has no proof: the claim rule is not applied to swept claims yet (docs/security.md,
"Limits"); the token and the signature are as above.

Only the goal's signer can issue a sequence number, so nobody else can inflate one; every claim carries
its next hop's signed word (agent/core/paper/evidence.py says when it backs the claim).
"""

from __future__ import annotations

import json
import operator
import os
from collections import Counter
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import NamedTuple, TypeVar

import msgpack
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey
from cryptography.hazmat.primitives.serialization import (
    Encoding,
    NoEncryption,
    PrivateFormat,
    PublicFormat,
)

from agent.core.limits import MAX_ROBOTS
from agent.core.paper import wire
from agent.core.paper.evidence import PROOF_WINDOW, Advert, check_claim, refused
from agent.core.paper.node import BellmanFordNode
from agent.core.swept import wire as swept_wire
from agent.core.swept.node import SweptMessage, SweptNode, SweptReport
from agent.core.types import NodeReport, SensorReading, StateMessage
from agent.core.wire import WireError

ROSTER_VERSION = 1
ROSTER_NAME = "roster.json"
SIGN_SUFFIX = ".sign"
ENVELOPE_TAG = b"SS"
ENVELOPE_VERSION = 1
SIG_BYTES = 64
ADV_CONTEXT = b"swarmpath/adv/1/"
SEQ_CONTEXT = b"swarmpath/seq/1/"
# A robot's reading names its line-of-sight neighbours; far more than any swarm packs around one robot,
# small enough that a hostile envelope cannot make a receiver build a huge set.
MAX_HEARD = 4096
MAX_ENVELOPE = 2 * (64 + 8 * MAX_HEARD) + 256  # [bytes] two cores, two signatures, a token
_CACHE_MAX = 1 << 14  # verified tokens, verified cores: entries of rounds long past are simply dropped

_pack = msgpack.Packer().pack
S = TypeVar("S", bound="_Speaker")


# --- keys and roster ---------------------------------------------------------------------------------


def verify(pubkey: Ed25519PublicKey | bytes, sig: bytes, data: bytes) -> bool:
    """Does sig sign data under pubkey (an Ed25519 key, or its 32 raw bytes)?"""
    try:
        key = Ed25519PublicKey.from_public_bytes(pubkey) if isinstance(pubkey, bytes) else pubkey
        key.verify(sig, data)
    except (InvalidSignature, ValueError):
        return False
    return True


class SigningKey:
    """One signer's private key."""

    def __init__(self, key: Ed25519PrivateKey) -> None:
        self._key = key
        self.public = key.public_key().public_bytes(Encoding.Raw, PublicFormat.Raw)  # 32 bytes

    @classmethod
    def generate(cls) -> SigningKey:
        return cls(Ed25519PrivateKey.generate())

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> SigningKey:
        """A `<cn>.sign` file: the raw 32-byte seed as hex."""
        text = Path(path).read_text(encoding="ascii").strip()
        try:
            seed = bytes.fromhex(text)
        except ValueError:
            raise ValueError(f"{path}: not a hex seed") from None
        if len(seed) != 32:
            raise ValueError(f"{path}: a seed is 32 bytes, not {len(seed)}")
        return cls(Ed25519PrivateKey.from_private_bytes(seed))

    def seed_hex(self) -> str:
        return self._key.private_bytes(Encoding.Raw, PrivateFormat.Raw, NoEncryption()).hex()

    def sign(self, data: bytes) -> bytes:
        return self._key.sign(data)


class Roster:
    """Who signs for which robot: signer cn -> public key and hosted ids (public, roster.json)."""

    def __init__(self, swarm: str, signers: Iterable[tuple[str, bytes, Iterable[int]]]) -> None:
        self.swarm = swarm
        self.context = swarm.encode() + b"\0"  # what every signed statement of this swarm carries
        self._keys: dict[str, Ed25519PublicKey] = {}
        self._raw: dict[str, bytes] = {}
        self._ids: dict[str, tuple[int, ...]] = {}
        self._signer: dict[int, str] = {}
        for cn, key, ids in signers:
            if cn in self._keys:
                raise ValueError(f"signer {cn!r} listed twice")
            self._keys[cn] = Ed25519PublicKey.from_public_bytes(key)
            self._raw[cn] = key
            self._ids[cn] = tuple(sorted(ids))
            for i in self._ids[cn]:
                if i in self._signer:
                    raise ValueError(f"robot {i} has two signers: {self._signer[i]!r}, {cn!r}")
                self._signer[i] = cn

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Roster:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        if not isinstance(data, dict) or data.get("version") != ROSTER_VERSION:
            raise ValueError(f"{path}: not a version-{ROSTER_VERSION} roster")
        swarm = data.get("swarm")
        signers = data.get("signers")
        if not isinstance(swarm, str) or not isinstance(signers, list):
            raise ValueError(  # noqa: TRY004 - a bad file, like every other refusal here
                f"{path}: a roster needs a swarm name and a list of signers"
            )
        rows = []
        for s in signers:
            if not isinstance(s, dict):
                raise ValueError(f"{path}: bad signer entry {s!r}")  # noqa: TRY004 - as above
            cn, key, ids = s.get("cn"), s.get("key"), s.get("ids")
            if not isinstance(cn, str) or not isinstance(key, str) or len(key) != 64:
                raise ValueError(f"{path}: bad signer entry {s!r}")
            if not isinstance(ids, list) or not all(type(i) is int and 0 <= i < MAX_ROBOTS for i in ids):
                raise ValueError(f"{path}: bad ids of signer {cn!r}")
            rows.append((cn, bytes.fromhex(key), ids))
        return cls(swarm, rows)

    def to_json(self) -> str:
        signers = [{"cn": cn, "key": self._raw[cn].hex(), "ids": list(ids)} for cn, ids in self._ids.items()]
        return json.dumps({"version": ROSTER_VERSION, "swarm": self.swarm, "signers": signers}, indent=1)

    def signer_of(self, robot: int) -> str | None:
        """The cn that signs for robot, None for a robot nobody signs for (its word is refused)."""
        return self._signer.get(robot)

    def key_of(self, cn: str) -> Ed25519PublicKey:
        return self._keys[cn]

    def ids_of(self, cn: str) -> tuple[int, ...]:
        return self._ids[cn]

    @property
    def signers(self) -> tuple[str, ...]:
        return tuple(self._keys)


def write_signing_material(
    directory: str | os.PathLike[str], signers: list[tuple[str, list[int]]], swarm: str
) -> Path:
    """Fresh keys for every (cn, ids): `<cn>.sign` files (0600) and roster.json; returns the roster's path."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for cn, ids in signers:
        key = SigningKey.generate()
        path = out / f"{cn}{SIGN_SUFFIX}"
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w", encoding="ascii") as f:
            f.write(key.seed_hex() + "\n")
        os.chmod(path, 0o600)  # an existing file keeps its mode through O_CREAT
        rows.append((cn, key.public, ids))
    roster_path = out / ROSTER_NAME
    roster_path.write_text(Roster(swarm, rows).to_json() + "\n", encoding="utf-8")
    return roster_path


class Signing:
    """One agent process's signing material: the roster and its own key, checked to sign for its robots."""

    def __init__(self, roster: Roster, key: SigningKey, cn: str) -> None:
        self.roster = roster
        self.key = key
        self.cn = cn
        self._verifiers: dict[int, Verifier] = {}

    @classmethod
    def load(
        cls, roster_path: str | os.PathLike[str], key_path: str | os.PathLike[str], ids: Iterable[int]
    ) -> Signing:
        """ValueError unless the key is the roster's signer of every robot in ids."""
        roster = Roster.load(roster_path)
        key = SigningKey.load(key_path)
        cns = {roster.signer_of(i) for i in ids}
        if len(cns) != 1 or None in cns:
            raise ValueError(
                f"{roster_path}: these robots do not have exactly one signer: {sorted(map(str, cns))}"
            )
        cn = cns.pop()
        assert cn is not None
        if roster.key_of(cn).public_bytes(Encoding.Raw, PublicFormat.Raw) != key.public:
            raise ValueError(f"{key_path}: not the key of signer {cn!r} in {roster_path}")
        return cls(roster, key, cn)

    def verifier(self, goal: int) -> Verifier:
        """The process's one Verifier (and its caches) for the swarm of this goal."""
        v = self._verifiers.get(goal)
        if v is None:
            v = self._verifiers[goal] = Verifier(self.roster, goal)
        return v

    def lone(self, rid: int, goal: int, kind: type[S]) -> S:
        """The signer of robot rid alone in its process, of the kind its cost model signs with (the
        model's `lone_signer` part: LoneSigner, SweptSigner)."""
        return kind(rid, self.roster, self.key, goal, verifier=self.verifier(goal))


# --- statements --------------------------------------------------------------------------------------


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


class SweptEnvelope(NamedTuple):
    """A decoded lone envelope of the swept model. msg carries the token's full seq."""

    msg: SweptMessage
    core: bytes
    sig: bytes
    token: Token | None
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


def _pair(x: object, what: str) -> tuple[object, bytes] | None:
    if x is None:
        return None
    if type(x) is not list or len(x) != 2 or type(x[1]) is not bytes or len(x[1]) != SIG_BYTES:
        raise WireError("shape", what)
    return x[0], x[1]


_Core = tuple[int, bytes, int | None, frozenset[int]]  # robot, state24, next_hop, heard
_parsed: dict[bytes, _Core] = {}  # core -> its fields: a core arrives from its robot and again as proofs


def parse_core(
    core: bytes, near_round: int = 0, near_seq: int = 0
) -> tuple[int, bytes, int | None, frozenset[int], StateMessage]:
    """(robot, state24, next_hop, heard, message) of a core; raises WireError."""
    fields = _parsed.get(core)
    if fields is not None:
        return (*fields, wire.decode(fields[1], near_round, near_seq))
    fields = _parse_core(core)
    msg = wire.decode(fields[1], near_round, near_seq)  # a core with a bad state is not cached
    _remember(core, fields)
    return (*fields, msg)


def _remember(core: bytes, fields: _Core) -> None:
    if len(_parsed) >= _CACHE_MAX:
        _parsed.clear()
    _parsed[core] = fields


def _parse_core(core: bytes) -> _Core:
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


class _Bounded:
    """A dict that forgets everything when full (what it holds is of rounds long past by then)."""

    def __init__(self, limit: int = _CACHE_MAX) -> None:
        self.limit = limit
        self.data: dict[bytes, bytes] = {}

    def get(self, key: bytes) -> bytes | None:
        return self.data.get(key)

    def put(self, key: bytes, value: bytes) -> None:
        if len(self.data) >= self.limit:
            self.data.clear()
        self.data[key] = value

    def __len__(self) -> int:
        return len(self.data)


class Verifier:
    """One receiver's checks of signed statements, with caches so each is verified at most once.

    Verified tokens are kept by their signature (with their seq), verified cores by signature (with
    their bytes), both bounded.
    """

    def __init__(self, roster: Roster, goal: int, cache_max: int = _CACHE_MAX) -> None:
        self.roster = roster
        self.goal = goal
        self._tokens = _Bounded(cache_max)
        self._cores = _Bounded(cache_max)
        self._cache_max = cache_max
        # what a verified proof said but its round -> its newest round verified (proof_ok)
        self._values: dict[tuple[int, StateMessage, int | None, frozenset[int]], int] = {}
        self.verified = 0  # Ed25519 verifications actually run (the rest came from the caches)

    def token_ok(self, token: Token) -> bool:
        seq_b = token.seq.to_bytes(8, "little", signed=True)
        if self._tokens.get(token.sig) == seq_b:
            return True
        cn = self.roster.signer_of(self.goal)
        if cn is None or not 0 < token.seq < 1 << 62:
            return False
        self.verified += 1
        if not verify(self.roster.key_of(cn), token.sig, seq_bytes(self.roster, self.goal, token.seq)):
            return False
        self._tokens.put(token.sig, seq_b)
        return True

    def core_ok(self, signed: Proof, robot: int) -> bool:
        """Is signed.core signed by signer_of(robot)? (The caller has parsed it and knows its robot.)"""
        if self._cores.get(signed.sig) == signed.core:
            return True
        cn = self.roster.signer_of(robot)
        if cn is None:
            return False
        self.verified += 1
        if not verify(self.roster.key_of(cn), signed.sig, adv_bytes(self.roster, signed.core)):
            return False
        self.trust(signed)
        return True

    def proof_ok(self, signed: Proof, proof: Advert, claim_round: int) -> bool:
        """Is signed (parsed as proof) its robot's word, for a claim of claim_round?

        A proof that says what a verified proof of its robot said, but for the round, needs no crypto
        when that verified one is itself fresh enough for the claim: the claim rule would admit the
        claim on the verified proof, so the re-dated one gives its sender nothing more. Once the tree
        has settled, next hops repeat themselves round after round, and this spares a verification
        a round.
        """
        key = (proof.sender, proof.msg._replace(round=0), proof.next_hop, proof.heard)
        seen = self._values.get(key)
        if seen is not None and claim_round - PROOF_WINDOW <= seen <= claim_round + PROOF_WINDOW:
            return True
        if not self.core_ok(signed, proof.sender):
            return False
        if seen is None or proof.msg.round > seen:
            if len(self._values) >= self._cache_max:
                self._values.clear()
            self._values[key] = proof.msg.round
        return True

    def trust(self, signed: Proof) -> None:
        """Take signed.core as verified (a packed process's certified row, a batch already checked)."""
        self._cores.put(signed.sig, signed.core)

    def open(
        self, payload: bytes, sender: int, near_round: int = 0, near_seq: int = 0, check_sig: bool = False
    ) -> Envelope:
        """Decode robot `sender`'s envelope; raises WireError (reason "seq_token" for a missing or bad
        token) and refuses it whole if malformed, not about sender, or sender has no signer. The
        sender's own signature is checked only with check_sig (the transport vouches for state/<i>)."""
        core, sig, token, proof = self._fields(payload)
        robot, _, next_hop, heard, msg = parse_core(core, near_round, near_seq)
        self._check_sender(robot, sender)
        msg = msg._replace(seq=self._full_seq(msg.seq, token))
        self._check_sig(core, sig, sender, check_sig)
        return Envelope(Advert(sender, msg, next_hop, heard), core, sig, token, proof)

    def open_swept(
        self, payload: bytes, sender: int, near_round: int = 0, near_seq: int = 0, check_sig: bool = False
    ) -> SweptEnvelope:
        """open() for the swept model: the core's state is a swept message and there is neither a next
        hop nor a proof (no claim evidence for swept claims yet)."""
        core, sig, token, proof = self._fields(payload)
        fields = _parsed.get(core)
        if fields is None:
            fields = _parse_core(core)
        robot, state, next_hop, _ = fields
        if next_hop is not None or proof is not None:
            raise WireError("shape", "a swept envelope with a next hop or a proof")
        msg = swept_wire.decode(state, near_round, near_seq)
        _remember(core, fields)
        self._check_sender(robot, sender)
        msg = msg._replace(seq=self._full_seq(msg.seq, token))
        self._check_sig(core, sig, sender, check_sig)
        return SweptEnvelope(msg, core, sig, token)

    def _check_sender(self, robot: int, sender: int) -> None:
        if robot != sender:
            raise WireError("signer", f"core of robot {robot} on robot {sender}'s key")
        if self.roster.signer_of(sender) is None:
            raise WireError("signer", f"robot {sender} has no signer")

    def _check_sig(self, core: bytes, sig: bytes, sender: int, check_sig: bool) -> None:
        if check_sig and not self.core_ok(Proof(core, sig), sender):
            raise WireError("signature", f"robot {sender}")

    def _full_seq(self, seq: int, token: Token | None) -> int:
        """The full seq of a message whose wire seq is `seq`: its token's; 0 without one."""
        wire_seq = seq & 0xFF
        if token is None:
            if wire_seq != 0:
                raise WireError("seq_token", "no token")
            return 0
        if token.seq & 0xFF != wire_seq or not self.token_ok(token):
            raise WireError("seq_token", f"token of seq {token.seq}")
        return token.seq

    def _fields(self, payload: bytes) -> tuple[bytes, bytes, Token | None, Proof | None]:
        """(core, sig, token, proof) of an envelope; raises WireError."""
        if type(payload) is not bytes:
            raise WireError("types", f"payload {type(payload).__name__}")
        if len(payload) > MAX_ENVELOPE:
            raise WireError("oversize", f"{len(payload)} bytes")
        try:
            fields = msgpack.unpackb(payload, raw=True, strict_map_key=True, max_array_len=8)
        except Exception as exc:  # noqa: BLE001 - msgpack raises several unrelated types for garbage
            raise WireError("undecodable", type(exc).__name__) from None
        if type(fields) is not list or len(fields) != 6 or fields[0] != ENVELOPE_TAG:
            raise WireError("shape", "envelope")
        _, version, core, sig, tok, prf = fields
        if type(version) is not int or version != ENVELOPE_VERSION:
            raise WireError("version", f"envelope {version!r}")
        if type(core) is not bytes or type(sig) is not bytes or len(sig) != SIG_BYTES:
            raise WireError("types", "core or signature")
        token_pair = _pair(tok, "token")
        proof_pair = _pair(prf, "proof")
        token = None
        if token_pair is not None:
            if type(token_pair[0]) is not int:
                raise WireError("types", "token seq")
            token = Token(token_pair[0], token_pair[1])
        proof = None
        if proof_pair is not None:
            if type(proof_pair[0]) is not bytes:
                raise WireError("types", "proof core")
            proof = Proof(proof_pair[0], proof_pair[1])
        return core, sig, token, proof

    def proof_advert(self, proof: Proof, claim: Advert) -> Advert:
        """The proof's advert, its counters read near the claim's; raises WireError if malformed."""
        robot, _, next_hop, heard, msg = parse_core(proof.core, claim.msg.round, claim.msg.seq)
        return Advert(robot, msg, next_hop, heard)


# --- a robot that speaks alone ------------------------------------------------------------------------

HOLD_ROUNDS = PROOF_WINDOW + 2  # rounds of each neighbour's envelopes kept: a proof is at most this old
# The newest seqs' tokens a robot keeps to attach to its own messages: a robot that retracts goes back to
# the seq of its feasibility distance, which may be a few seqs old by then.
_TOKENS_KEPT = 32


class _Held:
    """A neighbour's envelope of one round and, once screened, the verdict on its claim."""

    __slots__ = ("env", "proof", "screened", "verdict")

    def __init__(self, env: Envelope) -> None:
        self.env = env
        self.screened = False
        self.verdict: str | None = None  # once screened: None admitted, else the reason
        self.proof: Advert | None = None  # env.proof parsed, once screened


class _Speaker:
    """What every signer of a robot alone holds: its identity, the tokens of the newest seqs it heard
    (to attach to its own messages) and the sorted ids of its reading."""

    def __init__(
        self,
        rid: int,
        roster: Roster,
        key: SigningKey,
        goal: int,
        *,
        verify_direct: bool = False,
        verifier: Verifier | None = None,
    ) -> None:
        self.id = rid
        self.roster = roster
        self.key = key
        self.goal = goal
        # shared by a process's robots and its StateBus: what one of them verified, none verifies again
        self.verifier = verifier or Verifier(roster, goal)
        self.verify_direct = verify_direct  # also verify the chosen next hop's own signature
        self.counters: Counter[str] = Counter()  # claims refused and proofs failed, by reason
        self._tokens: dict[int, Token] = {}  # seq -> token, the newest few
        self._heard_of: frozenset[int] | None = None
        self._heard: list[int] = []
        # neighbour -> round -> its envelope: the paper's claims are checked on them (LoneSigner); the
        # swept model keeps none
        self._held: dict[int, dict[int, _Held]] = {}

    def forget(self, keep: frozenset[int]) -> None:
        """Drop what neighbours no longer watched said."""
        for j in [j for j in self._held if j not in keep]:
            del self._held[j]

    def _learn(self, token: Token) -> None:
        if token.seq not in self._tokens:
            self._tokens[token.seq] = token
            if len(self._tokens) > _TOKENS_KEPT:
                del self._tokens[min(self._tokens)]

    def _signed(
        self, state: bytes, seq: int, next_hop: int | None, heard: frozenset[int]
    ) -> tuple[Proof, Token | None]:
        """This round's signed core and the token of its seq (the goal makes its own)."""
        if heard is not self._heard_of:
            self._heard_of, self._heard = heard, sorted(heard)
        signed = sign_core(self.key, self.roster, encode_core(self.id, state, next_hop, self._heard))
        token = None
        if seq > 0:
            token = self._tokens.get(seq)
            if token is None and self.id == self.goal:
                token = make_token(self.key, self.roster, self.goal, seq)
                self._learn(token)
        return signed, token


class SweptSigner(_Speaker):
    """The signed state of one robot of the swept model that speaks alone: every envelope opened
    (token checked, as in the paper model), its own messages sealed with the token of their seq. No
    claim is screened: the claim rule is the paper model's (docs/security.md, "Limits")."""

    def open(
        self, sender: int, payload: bytes | Envelope | SweptEnvelope, near_round: int, near_seq: int
    ) -> SweptMessage:
        """The swept message of sender's envelope; raises WireError. A SweptEnvelope object comes from
        this process's StateBus, which checked it (a packed neighbour's row)."""
        if isinstance(payload, SweptEnvelope):
            env = payload
        elif isinstance(payload, Envelope):
            raise WireError("types", "a paper model's row in the swept model")
        else:
            env = self.verifier.open_swept(payload, sender, near_round, near_seq, self.verify_direct)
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


class LoneSigner(_Speaker):
    """The signed state of one robot that speaks alone (agent/runtime.py Agent in signed mode).

    In: each neighbour's envelope is opened (token checked) and kept by round; at the step every inbox
    message is screened with check_claim, and the proof of the neighbour the node chose is verified
    (screen, then chosen_ok). Out: seal() signs this round's core and attaches the token of its seq and
    the proof it used.
    """

    # --- in ----------------------------------------------------------------------------------------

    def open(
        self, sender: int, payload: bytes | Envelope | SweptEnvelope, near_round: int, near_seq: int
    ) -> StateMessage:
        """The state message of sender's envelope (kept for the step); raises WireError. An Envelope
        object comes from this process's StateBus, which checked it (a packed neighbour's row)."""
        if isinstance(payload, Envelope):
            env = payload
        elif isinstance(payload, SweptEnvelope):
            raise WireError("types", "a swept model's row in the paper model")
        else:
            env = self.verifier.open(payload, sender, near_round, near_seq)
        if env.token is not None:
            self._learn(env.token)
        msg = env.advert.msg
        rounds = self._held.get(sender)
        if rounds is None:
            rounds = self._held[sender] = {}
        rounds[msg.round] = _Held(env)
        if len(rounds) > HOLD_ROUNDS:
            del rounds[min(rounds)]
        return msg

    def _entry(self, j: int, msg: StateMessage) -> _Held | None:
        rounds = self._held.get(j)
        h = None if rounds is None else rounds.get(msg.round)
        return h if h is not None and h.env.advert.msg == msg else None

    def screen(self, inbox: dict[int, StateMessage]) -> dict[int, StateMessage]:
        """The inbox with every claim check_claim refuses turned into no route (counted by reason)."""
        out = inbox
        for j, msg in inbox.items():
            if msg.cost is None:
                continue
            h = self._entry(j, msg)
            reason = "unheld" if h is None else self._verdict(h)
            if reason is not None:
                self.counters[reason] += 1
                if out is inbox:
                    out = dict(inbox)
                out[j] = refused(msg)
        return out

    def _verdict(self, h: _Held) -> str | None:
        if not h.screened:
            env = h.env
            if env.vouched:
                v = None
            else:
                try:
                    proof = None if env.proof is None else self.verifier.proof_advert(env.proof, env.advert)
                except WireError:
                    v = "proof_malformed"
                else:
                    v = check_claim(env.advert, proof, self.goal)
                    h.proof = proof
            h.verdict, h.screened = v, True
        return h.verdict

    def chosen_ok(self, next_hop: int | None, inbox: Mapping[int, StateMessage]) -> bool:
        """Is the relayed proof of the chosen next hop genuine? False: refuse that claim (counted) and
        step again without it."""
        if next_hop is None:
            return True
        h = self._entry(next_hop, inbox[next_hop])
        if h is None:  # screened out already: the node cannot have chosen it
            return True
        env = h.env
        ok = (
            env.vouched
            or next_hop == self.goal
            or (  # the goal's claim needs no relayed proof
                env.proof is not None
                and h.proof is not None
                and (
                    self._held_directly(h.proof.sender, env.proof.core)
                    or self.verifier.proof_ok(env.proof, h.proof, env.advert.msg.round)
                )
            )
        )
        if ok and self.verify_direct and not env.vouched:
            ok = self.verifier.core_ok(Proof(env.core, env.sig), next_hop)
        if not ok:
            h.verdict, h.screened = "proof_signature", True
            self.counters["proof_signature"] += 1
        return ok

    def _held_directly(self, j: int, core: bytes) -> bool:
        rounds = self._held.get(j)
        return rounds is not None and any(h.env.core == core and not h.env.vouched for h in rounds.values())

    def checked_step(
        self, node: BellmanFordNode, rnd: int, reading: SensorReading, inbox: dict[int, StateMessage]
    ) -> tuple[NodeReport, StateMessage, dict[int, StateMessage]]:
        """The node's step on the claims that check_claim admits; a chosen next hop whose proof does
        not verify is refused and the step redone from the state before it (each redo refuses one more
        neighbour, so this ends). Also the inbox it stepped on."""
        saved = node.seq, node.fd
        inbox = self.screen(inbox)
        report, msg = node.step(rnd, reading, inbox)
        while not self.chosen_ok(report.next_hop, inbox):
            assert report.next_hop is not None
            node.seq, node.fd = saved
            inbox = {**inbox, report.next_hop: refused(inbox[report.next_hop])}
            report, msg = node.step(rnd, reading, inbox)
        return report, msg, inbox

    def step(
        self,
        node: BellmanFordNode,
        rnd: int,
        reading: SensorReading,
        inbox: dict[int, StateMessage],
        heard: frozenset[int],
    ) -> tuple[NodeReport, bytes]:
        """The checked step and its envelope."""
        report, msg, inbox = self.checked_step(node, rnd, reading, inbox)
        return report, self.seal(wire.encode(msg), msg, report.next_hop, heard, inbox)

    # --- out ---------------------------------------------------------------------------------------

    def seal(
        self,
        state24: bytes,
        msg: StateMessage,
        next_hop: int | None,
        heard: frozenset[int],
        inbox: Mapping[int, StateMessage],
    ) -> bytes:
        """This round's envelope: the signed core, the token of msg's seq, the proof it used."""
        signed, token = self._signed(state24, msg.seq, next_hop, heard)
        proof = None
        if next_hop is not None and next_hop in inbox:
            h = self._entry(next_hop, inbox[next_hop])
            if h is not None:
                proof = Proof(h.env.core, h.env.sig)
        return encode_envelope(signed, token, proof)
