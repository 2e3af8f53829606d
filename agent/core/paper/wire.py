"""The per-round state message on the wire: msgpack, versioned, at most 24 bytes.

Layout: a 3-element msgpack array  [control, cost, theta_d]
    control  uint32: version (2 bits) | class (2) | request (1) | round mod 2**7 | seq mod 2**8 | hops (12)
    cost     float64, or nil for a robot with no route (always nil for U)
    theta_d  float64 in the sender's frame for SM, nil otherwise
Costs and orientations go as full float64: the cost is summed along the path and the rotation term
tau * theta_delta must come out exact where two robots face the same wall. The counters are short
and compared by serial-number arithmetic (RFC 1982): neighbours of an alpha-synchronizer are at most a
round apart, and sequence numbers of one swarm differ by a few; a counter 2**6 (round) or 2**7 (seq)
away is read as behind. Hops saturate at 4095; they only break cost ties.

What decode refuses besides the shape and the types: a cost that is not in [0, MAX_COST] (NaN, inf,
negative, -0.0, above agent/core/limits.py's bound) and a theta_d outside [0, pi), the range of
geometry.mod_pi. -0.0 is refused rather than read as 0: no robot sends it (costs are sums of
non-negative terms starting at the goal's 0.0), and a payload that decodes to the message of another
payload would let two different payloads stand for one message. decode_batch
(agent/core/paper/batch_wire.py) applies the same bounds to its columns.
"""

from __future__ import annotations

import math

import msgpack

from agent.core.limits import MAX_COST
from agent.core.types import SafetyClass, StateMessage
from agent.core.wire import HOPS_BITS, ROUND_BITS, SEQ_BITS, WireError

VERSION = 1
MAX_PAYLOAD = 24  # [bytes]
MAX_HOPS = (1 << HOPS_BITS) - 1
_CLASS_CODE = {SafetyClass.S: 0, SafetyClass.SM: 1, SafetyClass.U: 2}
_CODE_CLASS = {v: k for k, v in _CLASS_CODE.items()}
_SEQ_SHIFT = HOPS_BITS
_ROUND_SHIFT = _SEQ_SHIFT + SEQ_BITS
_REQUEST_SHIFT = _ROUND_SHIFT + ROUND_BITS
_CLASS_SHIFT = _REQUEST_SHIFT + 1
_VERSION_SHIFT = _CLASS_SHIFT + 2  # = 30: the control word is exactly 32 bits


_S, _SM, _U = SafetyClass.S, SafetyClass.SM, SafetyClass.U
_HEAD = VERSION << _VERSION_SHIFT
_ROUND_MASK, _SEQ_MASK = (1 << ROUND_BITS) - 1, (1 << SEQ_BITS) - 1
# One packer for every message (msgpack.packb makes a Packer per call, most of its cost). Packing plain
# ints and floats runs in C without calling back into Python, so two packs never interleave.
_pack = msgpack.Packer().pack


def encode(msg: StateMessage) -> bytes:
    rnd, cls, cost, theta, hops, seq, request = msg
    # Every robot encodes once a round. SafetyClass is an Enum, whose hash runs in Python: the class
    # code comes from identity tests rather than a dict lookup (otherwise much of this function's cost).
    code = 0 if cls is _S else 1 if cls is _SM else 2 if cls is _U else _CLASS_CODE[cls]
    control = (
        _HEAD
        | code << _CLASS_SHIFT
        | (1 << _REQUEST_SHIFT if request else 0)
        | (rnd & _ROUND_MASK) << _ROUND_SHIFT
        | (seq & _SEQ_MASK) << _SEQ_SHIFT
        | (hops if 0 <= hops <= MAX_HOPS else 0 if hops < 0 else MAX_HOPS)
    )
    out: bytes = _pack(
        [control, None if cost is None else float(cost), None if theta is None else float(theta)]
    )
    assert len(out) <= MAX_PAYLOAD
    return out


_CLASSES = (SafetyClass.S, SafetyClass.SM, SafetyClass.U, None)  # by class code; 3 is not a class
_isfinite = math.isfinite
_copysign = math.copysign
_unpackb = msgpack.unpackb
_PI = math.pi


