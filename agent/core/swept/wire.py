"""The swept model's per-round state message on the wire (agent/core/swept/node.py SweptMessage).

Layout: a 6-element msgpack array  [b"SW", version, control, costs, hops, scan]
    control  uint16: request (1) | round mod 2**7 | seq mod 2**8, the counters of agent/core/paper/wire.py
    costs    bin: BINS float64 little-endian, one per heading bin of the sender; NaN: no route there
    hops     bin: BINS uint8, or BINS uint16 little-endian when a count passes 255 (they saturate at
             65535; they only break cost ties); 0 for a bin without a route
    scan     bin: the sender's beams as float32 little-endian (agent/core/swept/moves.py wire_scan), which a
             receiver turns into obstacle points with its own reading's scan range

Costs go as full float64, like agent/core/paper/wire.py's: a cost is summed along the path, and a rounded one
would drift from the reference's sum by a rounding per hop, and from what the in-memory runner plans.
The 48 bytes that float32 would save are a tenth of a message whose beams take 360. The beams are
rounded to float32 at the source (wire_scan), so sender, receiver and reference plan on the same numbers.

The decoder is strict like agent/core/paper/wire.py's, and raises its WireError: besides the shape and the
types it refuses a cost that is not in [0, MAX_COST] (inf, negative, -0.0, a NaN other than the one the
encoder writes), a hop count on a bin without a route, hops as uint16 when every count fits uint8, and
a beam that is not a distance in [0, MAX_DISTANCE] (-0.0, NaN, inf): no two payloads stand for one
message.
"""

from __future__ import annotations

import math
import struct

import msgpack
import numpy as np
import numpy.typing as npt

from agent.core.limits import MAX_BEAMS, MAX_COST, MAX_DISTANCE
from agent.core.swept.node import SweptMessage
from agent.core.swept.place import BINS
from agent.core.wire import ROUND_BITS, SEQ_BITS, WireError, unwrap

TAG = b"SW"
VERSION = 1
MAX_HOPS8, MAX_HOPS = (1 << 8) - 1, (1 << 16) - 1
_SEQ_MASK, _ROUND_MASK = (1 << SEQ_BITS) - 1, (1 << ROUND_BITS) - 1
_ROUND_SHIFT = SEQ_BITS
_REQUEST_SHIFT = SEQ_BITS + ROUND_BITS
_NAN_BITS = 0x7FF8000000000000
_NAN = struct.unpack("<d", _NAN_BITS.to_bytes(8, "little"))[0]  # the one NaN the encoder writes
_COSTS = struct.Struct(f"<{BINS}d")
_COST_BITS = struct.Struct(f"<{BINS}Q")
_HOPS8, _HOPS16 = struct.Struct(f"<{BINS}B"), struct.Struct(f"<{BINS}H")
MAX_PAYLOAD = 16 + 2 * 3 + _COSTS.size + _HOPS16.size + 4 * MAX_BEAMS  # [bytes]
_pack = msgpack.Packer().pack


def encode(msg: SweptMessage) -> bytes:
    control = (
        (1 << _REQUEST_SHIFT if msg.request else 0)
        | (msg.round & _ROUND_MASK) << _ROUND_SHIFT
        | msg.seq & _SEQ_MASK
    )
    costs = _COSTS.pack(*(_NAN if c is None else c for c in msg.costs))
    hops = [min(max(h, 0), MAX_HOPS) for h in msg.hops]
    packed_hops = (_HOPS8 if max(hops) <= MAX_HOPS8 else _HOPS16).pack(*hops)
    scan = struct.pack(f"<{len(msg.scan)}f", *msg.scan)
    out: bytes = _pack([TAG, VERSION, control, costs, packed_hops, scan])
    return out


def encoded_sizes(
    hops: npt.NDArray[np.int64],
    seq: npt.NDArray[np.int64],
    request: npt.NDArray[np.bool_],
    beams: int,
    round_no: int,
) -> npt.NDArray[np.int64]:
    """len(encode(m)) [bytes] of each row's message of one round (rows of hops (n, BINS), seq and
    request (n,); beams per scan), without encoding it: msgpack's array header, tag, version, the
    control's int, then each bin's header (2 bytes up to 255 bytes long, 3 up to 65535) and bytes."""
    control = (
        np.where(request, 1 << _REQUEST_SHIFT, 0)
        | (round_no & _ROUND_MASK) << _ROUND_SHIFT
        | (seq & _SEQ_MASK)
    )
    int_size = np.where(control < 128, 1, np.where(control < 256, 2, 3))
    wide = np.clip(hops, 0, MAX_HOPS).max(axis=1, initial=0) > MAX_HOPS8
    scan = 4 * beams
    scan_size = scan + (2 if scan < 256 else 3 if scan < 65536 else 5)
    fixed = 1 + (2 + len(TAG)) + 1 + (2 + _COSTS.size) + 2 + scan_size
    out: npt.NDArray[np.int64] = fixed + int_size + np.where(wide, _HOPS16.size, _HOPS8.size)
    return out


