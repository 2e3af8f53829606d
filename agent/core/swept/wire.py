"""The swept model's per-round state message on the wire (agent/core/swept/node.py SweptMessage).

Layout: a 5-element msgpack array  [b"SW", version, control, routes, scan]
    control  uint16: request (1) | round mod 2**7 | seq mod 2**8, the counters of agent/core/paper/wire.py
    routes   bin: BINS 4-bit indices (bin 2i in the low half of byte i, bin 2i+1 in the high), each the
             bin's entry in the table that follows or 15 for a bin without a route; then the table,
             per entry a cost float64 and a hop count uint16 (saturating at 65535: they only break
             cost ties), little-endian. The entries are the distinct (cost, hops) of the routed bins,
             in the order of the first bin that has each
    scan     bin: the sender's beams in millimetres (agent/core/swept/place.py scan_steps), each the
             zigzag LEB128 varint of its difference from the beam before (the first from 0), which a
             receiver turns into obstacle points with its own reading's scan range

Costs go as full float64, like agent/core/paper/wire.py's: a cost is summed along the path, and a
rounded one would drift from the reference's sum by a rounding per hop. They take little room all
the same where a robot's bins share their cost and hops, as most robots' do (docs/performance.md,
"The swept state message"). The beams are rounded to millimetres at the source (wire_scan), so that
sender, receiver and reference plan on the same numbers; a difference below 64 mm takes one byte:
two beams that both saw nothing, and most neighbouring beams on one wall.

The decoder is strict like agent/core/paper/wire.py's, and raises its WireError: besides the shape and the
types it refuses an index past the table, a table entry no bin names or that repeats another or is
not named in order, a cost that is not in [0, MAX_COST] (NaN, inf, negative, -0.0), and a varint
that is cut short, overlong (a last byte 0 after the first) or longer than a beam needs, or a beam
outside 0..65535 millimetres: no two payloads stand for one message.
"""

from __future__ import annotations

import math
import struct
from typing import TypeVar

import msgpack
import numpy as np
import numpy.typing as npt

from agent.core.limits import MAX_BEAMS, MAX_COST
from agent.core.swept.node import SweptMessage
from agent.core.swept.place import BEAM_STEP, BINS, MAX_BEAM_STEPS, scan_steps, step_beams
from agent.core.wire import ROUND_BITS, SEQ_BITS, WireError, unwrap

TAG = b"SW"
VERSION = 2  # 1 carried every bin's cost and hops and float32 beams
MAX_HOPS = (1 << 16) - 1
NO_ROUTE = 0xF  # a bin's index without a route
_SEQ_MASK, _ROUND_MASK = (1 << SEQ_BITS) - 1, (1 << ROUND_BITS) - 1
_ROUND_SHIFT = SEQ_BITS
_REQUEST_SHIFT = SEQ_BITS + ROUND_BITS
_INDEX_BYTES = BINS // 2
_ENTRY = struct.Struct("<dH")
_VARINT_BYTES = 3  # a zigzag difference of two beams is below 2**17 < 2**21
MAX_ROUTES = _INDEX_BYTES + BINS * _ENTRY.size  # [bytes]
MAX_PAYLOAD = 16 + (3 + MAX_ROUTES) + (5 + _VARINT_BYTES * MAX_BEAMS)  # [bytes]
_pack = msgpack.Packer().pack
_METRES = step_beams(np.arange(MAX_BEAM_STEPS + 1, dtype=np.uint16))  # [m] a beam of k mm, as wire_scan's
# A robot's beams change with its reading only, its neighbours' too: their varints are kept, both ways.
_CACHE_MAX = 256  # a robot alone hears a dozen neighbours; bounded, for a robot process's memory
_encoded: dict[tuple[float, ...], bytes] = {}
_decoded: dict[bytes, tuple[float, ...]] = {}


K = TypeVar("K")
V = TypeVar("V")


def _kept(cache: dict[K, V], key: K, value: V) -> V:
    if len(cache) >= _CACHE_MAX:
        cache.clear()
    cache[key] = value
    return value


