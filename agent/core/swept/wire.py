"""The swept model's per-round state message on the wire (agent/core/swept/node.py SweptMessage).

Layout: a 5-element msgpack array  [b"SW", version, control, routes, scan]
    control  uint16: request (1) | round mod 2**7 | seq mod 2**8, the counters of agent/core/paper/wire.py
    routes   bin: BINS 4-bit indices (bin 2i in the low half of byte i, bin 2i+1 in the high), each the
             bin's entry in the table that follows or 15 for a bin without a route; then the table,
             per entry a cost float64 little-endian and a hop count as an LEB128 varint (saturating at
             65535: they only break cost ties). The entries are the distinct (cost, hops) of the
             routed bins, in the order of the first bin that has each
    scan     bin: the sender's beams in millimetres (agent/core/swept/place.py scan_steps) as 4-bit
             symbols (the low half of a byte first), each a varint of 3 bits a half (the lowest first,
             the top bit set where another half follows). A beam is told by its difference from a
             prediction, the beam before extended along the line of the two before (as along a
             wall) unless those differ by PREDICT_MM or more (then the beam before; the first's is
             0, the second's the first): a difference other than 0 is its zigzag varint, and a run
             of differences 0 (as along a wall, or beams that saw nothing) the symbol 0 and then the
             run's length less one. A last half that no symbol needs is 0xF. A receiver turns the
             beams into obstacle points with its own reading's scan range

Costs go as full float64, like agent/core/paper/wire.py's: a cost is summed along the path, and a
rounded one would drift from the reference's sum by a rounding per hop. They take little room all
the same where a robot's bins share their cost and hops, as most robots' do (docs/performance.md,
"The swept state message"). The beams are rounded to millimetres at the source (wire_scan), so that
sender, receiver and reference plan on the same numbers; a beam off its prediction by 1-3 mm takes
half a byte, as most on a wall do, and a run of beams that saw nothing one or two bytes.

The decoder is strict like agent/core/paper/wire.py's, and raises its WireError: besides the shape and the
types it refuses an index past the table, a table entry no bin names or that repeats another or is
not named in order, a cost that is not in [0, MAX_COST] (NaN, inf, negative, -0.0), a hop count
past 65535, and a varint that is cut short, overlong (a last byte or half 0 after the first) or
longer than its value needs, a run that follows a run, a last half 0xF that is not the padding, or
a beam outside 0..65535 millimetres: no two payloads stand for one message.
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
VERSION = 3  # 1 carried every bin's cost and hops and float32 beams; 2 uint16 hops, a varint a beam
MAX_HOPS = (1 << 16) - 1
NO_ROUTE = 0xF  # a bin's index without a route
PREDICT_MM = 200  # [mm] two beams that differ by less lie on one wall, as far as the prediction goes
_SEQ_MASK, _ROUND_MASK = (1 << SEQ_BITS) - 1, (1 << ROUND_BITS) - 1
_ROUND_SHIFT = SEQ_BITS
_REQUEST_SHIFT = SEQ_BITS + ROUND_BITS
_INDEX_BYTES = BINS // 2
_COST = struct.Struct("<d")
_HOP_BYTES = 3  # LEB128 of 65535
_HALVES = 6  # a zigzag difference from a prediction is below 2**18: 6 halves of 3 bits
_PAD = 0xF  # the last half of a scan whose symbols leave it over
MAX_ROUTES = _INDEX_BYTES + BINS * (_COST.size + _HOP_BYTES)  # [bytes]
MAX_PAYLOAD = 16 + (3 + MAX_ROUTES) + (5 + _HALVES * MAX_BEAMS // 2)  # [bytes]
_pack = msgpack.Packer().pack
_METRES = step_beams(np.arange(MAX_BEAM_STEPS + 1, dtype=np.uint16))  # [m] a beam of k mm, as wire_scan's
# A robot's beams change with its reading only, its neighbours' too: their symbols are kept, both ways.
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


def _leb128(z: int) -> bytes:
    out = bytearray()
    while z >= 0x80:
        out.append(z & 0x7F | 0x80)
        z >>= 7
    out.append(z)
    return bytes(out)


def _routes(costs: tuple[float | None, ...], hops: tuple[int, ...]) -> bytes:
    table: dict[tuple[float, int], int] = {}
    index = [
        NO_ROUTE if c is None else table.setdefault((c, min(max(h, 0), MAX_HOPS)), len(table))
        for c, h in zip(costs, hops, strict=True)
    ]
    halves = bytes(lo | hi << 4 for lo, hi in zip(index[0::2], index[1::2], strict=True))
    return halves + b"".join(_COST.pack(c) + _leb128(h) for c, h in table)


def _prediction(k: int, prev: int, before: int) -> int:
    """[mm] beam k's prediction from the beam before (prev) and the one before that."""
    if k < 2 or abs(prev - before) >= PREDICT_MM:
        return prev if k else 0
    return 2 * prev - before


