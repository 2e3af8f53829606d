"""One packed process's round on the wire: every hosted robot's state message as columns.

Layout, unsigned (version 1): a msgpack array
    [b"SB", 1, round, ids, sent, cls, cost, theta_d, hops, seq, request]
    round    the round of every message in the batch (full integer: no wrap, a batch is not 24 bytes)
    ids      uint32 little-endian, ascending: every robot the process hosts now
    sent     uint8 0/1: the robot's message is in this batch (0: lost by fault injection; a receiver
             keeps the message it holds from that robot, as it would for a lost one of its own)
    cls      uint8 class codes (0 S, 1 SM, 2 U)
    cost     float64, NaN for no cost;  theta_d float64 in the sender's frame, NaN unless SM
    hops     uint32;  seq int64;  request uint8 0/1
Signed (version 2, docs/protocol.md "Signed batches"): the same columns, then
    next_hop int32, -1 for none (the goal, or no route)
    [tokens, proofs, certs]
             tokens [[seq, sig], ...]: the goal's signed word for every seq > 0 of the rows;
             proofs [[row_id, core_j, sig_j], ...]: the signed core of a row's next hop j where j
             speaks alone; certs [[core_i, sig_i], ...]: rows of this batch signed one by one, for
             the robots alone that hear them (their proof when they route through that row)
    sig      64 bytes: the process's signer over its swarm's batch context and every byte before it
Column payloads are raw little-endian bytes, so a receiving process decodes a batch with a few numpy
views, whatever its size. The checks of agent/core/wire.py apply row by row, its bounds included (a
cost NaN or in [0, MAX_COST] and never -0.0, theta_d in [0, pi) for SM): a row that fails them (or
names a robot outside the publisher's range) is refused and counted, the others are taken. The
signed fields are checked whole: a malformed list or a column of the wrong length refuses the batch.
This module only parses; whoever holds the keys checks the signature (`signed_part`).

The swept model (cost.model "swept", agent/core/swept_node.py) says more per robot: a cost and a hop
count per heading bin and the sender's beams. Its batches are versions 3 (unsigned) and 4 (signed):
    [b"SB", 3, round, beams, ids, sent, costs, hops, seq, request, scan]
    [b"SB", 4, round, beams, ids, sent, costs, hops, seq, request, scan, tokens, sig]
    beams    the scan's beams per row (every robot the same, agent/core/swept.py wire_scan), 0..MAX_BEAMS
    ids, sent, seq, request as above
    costs    float64 (rows x BINS), NaN where the bin has no route; hops uint16 (rows x BINS), 0 there
             (saturating at 65535: hops order offers and requests, no path is that long)
    scan     float32 (rows x beams), each beam a finite range >= 0 (a beam of the receiver's scan_range
             or more saw nothing)
    tokens   [[seq, sig], ...] as in version 2; no next hops, proofs or certs: the claim rule is not
             applied to swept claims (docs/security.md, limits)
A row whose costs, hops or scan break these bounds is refused and counted, as above.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import msgpack
import numpy as np

from agent.core.batch import SM_CODE, U_CODE, Bools, Floats, Ints, Messages
from agent.core.batch_swept import SweptColumns
from agent.core.limits import MAX_BEAMS, MAX_COST, MAX_DISTANCE, MAX_ROBOTS
from agent.core.swept import BINS
from agent.core.wire import BATCH_TAG as TAG
from agent.core.wire import is_state_batch

VERSION, SIGNED_VERSION = 1, 2
SWEPT_VERSION, SIGNED_SWEPT_VERSION = 3, 4
MAX_WIRE_HOPS = 2**16 - 1  # a swept batch's hops saturate here (uint16)
_NAN64 = np.uint64(0x7FF8000000000000)  # the one NaN a swept batch's costs carry (the quiet one)
SIG_BYTES = 64
# A core names its robot's neighbours (at most a few thousand ids of up to 5 bytes each): a bound on
# what one list entry may hold, so a hostile batch cannot make a receiver keep megabytes per row.
MAX_CORE = 64 + 8 * 4096  # [bytes]
_COLUMNS: tuple[tuple[str, str], ...] = (
    ("ids", "<u4"), ("sent", "u1"), ("cls", "u1"), ("cost", "<f8"), ("theta", "<f8"),
    ("hops", "<u4"), ("seq", "<i8"), ("request", "u1"),
)  # fmt: skip
_NEXT_HOP = "<i4"
_SIGNED_FIELDS = 3 + len(_COLUMNS) + 3  # next_hop, the lists, the signature
_SIG_FIELD = b"\xc4" + bytes([SIG_BYTES])  # msgpack bin8 header of the signature
_packer = msgpack.Packer()
_pack = _packer.pack

Sign = Callable[[bytes], bytes]  # the signer's signature over the batch's bytes (its context added)


class BatchError(ValueError):
    """A batch that is not a batch at all (its rows are never looked at)."""


class Evidence(NamedTuple):
    """A signed batch's fields beyond the columns (docs/protocol.md, "Signed batches")."""

    next_hop: Ints  # per row, -1 for none
    tokens: list[tuple[int, bytes]]  # (seq, goal's signature)
    proofs: dict[int, tuple[bytes, bytes]]  # row id -> (core of its next hop, that core's signature)
    certs: list[tuple[bytes, bytes]]  # (core of a row, its signature)