def _costs(raw: bytes) -> tuple[float | None, ...]:
    values = _COSTS.unpack(raw)
    if all(0.0 < c <= MAX_COST for c in values):  # the usual case: every bin routed, none the goal's
        return values
    out: list[float | None] = []
    for c, bits in zip(values, _COST_BITS.unpack(raw), strict=True):
        if math.isnan(c):  # no route
            if bits != _NAN_BITS:
                raise WireError("nan", "cost: a NaN other than the quiet one")
            out.append(None)
        elif not math.isfinite(c):
            raise WireError("nan", "cost")
        elif c < 0.0 or bits == 1 << 63:
            raise WireError("negative_cost", "cost")
        elif c > MAX_COST:
            raise WireError("range", f"cost {c!r}")
        else:
            out.append(c)
    return tuple(out)


def _hops(raw: bytes, costs: tuple[float | None, ...]) -> tuple[int, ...]:
    if len(raw) == _HOPS8.size:
        hops: tuple[int, ...] = _HOPS8.unpack(raw)
    elif len(raw) == _HOPS16.size:
        hops = _HOPS16.unpack(raw)
        if max(hops) <= MAX_HOPS8:
            raise WireError("types", "hops as uint16 that fit uint8")
    else:
        raise WireError("shape", f"hops of {len(raw)} bytes")
    for h, c in zip(hops, costs, strict=True):
        if h and c is None:
            raise WireError("types", "hops on a bin without a route")
    return hops


def _scan(raw: bytes) -> tuple[float, ...]:
    if not 0 < len(raw) <= 4 * MAX_BEAMS or len(raw) % 4:
        raise WireError("shape", f"scan of {len(raw)} bytes, not 1..{MAX_BEAMS} float32 beams")
    beams: tuple[float, ...] = struct.unpack(f"<{len(raw) // 4}f", raw)
    if not all(0.0 < d <= MAX_DISTANCE for d in beams):  # NaN fails too; a 0.0 is looked at below
        for d in beams:
            if not math.isfinite(d):
                raise WireError("nan", "scan beam")
            if not 0.0 <= d <= MAX_DISTANCE or math.copysign(1.0, d) < 0.0:
                raise WireError("range", f"scan beam {d!r}")
    return beams


def decode(payload: bytes, near_round: int = 0, near_seq: int = 0) -> SweptMessage:
    """Parse and validate; raises WireError (never anything else) for a bad payload. near_round and
    near_seq are the receiver's own counters, which the short wire counters are unwrapped near."""
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise WireError("types", f"payload {type(payload).__name__}")
    if len(payload) > MAX_PAYLOAD:
        raise WireError("oversize", f"{len(payload)} bytes")
    try:
        fields = msgpack.unpackb(payload, raw=True, strict_map_key=True, max_array_len=8)
    except Exception as exc:  # noqa: BLE001 - msgpack raises several unrelated types for garbage
        raise WireError("undecodable", type(exc).__name__) from None
    if type(fields) is not list or len(fields) != 6 or fields[0] != TAG:
        raise WireError("shape")
    _, version, control, costs_raw, hops_raw, scan_raw = fields
    if type(version) is not int or version != VERSION:
        raise WireError("version", repr(version))
    if type(control) is not int or not 0 <= control < 1 << (_REQUEST_SHIFT + 1):
        raise WireError("types", "control word")
    if type(costs_raw) is not bytes or len(costs_raw) != _COSTS.size:
        raise WireError("shape", f"costs are not {BINS} float64")
    if type(hops_raw) is not bytes or type(scan_raw) is not bytes:
        raise WireError("types", "hops or scan")
    costs = _costs(costs_raw)
    return SweptMessage(
        round=unwrap(control >> _ROUND_SHIFT & _ROUND_MASK, near_round, ROUND_BITS),
        costs=costs,
        hops=_hops(hops_raw, costs),
        seq=unwrap(control & _SEQ_MASK, near_seq, SEQ_BITS),
        request=bool(control >> _REQUEST_SHIFT),
        scan=_scan(scan_raw),
    )