def _put(halves: list[int], z: int) -> None:
    while z >= 8:
        halves.append(z & 7 | 8)
        z >>= 3
    halves.append(z)


def _beams(scan: tuple[float, ...]) -> bytes:
    known = _encoded.get(scan)
    if known is not None:
        return known
    halves: list[int] = []
    prev = before = run = 0
    for k, b in enumerate(scan):
        mm = round(b / BEAM_STEP) if math.isfinite(b) else -1
        if not 0 <= mm <= MAX_BEAM_STEPS or _METRES[mm] != b:
            raise ValueError("a swept message's beams are wire_scan's (agent/core/swept/place.py)")
        d = mm - _prediction(k, prev, before)
        prev, before = mm, prev
        if d == 0:
            run += 1
            continue
        if run:
            halves.append(0)
            _put(halves, run - 1)
            run = 0
        _put(halves, d << 1 if d >= 0 else ~d << 1 | 1)  # zigzag: 1, 2, 3, ... for -1, 1, -2, ...
    if run:
        halves.append(0)
        _put(halves, run - 1)
    if len(halves) % 2:
        halves.append(_PAD)
    return _kept(
        _encoded, scan, bytes(lo | hi << 4 for lo, hi in zip(halves[0::2], halves[1::2], strict=True))
    )


def encode(msg: SweptMessage) -> bytes:
    """The message's payload; ValueError if its beams are not as wire_scan rounds them."""
    routes = _routes(msg.costs, msg.hops)
    out: bytes = _pack([TAG, VERSION, _control(msg.round, msg.seq, msg.request), routes, _beams(msg.scan)])
    return out


