"""Verifier: a process's one checker of envelopes, tokens and relayed proofs against the roster, with
the caches that let none of them be verified twice (shared by its robots and its StateBus)."""

from __future__ import annotations

import msgpack

from agent.core.paper.evidence import PROOF_WINDOW, Advert
from agent.core.types import StateMessage
from agent.core.wire import WireError
from agent.signing.envelope import (
    CACHE_MAX,
    ENVELOPE_TAG,
    ENVELOPE_VERSION,
    MAX_ENVELOPE,
    SIG_BYTES,
    Envelope,
    Proof,
    Token,
    adv_bytes,
    pair_of,
    parse_core,
    seq_bytes,
)
from agent.signing.material import Roster, verify


class _Bounded:
    """A dict that forgets everything when full (what it holds is of rounds long past by then)."""

    def __init__(self, limit: int = CACHE_MAX) -> None:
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

    def __init__(self, roster: Roster, goal: int, cache_max: int = CACHE_MAX) -> None:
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
        core, sig, token, proof = self.fields(payload)
        robot, _, next_hop, heard, msg = parse_core(core, near_round, near_seq)
        self.check_sender(robot, sender)
        msg = msg._replace(seq=self.full_seq(msg.seq, token))
        self.check_sig(core, sig, sender, check_sig)
        return Envelope(Advert(sender, msg, next_hop, heard), core, sig, token, proof)

    def check_sender(self, robot: int, sender: int) -> None:
        if robot != sender:
            raise WireError("signer", f"core of robot {robot} on robot {sender}'s key")
        if self.roster.signer_of(sender) is None:
            raise WireError("signer", f"robot {sender} has no signer")

    def check_sig(self, core: bytes, sig: bytes, sender: int, check_sig: bool) -> None:
        if check_sig and not self.core_ok(Proof(core, sig), sender):
            raise WireError("signature", f"robot {sender}")

    def full_seq(self, seq: int, token: Token | None) -> int:
        """The full seq of a message whose wire seq is `seq`: its token's; 0 without one."""
        wire_seq = seq & 0xFF
        if token is None:
            if wire_seq != 0:
                raise WireError("seq_token", "no token")
            return 0
        if token.seq & 0xFF != wire_seq or not self.token_ok(token):
            raise WireError("seq_token", f"token of seq {token.seq}")
        return token.seq

    def fields(self, payload: bytes) -> tuple[bytes, bytes, Token | None, Proof | None]:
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
        token_pair = pair_of(tok, "token")
        proof_pair = pair_of(prf, "proof")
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