class StateBatch(NamedTuple):
    round: int
    ids: Ints  # every robot the publisher hosts
    sent: Bools  # rows whose message was sent
    msgs: Messages
    refused: int  # rows refused by the checks (taken as not sent)
    evidence: Evidence | None = None  # of a signed batch
    signed: tuple[bytes, bytes] | None = None  # (signed bytes, signature) of a signed batch


def _columns(ids: Ints, sent: Bools, msgs: Messages) -> list[bytes]:
    cols = (
        ids.astype("<u4"),
        sent.astype("u1"),
        msgs.cls.astype("u1"),
        msgs.cost.astype("<f8"),
        msgs.theta.astype("<f8"),
        np.clip(msgs.hops, 0, None).astype("<u4"),
        msgs.seq.astype("<i8"),
        msgs.request.astype("u1"),
    )
    return [c.tobytes() for c in cols]


def encode_batch(
    round_no: int,
    ids: Ints,
    sent: Bools,
    msgs: Messages,
    evidence: Evidence | None = None,
    sign: Sign | None = None,
) -> bytes:
    """Version 1 without evidence; version 2, signed by `sign`, with it."""
    if evidence is None:
        out: bytes = _pack([TAG, VERSION, int(round_no), *_columns(ids, sent, msgs)])
        return out
    assert sign is not None, "a signed batch needs its signer"
    lists = [
        [[s, sig] for s, sig in evidence.tokens],
        [[rid, core, sig] for rid, (core, sig) in evidence.proofs.items()],
        [[core, sig] for core, sig in evidence.certs],
    ]
    body = b"".join(
        [
            _packer.pack_array_header(_SIGNED_FIELDS),
            _pack(TAG),
            _pack(SIGNED_VERSION),
            _pack(int(round_no)),
            *(_pack(c) for c in _columns(ids, sent, msgs)),
            _pack(evidence.next_hop.astype(_NEXT_HOP).tobytes()),
            _pack(lists),
        ]
    )
    sig = sign(body)
    assert len(sig) == SIG_BYTES
    return body + _SIG_FIELD + sig


def _is_sig(x: object) -> bool:
    return type(x) is bytes and len(x) == SIG_BYTES


def _is_core(x: object) -> bool:
    return type(x) is bytes and 0 < len(x) <= MAX_CORE


def _tokens(items: list[object]) -> list[tuple[int, bytes]]:
    tokens: list[tuple[int, bytes]] = []
    for t in items:
        if type(t) is not list or len(t) != 2 or type(t[0]) is not int or t[0] <= 0 or not _is_sig(t[1]):
            raise BatchError("token")
        tokens.append((t[0], t[1]))
    return tokens