def _control(round_no: int, seq: int, request: bool) -> int:
    return (
        (1 << _REQUEST_SHIFT if request else 0) | (round_no & _ROUND_MASK) << _ROUND_SHIFT | seq & _SEQ_MASK
    )


def _routes(costs: tuple[float | None, ...], hops: tuple[int, ...]) -> bytes:
    table: dict[tuple[float, int], int] = {}
    index = [
        NO_ROUTE if c is None else table.setdefault((c, min(max(h, 0), MAX_HOPS)), len(table))
        for c, h in zip(costs, hops, strict=True)
    ]
    halves = bytes(lo | hi << 4 for lo, hi in zip(index[0::2], index[1::2], strict=True))
    return halves + b"".join(_ENTRY.pack(c, h) for c, h in table)


def _zigzag(scans: npt.NDArray[np.uint16]) -> npt.NDArray[np.int64]:
    """Per beam (rows of scans): its difference from the beam before, zigzagged (0, -1, 1, ... ->
    0, 1, 2, ...)."""
    wide = scans.astype(np.int64)
    d = wide - np.concatenate([np.zeros_like(wide[..., :1]), wide[..., :-1]], axis=-1)
    out: npt.NDArray[np.int64] = (d << 1) ^ (d >> 63)
    return out


def _varint_sizes(z: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    out: npt.NDArray[np.int64] = 1 + (z >= 1 << 7).astype(np.int64) + (z >= 1 << 14)
    return out


def _beams(scan: tuple[float, ...]) -> bytes:
    known = _encoded.get(scan)
    if known is not None:
        return known
    out = bytearray()
    prev = 0
    for b in scan:
        k = round(b / BEAM_STEP) if math.isfinite(b) else -1
        if not 0 <= k <= MAX_BEAM_STEPS or _METRES[k] != b:
            raise ValueError("a swept message's beams are wire_scan's (agent/core/swept/place.py)")
        d, prev = k - prev, k
        z = d << 1 if d >= 0 else ~d << 1 | 1  # zigzag
        while z >= 0x80:
            out.append(z & 0x7F | 0x80)
            z >>= 7
        out.append(z)
    return _kept(_encoded, scan, bytes(out))


def encode(msg: SweptMessage) -> bytes:
    """The message's payload; ValueError if its beams are not as wire_scan rounds them."""
    routes = _routes(msg.costs, msg.hops)
    out: bytes = _pack([TAG, VERSION, _control(msg.round, msg.seq, msg.request), routes, _beams(msg.scan)])
    return out


def scan_sizes(scan: npt.NDArray[np.float32]) -> npt.NDArray[np.int64]:
    """[bytes] each row's scan field in encode (rows of scan (n, beams) as wire_scan gives them): its
    bin header (2 bytes up to 255 bytes long, 3 up to 65535, 5 beyond) and its varints. A row's
    beams change with its reading only, so a caller may keep these across rounds."""
    beams = _varint_sizes(_zigzag(scan_steps(scan))).sum(axis=1)
    out: npt.NDArray[np.int64] = beams + np.where(beams < 256, 2, np.where(beams < 65536, 3, 5))
    return out


def encoded_sizes(
    costs: npt.NDArray[np.float64],
    hops: npt.NDArray[np.int64],
    seq: npt.NDArray[np.int64],
    request: npt.NDArray[np.bool_],
    scan_bytes: npt.NDArray[np.int64],
    round_no: int,
) -> npt.NDArray[np.int64]:
    """len(encode(m)) [bytes] of each row's message of one round (rows of costs and hops (n, BINS),
    NaN for no route; seq and request (n,); scan_bytes (n,) its beams' scan_sizes), without encoding
    it: msgpack's array header, tag, version, the control's int, the routes' header (2 bytes) and
    bytes, and the scan's."""
    control = (
        np.where(request, 1 << _REQUEST_SHIFT, 0)
        | (round_no & _ROUND_MASK) << _ROUND_SHIFT
        | (seq & _SEQ_MASK)
    )
    int_size = np.where(control < 128, 1, np.where(control < 256, 2, 3))
    routed = ~np.isnan(costs)
    wired = np.clip(hops, 0, MAX_HOPS)
    same = (costs[:, :, None] == costs[:, None, :]) & (wired[:, :, None] == wired[:, None, :])
    repeats = np.any(same & np.tri(BINS, k=-1, dtype=bool).T, axis=1)  # [r, k]: an earlier bin has it
    entries = np.count_nonzero(routed & ~repeats, axis=1)
    fixed = 1 + (2 + len(TAG)) + 1 + 2 + _INDEX_BYTES
    out: npt.NDArray[np.int64] = fixed + int_size + _ENTRY.size * entries + scan_bytes
    return out


def _costs_hops(raw: bytes) -> tuple[tuple[float | None, ...], tuple[int, ...]]:
    if not _INDEX_BYTES <= len(raw) <= MAX_ROUTES or (len(raw) - _INDEX_BYTES) % _ENTRY.size:
        raise WireError("shape", f"routes of {len(raw)} bytes")
    table = list(_ENTRY.iter_unpack(raw[_INDEX_BYTES:]))
    index = [half for b in raw[:_INDEX_BYTES] for half in (b & 0xF, b >> 4)]
    named = 0
    for i in index:
        if i == named:
            named += 1
        elif i > named and i != NO_ROUTE:
            raise WireError("types", f"route index {i} past the table or out of order")
    if named != len(table):
        raise WireError("types", "a route entry no bin names")
    for c, _ in table:
        if not math.isfinite(c):
            raise WireError("nan", "cost")
        if c < 0.0 or math.copysign(1.0, c) < 0.0:
            raise WireError("negative_cost", "cost")
        if c > MAX_COST:
            raise WireError("range", f"cost {c!r}")
    if len(set(table)) != len(table):
        raise WireError("types", "a route entry twice")
    costs = tuple(None if i == NO_ROUTE else table[i][0] for i in index)
    hops = tuple(0 if i == NO_ROUTE else table[i][1] for i in index)
    return costs, hops


def _scan(raw: bytes) -> tuple[float, ...]:
    known = _decoded.get(raw)
    if known is not None:
        return known
    out: list[float] = []
    prev = z = shift = 0
    for byte in raw:
        z |= (byte & 0x7F) << shift
        if byte & 0x80:
            shift += 7
            if shift >= 7 * _VARINT_BYTES:
                raise WireError("range", "scan: a varint longer than a beam's")
            continue
        if shift and not byte:
            raise WireError("types", "scan: an overlong varint")
        prev += (z >> 1) ^ -(z & 1)
        if not 0 <= prev <= MAX_BEAM_STEPS:
            raise WireError("range", "scan beam past 0..65535 mm")
        out.append(_METRES[prev])
        z = shift = 0
    if shift or not out:
        raise WireError("shape", "scan: no beams, or a varint cut short")
    if len(out) > MAX_BEAMS:
        raise WireError("shape", f"scan of {len(out)} beams, not 1..{MAX_BEAMS}")
    return _kept(_decoded, raw, tuple(out))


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
    if type(fields) is not list or len(fields) != 5 or fields[0] != TAG:
        raise WireError("shape")
    _, version, control, routes_raw, scan_raw = fields
    if type(version) is not int or version != VERSION:
        raise WireError("version", repr(version))
    if type(control) is not int or not 0 <= control < 1 << (_REQUEST_SHIFT + 1):
        raise WireError("types", "control word")
    if type(routes_raw) is not bytes or type(scan_raw) is not bytes:
        raise WireError("types", "routes or scan")
    costs, hops = _costs_hops(routes_raw)
    return SweptMessage(
        round=unwrap(control >> _ROUND_SHIFT & _ROUND_MASK, near_round, ROUND_BITS),
        costs=costs,
        hops=hops,
        seq=unwrap(control & _SEQ_MASK, near_seq, SEQ_BITS),
        request=bool(control >> _REQUEST_SHIFT),
        scan=_scan(scan_raw),
    )