def _bad_number(x: float, field: str) -> WireError:
    """The refusal of a float cost or theta_d out of its range, by what is wrong with it."""
    if not _isfinite(x):
        return WireError("nan", field)
    if x < 0.0 or _copysign(1.0, x) < 0.0:
        return WireError("negative_cost" if field == "cost" else "range", field)
    return WireError("range", f"{field} {x!r}")


def _parse(payload: bytes) -> tuple[int, SafetyClass, float | None, float | None]:
    """(control, class, cost, theta_d) of a valid payload; raises WireError otherwise."""
    if len(payload) > MAX_PAYLOAD:
        raise WireError("oversize", f"{len(payload)} bytes")
    try:
        fields = _unpackb(payload, raw=True, strict_map_key=True)
    except Exception as exc:  # noqa: BLE001 - msgpack raises several unrelated types for garbage
        raise WireError("undecodable", type(exc).__name__) from None
    if type(fields) is not list or len(fields) != 3:
        raise WireError("shape")
    control, cost, theta = fields
    if type(control) is not int or not 0 <= control < 1 << 32:  # type() is int also refuses bool
        raise WireError("types", "control word")
    if control >> _VERSION_SHIFT != VERSION:
        raise WireError("version", str(control >> _VERSION_SHIFT))
    cls = _CLASSES[control >> _CLASS_SHIFT & 3]
    if cls is None:
        raise WireError("types", "class")
    if cost is not None:  # each receiving process parses every payload once: no loop, no helper
        if type(cost) is not float:
            raise WireError("types", "cost")
        # one chained comparison for every cost but the goal's 0.0 (whose sign is then looked at)
        if not 0.0 < cost <= MAX_COST and (cost != 0.0 or _copysign(1.0, cost) < 0.0):
            raise _bad_number(cost, "cost")
    if theta is not None:
        if type(theta) is not float:
            raise WireError("types", "theta_d")
        if not 0.0 <= theta < _PI:
            raise _bad_number(theta, "theta_d")
    if (cls is _SM) != (theta is not None):
        raise WireError("types", "theta_d present exactly for SM")
    if cls is _U and cost is not None:
        raise WireError("types", "a U robot has no cost")
    return control, cls, cost, theta


_ROUND_MOD, _SEQ_MOD = 1 << ROUND_BITS, 1 << SEQ_BITS
_ROUND_HALF, _SEQ_HALF = _ROUND_MOD >> 1, _SEQ_MOD >> 1
_RECENT_MAX = 1 << 15
_recent: dict[bytes, StateMessage] = {}  # payload -> its last decode


def decode(payload: bytes, near_round: int = 0, near_seq: int = 0) -> StateMessage:
    """Parse and validate; raises WireError (never anything else) for a bad payload.

    near_round / near_seq are the receiver's own counters: the short wire counters are unwrapped to
    the full values nearest to them.
    """
    # Every message is decoded by each of the sender's neighbours, in a packed process a dozen of them
    # at once and at nearly the same round. A decode near other counters stands for this receiver too
    # when its unwrapped counters are within half a cycle of this receiver's (what unwrap() would give).
    if type(payload) is not bytes:
        if not isinstance(payload, (bytes, bytearray, memoryview)):
            raise WireError("types", f"payload {type(payload).__name__}")
        payload = bytes(payload)  # hashable for the caches
    msg = _recent.get(payload)
    if (
        msg is not None
        and -_ROUND_HALF <= msg.round - near_round < _ROUND_HALF
        and -_SEQ_HALF <= msg.seq - near_seq < _SEQ_HALF
    ):
        return msg
    control, cls, cost, theta = _parse(payload)
    # unwrap() written out for both counters (a receiving process meets each payload once, here);
    # tests/test_core.py checks it against unwrap()
    d_round = ((control >> _ROUND_SHIFT) - near_round) % _ROUND_MOD
    d_seq = ((control >> _SEQ_SHIFT) - near_seq) % _SEQ_MOD
    msg = StateMessage(
        near_round + (d_round - _ROUND_MOD if d_round >= _ROUND_HALF else d_round),
        cls,
        cost,
        theta,
        control & MAX_HOPS,
        near_seq + (d_seq - _SEQ_MOD if d_seq >= _SEQ_HALF else d_seq),
        bool(control >> _REQUEST_SHIFT & 1),
    )
    if len(_recent) >= _RECENT_MAX:  # older payloads are of rounds long past: start afresh
        _recent.clear()
    _recent[payload] = msg
    return msg
