"""One packed process's round on the wire in the swept model (agent/core/swept/node.py), in the frame
every model's batches share (agent/core/batch_frame.py).

The swept model says more per robot than the paper's (agent/core/paper/batch_wire.py): a cost and a hop
count per heading bin and the sender's beams. Its batches are versions 10 (unsigned) and 11 (signed; 3
and 5 carried the beams as float32, 4 was signed without certs, 8 and 9 had no base: all were full):
    [b"SB", 10, round, base, beams, ids, sent, costs, hops, seq, request, scan]
    [b"SB", 11, round, base, beams, ids, sent, costs, hops, seq, request, scan, tokens, certs, sig]
    base     nil for a full batch (every robot the publisher hosts); of a delta, the round (< round)
             since whose batch only the rows listed changed (docs/protocol.md "Delta batches")
    beams    the scan's beams per row (every robot the same, agent/core/swept/place.py wire_scan), 0..MAX_BEAMS
    ids, sent, seq, request as in the paper's batches (version 1; a delta lists only its rows)
    costs    float64 (rows x BINS), NaN where the bin has no route; hops uint16 (rows x BINS), 0 there
             (saturating at 65535: hops order offers and requests, no path is that long)
    scan     uint16 (rows x beams), each beam in whole millimetres as the lone message carries it
             (agent/core/swept/place.py scan_steps; a beam of the receiver's scan_range or more saw
             nothing), which the receiver holds as wire_scan's float32
    tokens   [[seq, sig], ...] as in the paper's signed batches (version 2)
    certs    [[core, sig], ...]: the signed swept cores (agent/signing/swept.py) of the rows that robots
             alone hear, which those robots relay as the proofs of their claims; the rows themselves
             are their signer's word (docs/security.md, "Swept claims")
A row whose costs or hops break these bounds is refused and counted, as in the paper's (every uint16
is a beam).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from agent.core.batch_frame import (
    SIG_BYTES,
    SIG_FIELD,
    BatchError,
    Sign,
    fields_of,
    pack,
    packer,
    read_tokens,
    signature_of,
)
from agent.core.columns import Bools, Floats, Ints
from agent.core.limits import MAX_BEAMS, MAX_COST
from agent.core.swept.columns import Scans, SweptColumns
from agent.core.swept.place import BEAM_STEP, BINS, step_scans
from agent.core.wire import BATCH_TAG as TAG
from agent.core.wire import is_state_batch

SWEPT_VERSION, SIGNED_SWEPT_VERSION = 10, 11
MAX_WIRE_HOPS = 2**16 - 1  # a swept batch's hops saturate here (uint16)
_NAN64 = np.uint64(0x7FF8000000000000)  # the one NaN a swept batch's costs carry (the quiet one)
_SWEPT_COLUMNS: tuple[tuple[str, str, int], ...] = (
    ("ids", "<u4", 1),
    ("sent", "u1", 1),
    ("costs", "<f8", BINS),
    ("hops", "<u2", BINS),
    ("seq", "<i8", 1),
    ("request", "u1", 1),
)  # fmt: skip  (name, dtype, entries per row); then the scan, `beams` uint16 millimetres per row


_last_scan: tuple[Scans, bytes] | None = None  # the beams last encoded, and their column
_SWEPT_FIELDS = 5 + len(_SWEPT_COLUMNS) + 1  # tag, version, round, base, beams, the columns, the scan
_BEAMS_AT = 4
_SIGNED_SWEPT_FIELDS = _SWEPT_FIELDS + 3  # the tokens, the certs, the signature


class SweptBatch(NamedTuple):
    round: int
    ids: Ints  # every robot the publisher hosts (its taken rows)
    sent: Bools
    msgs: SweptColumns
    refused: int  # rows refused by the checks (left out)
    tokens: list[tuple[int, bytes]] | None = None  # of a signed batch: (seq, goal's signature)
    signed: tuple[bytes, bytes] | None = None  # of a signed batch: (signed bytes, signature)
    certs: list[tuple[bytes, bytes]] | None = None  # of a signed batch: (core, signature)
    base: int | None = None  # of a delta: the round its rows are relative to (None: full)


def on_the_wire(costs: Floats, hops: Ints) -> tuple[Floats, Ints]:
    """The costs and hops a receiver of a swept batch reads (the costs as they are, hops saturated):
    what a process's own robots are told too, so that packing robots together changes nothing they hear."""
    return costs, np.clip(hops, 0, MAX_WIRE_HOPS)


def _scan_column(scan: Scans) -> bytes:
    """The scan column of these beams (rows x beams, as wire_scan gives them); ValueError if they are
    not. A process's beams change with its robots' readings only, so the last column is kept."""
    global _last_scan
    last = _last_scan
    if last is not None and last[0].shape == scan.shape and np.array_equal(last[0], scan):
        return last[1]
    with np.errstate(invalid="ignore", over="ignore"):  # a beam off the grid is refused just below
        steps = np.rint(scan * np.float32(1.0 / BEAM_STEP)).astype(np.uint16)
    if not np.array_equal(step_scans(steps), scan):
        raise ValueError("a swept batch's beams are wire_scan's (agent/core/swept/place.py)")
    out = np.ascontiguousarray(steps.astype("<u2")).tobytes()
    _last_scan = (scan.copy(), out)
    return out