def _evidence(fields: list[object], ids: Ints, n: int) -> Evidence:
    """The signed fields of a version 2 batch of n rows (ids as sent), checked whole."""
    raw_next, lists = fields
    if type(raw_next) is not bytes or len(raw_next) != 4 * n:
        raise BatchError("next_hop column")
    next_hop = np.frombuffer(raw_next, _NEXT_HOP).astype(np.int64)
    if np.any((next_hop < -1) | (next_hop >= MAX_ROBOTS) | (next_hop == ids)):
        raise BatchError("next_hop")
    if type(lists) is not list or len(lists) != 3 or any(type(x) is not list or len(x) > n for x in lists):
        raise BatchError("evidence lists")
    tokens = _tokens(lists[0])
    proofs: dict[int, tuple[bytes, bytes]] = {}
    row_ids = set(ids.tolist()) if lists[1] else set()
    for p in lists[1]:
        if type(p) is not list or len(p) != 3 or type(p[0]) is not int or p[0] not in row_ids:
            raise BatchError("proof")
        if p[0] in proofs or not _is_core(p[1]) or not _is_sig(p[2]):
            raise BatchError("proof")
        proofs[p[0]] = (p[1], p[2])
    certs: list[tuple[bytes, bytes]] = []
    for c in lists[2]:
        if type(c) is not list or len(c) != 2 or not _is_core(c[0]) or not _is_sig(c[1]):
            raise BatchError("cert")
        certs.append((c[0], c[1]))
    return Evidence(next_hop, tokens, proofs, certs)


def _signature(fields: list[object], payload: bytes) -> tuple[bytes, bytes]:
    """(signed bytes, signature) of a signed batch: the signature is the last field, in its one
    encoding, and signs every byte before it."""
    sig = fields[-1]
    if not _is_sig(sig) or payload[-SIG_BYTES - 2 : -SIG_BYTES] != _SIG_FIELD:
        raise BatchError("signature field")
    assert type(sig) is bytes
    return payload[: -SIG_BYTES - 2], sig


def _fields(payload: bytes) -> list[Any]:
    try:
        fields = msgpack.unpackb(payload, raw=True)
    except Exception as exc:  # noqa: BLE001 - msgpack raises several unrelated types for garbage
        raise BatchError(f"undecodable: {type(exc).__name__}") from None
    if type(fields) is not list or len(fields) < 3 or fields[0] != TAG:
        raise BatchError("not a state batch")
    return fields


def decode_batch(payload: bytes, lo: int, hi: int) -> StateBatch:
    """The batch of the publisher of robots lo..hi; BatchError if it is not one. A signed batch comes
    with its evidence and the (bytes, signature) pair to verify: nothing here trusts it."""
    fields = _fields(payload)
    version = fields[1]
    if type(version) is not int or version not in (VERSION, SIGNED_VERSION):  # type(): True == 1
        raise BatchError(f"version {version!r}")
    if len(fields) != (3 + len(_COLUMNS) if version == VERSION else _SIGNED_FIELDS):
        raise BatchError("not a state batch")
    signed = _signature(fields, payload) if version == SIGNED_VERSION else None
    rnd = fields[2]
    if type(rnd) is not int or rnd < 0:
        raise BatchError("round")
    raw = fields[3 : 3 + len(_COLUMNS)]
    if any(type(b) is not bytes for b in raw):
        raise BatchError("column types")
    n = len(raw[0]) // 4
    cols = []
    for b, (_name, dtype) in zip(raw, _COLUMNS):
        width = np.dtype(dtype).itemsize
        if len(b) != n * width:
            raise BatchError("column lengths")
        cols.append(np.frombuffer(b, dtype))
    ids, sent, cls, cost, theta, hops, seq, request = cols
    ids = ids.astype(np.int64)
    evidence = None if signed is None else _evidence(fields[3 + len(_COLUMNS) : -1], ids, n)
    ok = (ids >= lo) & (ids <= hi) & (cls <= U_CODE) & (sent <= 1) & (request <= 1)
    if n > 1:
        ok &= np.concatenate([[True], ids[1:] > ids[:-1]])
    no_cost = np.isnan(cost)
    # a comparison with NaN or inf is false, and the sign bit refuses -0.0 along with the negatives
    ok &= no_cost | (~np.signbit(cost) & (cost <= MAX_COST))
    ok &= ~((cls == U_CODE) & ~no_cost)
    ok &= np.where(cls == SM_CODE, (theta >= 0.0) & (theta < math.pi), np.isnan(theta))
    refused = int(np.count_nonzero(~ok))
    msgs = Messages(
        cls.astype(np.int8),
        cost.astype(np.float64),
        theta.astype(np.float64),
        hops.astype(np.int64),
        seq.astype(np.int64),
        request.astype(bool),
    )
    taken = ok & (sent == 1)
    if refused:  # a refused row is left out: its robot is taken as silent, as if not hosted
        keep = np.flatnonzero(ok)
        if evidence is not None:
            evidence = evidence._replace(next_hop=evidence.next_hop[keep])
        return StateBatch(rnd, ids[keep], taken[keep], msgs.take(keep), refused, evidence, signed)
    return StateBatch(rnd, ids, taken, msgs, 0, evidence, signed)