def _halves(z: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """[halves] of _put's varint of each z (>= 0, below 2**18)."""
    out: npt.NDArray[np.int64] = np.ones_like(z)
    for k in range(1, _HALVES):
        out += z >= 1 << (3 * k)
    return out


def scan_sizes(scan: npt.NDArray[np.float32]) -> npt.NDArray[np.int64]:
    """[bytes] each row's scan field in encode (rows of scan (n, beams) as wire_scan gives them): its
    bin header (2 bytes up to 255 bytes long, 3 up to 65535, 5 beyond) and its symbols. A row's
    beams change with its reading only, so a caller may keep these across rounds."""
    mm = scan_steps(scan).astype(np.int64).reshape(len(scan), -1)
    n, width = mm.shape
    prev = np.concatenate([np.zeros((n, 1), np.int64), mm[:, :-1]], axis=1)
    before = np.concatenate([np.zeros((n, 2), np.int64), mm[:, :-2]], axis=1)[:, :width]
    linear = (np.arange(width) >= 2) & (np.abs(prev - before) < PREDICT_MM)
    d = mm - np.where(linear, 2 * prev - before, prev)
    zero = d == 0
    halves = np.where(zero, 0, _halves((d << 1) ^ (d >> 63))).sum(axis=1)
    # the runs of zeros: each row closed by a column that is not one, so that no run crosses rows
    flat = np.concatenate([zero, np.zeros((n, 1), bool)], axis=1).ravel()
    first = np.flatnonzero(flat & ~np.concatenate([[False], flat[:-1]]))
    last = np.flatnonzero(flat & ~np.concatenate([flat[1:], [False]]))
    halves += np.bincount(first // (width + 1), 1 + _halves(last - first), minlength=n).astype(np.int64)
    beams = (halves + 1) // 2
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
    entry = _COST.size + 1 + (wired >= 1 << 7) + (wired >= 1 << 14)
    table = np.where(routed & ~repeats, entry, 0).sum(axis=1)
    fixed = 1 + (2 + len(TAG)) + 1 + 2 + _INDEX_BYTES
    out: npt.NDArray[np.int64] = fixed + int_size + table + scan_bytes
    return out


def _hop_count(raw: bytes, at: int) -> tuple[int, int]:
    """The LEB128 hop count at raw[at:], and where it ends."""
    z = shift = 0
    while True:
        if at >= len(raw):
            raise WireError("shape", "routes: a hop count cut short")
        byte = raw[at]
        at += 1
        z |= (byte & 0x7F) << shift
        if not byte & 0x80:
            break
        shift += 7
        if shift >= 7 * _HOP_BYTES:
            raise WireError("range", "routes: a hop count past 65535")
    if shift and not byte:
        raise WireError("types", "routes: an overlong hop count")
    if z > MAX_HOPS:
        raise WireError("range", f"routes: hop count {z}")
    return z, at


def _costs_hops(raw: bytes) -> tuple[tuple[float | None, ...], tuple[int, ...]]:
    if not _INDEX_BYTES <= len(raw) <= MAX_ROUTES:
        raise WireError("shape", f"routes of {len(raw)} bytes")
    index = [half for b in raw[:_INDEX_BYTES] for half in (b & 0xF, b >> 4)]
    named = 0
    for i in index:
        if i == named:
            named += 1
        elif i > named and i != NO_ROUTE:
            raise WireError("types", f"route index {i} past the table or out of order")
    table: list[tuple[float, int]] = []
    at = _INDEX_BYTES
    while at < len(raw):
        if len(raw) - at <= _COST.size:
            raise WireError("shape", "routes: an entry cut short")
        (c,) = _COST.unpack_from(raw, at)
        h, at = _hop_count(raw, at + _COST.size)
        table.append((c, h))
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


def _symbol(halves: list[int], at: int) -> tuple[int, int]:
    """The varint of halves at halves[at:], and where it ends."""
    z = shift = 0
    while True:
        if at >= len(halves):
            raise WireError("shape", "scan: a symbol cut short")
        half = halves[at]
        at += 1
        z |= (half & 7) << shift
        if not half & 8:
            break
        shift += 3
        if shift >= 3 * _HALVES:
            raise WireError("range", "scan: a symbol longer than a beam's")
    if shift and not half:
        raise WireError("types", "scan: an overlong symbol")
    return z, at


def _scan(raw: bytes) -> tuple[float, ...]:
    known = _decoded.get(raw)
    if known is not None:
        return known
    halves = [half for b in raw for half in (b & 0xF, b >> 4)]
    end = len(halves) - 1 if halves and halves[-1] == _PAD else len(halves)
    out: list[float] = []
    prev = before = at = 0
    after_run = False
    while at < end:
        z, at = _symbol(halves, at)
        if z:
            diffs = [(z >> 1) ^ -(z & 1)]
            after_run = False
        else:
            if after_run:
                raise WireError("types", "scan: a run after a run")
            length, at = _symbol(halves, at)
            if len(out) + length >= MAX_BEAMS:
                raise WireError("shape", f"scan of more than {MAX_BEAMS} beams")
            diffs = [0] * (length + 1)
            after_run = True
        if at > end:
            raise WireError("shape", "scan: a symbol cut short")
        for d in diffs:
            mm = _prediction(len(out), prev, before) + d
            if not 0 <= mm <= MAX_BEAM_STEPS:
                raise WireError("range", "scan beam past 0..65535 mm")
            prev, before = mm, prev
            out.append(_METRES[mm])
    if not out:
        raise WireError("shape", "scan: no beams")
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