def _swept_columns(ids: Ints, sent: Bools, rows: SweptColumns) -> list[bytes]:
    cols = (
        ids.astype("<u4"),
        sent.astype("u1"),
        np.where(np.isnan(rows.costs), np.nan, rows.costs).astype("<f8"),
        np.clip(rows.hops, 0, MAX_WIRE_HOPS).astype("<u2"),
        rows.seq.astype("<i8"),
        rows.request.astype("u1"),
    )
    return [np.ascontiguousarray(c).tobytes() for c in cols] + [_scan_column(rows.scan)]


def encode_swept_batch(
    round_no: int,
    ids: Ints,
    sent: Bools,
    rows: SweptColumns,
    tokens: list[tuple[int, bytes]] | None = None,
    sign: Sign | None = None,
    certs: list[tuple[bytes, bytes]] | None = None,
    base: int | None = None,
) -> bytes:
    """Version 10 without a signer; version 11, with the goal's `tokens` of the rows' seqs and the `certs`,
    signed by `sign`. With a `base` round, a delta: only these rows changed since the batch of that round."""
    version = SWEPT_VERSION if sign is None else SIGNED_SWEPT_VERSION
    head = [TAG, version, int(round_no), None if base is None else int(base), rows.beams]
    cols = _swept_columns(ids, sent, rows)
    if sign is None:
        out: bytes = pack([*head, *cols])
        return out
    body = b"".join(
        [
            packer.pack_array_header(_SIGNED_SWEPT_FIELDS),
            *(pack(x) for x in head),
            *(pack(c) for c in cols),
            pack([[s, sig] for s, sig in tokens or ()]),
            pack([[core, sig] for core, sig in certs or ()]),
        ]
    )
    sig = sign(body)
    assert len(sig) == SIG_BYTES
    return body + SIG_FIELD + sig


def is_swept_batch(payload: bytes) -> bool:
    """Is this a swept batch (version 10 or 11)? Told from the header, before decoding."""
    return (
        is_state_batch(payload) and len(payload) > 5 and payload[5] in (SWEPT_VERSION, SIGNED_SWEPT_VERSION)
    )


def decode_swept_batch(payload: bytes, lo: int, hi: int) -> SweptBatch:
    """The swept batch of the publisher of robots lo..hi; BatchError if it is not one. Rows that break
    the bounds are refused and counted; a signed batch comes with its tokens and the (bytes,
    signature) pair to verify."""
    fields = fields_of(payload)
    version = fields[1]
    if type(version) is not int or version not in (SWEPT_VERSION, SIGNED_SWEPT_VERSION):
        raise BatchError(f"version {version!r}")
    if len(fields) != (_SWEPT_FIELDS if version == SWEPT_VERSION else _SIGNED_SWEPT_FIELDS):
        raise BatchError("not a state batch")
    signed = signature_of(fields, payload) if version == SIGNED_SWEPT_VERSION else None
    rnd, base, beams = fields[2], fields[3], fields[_BEAMS_AT]
    if type(rnd) is not int or rnd < 0:
        raise BatchError("round")
    if base is not None and (type(base) is not int or not 0 <= base < rnd):
        raise BatchError("base")
    if type(beams) is not int or not 0 <= beams <= MAX_BEAMS:
        raise BatchError("beams")
    raw = fields[_BEAMS_AT + 1 : _SWEPT_FIELDS]
    if any(type(b) is not bytes for b in raw):
        raise BatchError("column types")
    n = len(raw[0]) // 4
    cols = []
    for b, (_name, dtype, per_row) in zip(raw, (*_SWEPT_COLUMNS, ("scan", "<u2", beams)), strict=True):
        if len(b) != n * per_row * np.dtype(dtype).itemsize:
            raise BatchError("column lengths")
        cols.append(
            np.frombuffer(b, dtype).reshape((n, per_row)) if per_row != 1 else np.frombuffer(b, dtype)
        )
    ids32, sent, costs, hops16, seq, request, steps = cols
    scan = step_scans(steps.reshape((n, beams)))
    tokens = None
    if signed is not None:
        items = fields[_SWEPT_FIELDS]
        if type(items) is not list or len(items) > n:
            raise BatchError("evidence lists")
        tokens = read_tokens(items)
        certs = fields[_SWEPT_FIELDS + 1]
        if type(certs) is not list or len(certs) > n:
            raise BatchError("evidence lists")
        for c in certs:
            if type(c) is not list or len(c) != 2 or type(c[0]) is not bytes or type(c[1]) is not bytes:
                raise BatchError("evidence lists")
            if len(c[1]) != SIG_BYTES:
                raise BatchError("evidence lists")
        cert_pairs: list[tuple[bytes, bytes]] | None = [(c[0], c[1]) for c in certs]
    else:
        cert_pairs = None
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
    refused = int(np.count_nonzero(~ok))
    taken = ok & (sent == 1)
    msgs = SweptColumns(costs, hops, seq.astype(np.int64), request.astype(bool), scan)
    if refused:  # a refused row is left out: its robot is taken as silent, as if not hosted
        keep = np.flatnonzero(ok)
        kept = msgs.take(keep)
        return SweptBatch(rnd, ids[keep], taken[keep], kept, refused, tokens, signed, cert_pairs, base)
    return SweptBatch(rnd, ids, taken, msgs, 0, tokens, signed, cert_pairs, base)
