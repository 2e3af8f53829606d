"""The per-round state message on the wire: msgpack, versioned, at most 24 bytes.

Layout: a 5-element msgpack array
    [header, round16 << 16 | seq16, cost (float64 or nil), theta_d (float32 or nil), hops]
header = version << 5 | request << 2 | class, always a one-byte positive fixint.
Rounds and sequence numbers are 16-bit and compared by serial-number arithmetic (RFC 1982), as Babel
does with its 16-bit seqnos; they share one uint32 because two 16-bit ints would cost a byte more.
theta_d goes as float32 (~2e-7 rad) because the cost, summed along the path, needs all of float64.
"""

from __future__ import annotations

import math
import struct

import msgpack

from agent.core.types import SafetyClass, StateMessage

VERSION = 1
MAX_PAYLOAD = 24  # [bytes]
MAX_HOPS = 0xFFFF
_CLASS_CODE = {SafetyClass.S: 0, SafetyClass.SM: 1, SafetyClass.U: 2}
_CODE_CLASS = {v: k for k, v in _CLASS_CODE.items()}
_MOD = 1 << 16
_REQUEST = 1 << 2


class WireError(ValueError):
    """A neighbour's message that is not a valid state message. `reason` is a short counter name."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


def encode(msg: StateMessage) -> bytes:
    header = VERSION << 5 | (_REQUEST if msg.request else 0) | _CLASS_CODE[msg.cls]
    counters = (msg.round % _MOD) << 16 | (msg.seq % _MOD)
    # Assembled by hand because msgpack.packb cannot mix float64 and float32 in one array.
    theta = b"\xc0" if msg.theta_d is None else b"\xca" + struct.pack(">f", msg.theta_d)
    out = b"".join(
        (
            b"\x95",
            msgpack.packb(header),
            msgpack.packb(counters),
            msgpack.packb(None if msg.cost is None else float(msg.cost)),
            theta,
            msgpack.packb(min(msg.hops, MAX_HOPS)),
        )
    )
    assert len(out) <= MAX_PAYLOAD
    return out


def unwrap(value16: int, near: int) -> int:
    """The full counter congruent to value16 (mod 2**16) that is nearest to `near`."""
    diff = (value16 - near) % _MOD
    if diff >= _MOD // 2:
        diff -= _MOD
    return near + diff


def _is_int(x: object) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _finite_number(x: object) -> bool:
    return (isinstance(x, float) or _is_int(x)) and math.isfinite(x)  # type: ignore[arg-type]


def decode(payload: bytes, near_round: int = 0, near_seq: int = 0) -> StateMessage:
    """Parse and validate; raises WireError (never anything else) for a bad payload."""
    if len(payload) > MAX_PAYLOAD:
        raise WireError("oversize", f"{len(payload)} bytes")
    try:
        fields = msgpack.unpackb(payload, raw=True, strict_map_key=True)
    except Exception as exc:  # noqa: BLE001 - msgpack raises several unrelated types for garbage
        raise WireError("undecodable", type(exc).__name__) from None
    if not isinstance(fields, list) or len(fields) != 5:
        raise WireError("shape")
    header, counters, cost, theta, hops = fields
    if not _is_int(header) or not 0 <= header < 128 or header >> 5 != VERSION:
        raise WireError("version", repr(header))
    if (header & 3) not in _CODE_CLASS or header & 0b11000:
        raise WireError("types", "header")
    if not (_is_int(counters) and 0 <= counters < 1 << 32 and _is_int(hops) and 0 <= hops <= MAX_HOPS):
        raise WireError("types", "counters/hops")
    cls = _CODE_CLASS[header & 3]
    if cost is not None:
        if not _finite_number(cost):
            raise WireError("nan" if isinstance(cost, float) else "types", "cost")
        if cost < 0:
            raise WireError("negative_cost")
        cost = float(cost)
    if theta is not None and not _finite_number(theta):
        raise WireError("nan" if isinstance(theta, float) else "types", "theta_d")
    if (cls is SafetyClass.SM) != (theta is not None):
        raise WireError("types", "theta_d present exactly for SM")
    if cls is SafetyClass.U and cost is not None:
        raise WireError("types", "a U robot has no cost")
    return StateMessage(
        round=unwrap(counters >> 16, near_round),
        cls=cls,
        cost=cost,
        theta_d=None if theta is None else float(theta),
        hops=hops,
        seq=unwrap(counters & 0xFFFF, near_seq),
        request=bool(header & _REQUEST),
    )