# --- the swept model's batches (versions 3 and 4) ------------------------------------------------------

_SWEPT_COLUMNS: tuple[tuple[str, str, int], ...] = (
    ("ids", "<u4", 1),
    ("sent", "u1", 1),
    ("costs", "<f8", BINS),
    ("hops", "<u2", BINS),
    ("seq", "<i8", 1),
    ("request", "u1", 1),
)  # fmt: skip  (name, dtype, entries per row); then the scan, `beams` float32 per row
_SWEPT_FIELDS = 4 + len(_SWEPT_COLUMNS) + 1  # tag, version, round, beams, the columns, the scan
_SIGNED_SWEPT_FIELDS = _SWEPT_FIELDS + 2  # the tokens, the signature


class SweptBatch(NamedTuple):
    round: int
    ids: Ints  # every robot the publisher hosts (its taken rows)
    sent: Bools
    msgs: SweptColumns
    refused: int  # rows refused by the checks (left out)
    tokens: list[tuple[int, bytes]] | None = None  # of a signed batch: (seq, goal's signature)
    signed: tuple[bytes, bytes] | None = None  # of a signed batch: (signed bytes, signature)


def on_the_wire(costs: Floats, hops: Ints) -> tuple[Floats, Ints]:
    """The costs and hops a receiver of a swept batch reads (the costs as they are, hops saturated):
    what a process's own robots are told too, so that packing robots together changes nothing they hear."""
    return costs, np.clip(hops, 0, MAX_WIRE_HOPS)


def _swept_columns(ids: Ints, sent: Bools, rows: SweptColumns) -> list[bytes]:
    cols = (
        ids.astype("<u4"),
        sent.astype("u1"),
        np.where(np.isnan(rows.costs), np.nan, rows.costs).astype("<f8"),
        np.clip(rows.hops, 0, MAX_WIRE_HOPS).astype("<u2"),
        rows.seq.astype("<i8"),
        rows.request.astype("u1"),
        rows.scan.astype("<f4"),
    )
    return [np.ascontiguousarray(c).tobytes() for c in cols]


def encode_swept_batch(
    round_no: int,
    ids: Ints,
    sent: Bools,
    rows: SweptColumns,
    tokens: list[tuple[int, bytes]] | None = None,
    sign: Sign | None = None,
) -> bytes:
    """Version 3 without a signer; version 4, with the goal's `tokens` of the rows' seqs, signed by `sign`."""
    head = [TAG, SWEPT_VERSION if sign is None else SIGNED_SWEPT_VERSION, int(round_no), rows.beams]
    cols = _swept_columns(ids, sent, rows)
    if sign is None:
        out: bytes = _pack([*head, *cols])
        return out
    body = b"".join(
        [
            _packer.pack_array_header(_SIGNED_SWEPT_FIELDS),
            *(_pack(x) for x in head),
            *(_pack(c) for c in cols),
            _pack([[s, sig] for s, sig in tokens or ()]),
        ]
    )
    sig = sign(body)
    assert len(sig) == SIG_BYTES
    return body + _SIG_FIELD + sig


def is_swept_batch(payload: bytes) -> bool:
    """Is this a swept batch (version 3 or 4)? Told from the header, before decoding."""
    return (
        is_state_batch(payload) and len(payload) > 5 and payload[5] in (SWEPT_VERSION, SIGNED_SWEPT_VERSION)
    )


def decode_swept_batch(payload: bytes, lo: int, hi: int) -> SweptBatch:
    """The swept batch of the publisher of robots lo..hi; BatchError if it is not one. Rows that break
    the bounds are refused and counted; a signed batch comes with its tokens and the (bytes,
    signature) pair to verify."""
    fields = _fields(payload)
    version = fields[1]
    if type(version) is not int or version not in (SWEPT_VERSION, SIGNED_SWEPT_VERSION):
        raise BatchError(f"version {version!r}")
    if len(fields) != (_SWEPT_FIELDS if version == SWEPT_VERSION else _SIGNED_SWEPT_FIELDS):
        raise BatchError("not a state batch")
    signed = _signature(fields, payload) if version == SIGNED_SWEPT_VERSION else None
    rnd, beams = fields[2], fields[3]
    if type(rnd) is not int or rnd < 0:
        raise BatchError("round")
    if type(beams) is not int or not 0 <= beams <= MAX_BEAMS:
        raise BatchError("beams")
    raw = fields[4:_SWEPT_FIELDS]
    if any(type(b) is not bytes for b in raw):
        raise BatchError("column types")
    n = len(raw[0]) // 4
    cols = []
    for b, (_name, dtype, per_row) in zip(raw, (*_SWEPT_COLUMNS, ("scan", "<f4", beams)), strict=True):
        if len(b) != n * per_row * np.dtype(dtype).itemsize:
            raise BatchError("column lengths")
        cols.append(
            np.frombuffer(b, dtype).reshape((n, per_row)) if per_row != 1 else np.frombuffer(b, dtype)
        )
    ids32, sent, costs, hops16, seq, request, scan = cols
    scan = scan.reshape((n, beams))
    tokens = None
    if signed is not None:
        items = fields[_SWEPT_FIELDS]
        if type(items) is not list or len(items) > n:
            raise BatchError("evidence lists")
        tokens = _tokens(items)
    ids = ids32.astype(np.int64)
    costs = costs.astype(np.float64)  # a writable copy, as every other column
    hops = hops16.astype(np.int64)
    no_cost = np.isnan(costs)
    ok = (ids >= lo) & (ids <= hi) & (sent <= 1) & (request <= 1) & (seq >= 0)
    if n > 1:
        ok &= np.concatenate([[True], ids[1:] > ids[:-1]])
    # as in the paper's columns: a comparison with NaN or inf is false, the sign bit refuses -0.0
    ok &= np.all(no_cost | (~np.signbit(costs) & (costs <= MAX_COST)), axis=1)
    ok &= np.all(~no_cost | (costs.view("<u8") == _NAN64), axis=1)  # one NaN: one encoding
    ok &= np.all(~no_cost | (hops == 0), axis=1)  # one encoding per message: no hops without a route
    ok &= np.all(~np.signbit(scan) & (scan <= MAX_DISTANCE), axis=1)  # NaN fails the comparison
    refused = int(np.count_nonzero(~ok))
    taken = ok & (sent == 1)
    msgs = SweptColumns(costs, hops, seq.astype(np.int64), request.astype(bool), scan)
    if refused:  # a refused row is left out: its robot is taken as silent, as if not hosted
        keep = np.flatnonzero(ok)
        return SweptBatch(rnd, ids[keep], taken[keep], msgs.take(keep), refused, tokens, signed)
    return SweptBatch(rnd, ids, taken, msgs, 0, tokens, signed)
