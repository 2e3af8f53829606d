"""One packed process's round on the wire in the paper's model: every hosted robot's state message as columns
(the frame, the signature and the tokens are every model's: agent/core/batch_frame.py).

Layout, unsigned (version 1): a msgpack array
    [b"SB", 1, round, ids, sent, cls, cost, theta_d, hops, seq, request]
    round    the round of every message in the batch (full integer: no wrap, a batch is not 24 bytes)
    ids      uint32 little-endian, ascending: every robot the process hosts now
    sent     uint8 0/1: the robot's message is in this batch (0: lost by fault injection; a receiver
             keeps the message it holds from that robot, as it would for a lost one of its own)
    cls      uint8 class codes (0 S, 1 SM, 2 U)
    cost     float64, NaN for no cost;  theta_d float64 in the sender's frame, NaN unless SM
    hops     uint32;  seq int64;  request uint8 0/1
Delta (versions 6 and 7: versions 1 and 2 with one more field, `base`, after `round`): the rows of
the robots whose message differs from the one their publisher last sent in round `base` or before
(docs/protocol.md "Delta batches"); every robot not listed said what it said in `base`'s batch.
Signed (version 2, docs/protocol.md "Signed batches"): the same columns, then
    next_hop int32, -1 for none (the goal, or no route)
    [tokens, proofs, certs]
             tokens [[seq, sig], ...]: the goal's signed word for every seq > 0 of the rows;
             proofs [[row_id, core_j, sig_j], ...]: the signed core of a row's next hop j where j
             speaks alone; certs [[core_i, sig_i], ...]: rows of this batch signed one by one, for
             the robots alone that hear them (their proof when they route through that row)
    sig      64 bytes: the process's signer over its swarm's batch context and every byte before it
Column payloads are raw little-endian bytes, so a receiving process decodes a batch with a few numpy
views, whatever its size. The checks of agent/core/paper/wire.py apply row by row, its bounds included (a
cost NaN or in [0, MAX_COST] and never -0.0, theta_d in [0, pi) for SM): a row that fails them (or
names a robot outside the publisher's range) is refused and counted, the others are taken. The
signed fields are checked whole: a malformed list or a column of the wrong length refuses the batch.
This module only parses; whoever holds the keys checks the signature (`signed_part`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from agent.core.batch_frame import (
    SIG_BYTES,
    SIG_FIELD,
    BatchError,
    Sign,
    fields_of,
    is_core,
    is_sig,
    pack,
    packer,
    read_tokens,
    signature_of,
)
from agent.core.columns import SM_CODE, U_CODE, Bools, Ints
from agent.core.limits import MAX_COST, MAX_ROBOTS
from agent.core.paper.columns import Messages
from agent.core.wire import BATCH_TAG as TAG

VERSION, SIGNED_VERSION = 1, 2
# Versions 3 and 5 are taken by another model's batches.
DELTA_VERSION, SIGNED_DELTA_VERSION = 6, 7
_FULL_OF = {DELTA_VERSION: VERSION, SIGNED_DELTA_VERSION: SIGNED_VERSION}
_COLUMNS: tuple[tuple[str, str], ...] = (
    ("ids", "<u4"), ("sent", "u1"), ("cls", "u1"), ("cost", "<f8"), ("theta", "<f8"),
    ("hops", "<u4"), ("seq", "<i8"), ("request", "u1"),
)  # fmt: skip
_NEXT_HOP = "<i4"
_SIGNED_FIELDS = 3 + len(_COLUMNS) + 3  # next_hop, the lists, the signature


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
    base: int | None = None  # of a delta batch: the round its rows are relative to (None: full)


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
    base: int | None = None,
) -> bytes:
    """Version 1 without evidence; version 2, signed by `sign`, with it; with a `base` round, their
    delta forms (6 and 7): only these rows changed since the publisher's batch of that round."""
    head = [int(round_no)] if base is None else [int(round_no), int(base)]
    if evidence is None:
        out: bytes = pack(
            [TAG, VERSION if base is None else DELTA_VERSION, *head, *_columns(ids, sent, msgs)]
        )
        return out
    assert sign is not None, "a signed batch needs its signer"
    lists = [
        [[s, sig] for s, sig in evidence.tokens],
        [[rid, core, sig] for rid, (core, sig) in evidence.proofs.items()],
        [[core, sig] for core, sig in evidence.certs],
    ]
    body = b"".join(
        [
            packer.pack_array_header(_SIGNED_FIELDS + len(head) - 1),
            pack(TAG),
            pack(SIGNED_VERSION if base is None else SIGNED_DELTA_VERSION),
            *(pack(h) for h in head),
            *(pack(c) for c in _columns(ids, sent, msgs)),
            pack(evidence.next_hop.astype(_NEXT_HOP).tobytes()),
            pack(lists),
        ]
    )
    sig = sign(body)
    assert len(sig) == SIG_BYTES
    return body + SIG_FIELD + sig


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
    tokens = read_tokens(lists[0])
    proofs: dict[int, tuple[bytes, bytes]] = {}
    row_ids = set(ids.tolist()) if lists[1] else set()
    for p in lists[1]:
        if type(p) is not list or len(p) != 3 or type(p[0]) is not int or p[0] not in row_ids:
            raise BatchError("proof")
        if p[0] in proofs or not is_core(p[1]) or not is_sig(p[2]):
            raise BatchError("proof")
        proofs[p[0]] = (p[1], p[2])
    certs: list[tuple[bytes, bytes]] = []
    for c in lists[2]:
        if type(c) is not list or len(c) != 2 or not is_core(c[0]) or not is_sig(c[1]):
            raise BatchError("cert")
        certs.append((c[0], c[1]))
    return Evidence(next_hop, tokens, proofs, certs)


def decode_batch(payload: bytes, lo: int, hi: int) -> StateBatch:
    """The batch of the publisher of robots lo..hi; BatchError if it is not one. A signed batch comes
    with its evidence and the (bytes, signature) pair to verify: nothing here trusts it."""
    fields = fields_of(payload)
    version = fields[1]
    if type(version) is not int or version not in (VERSION, SIGNED_VERSION, *_FULL_OF):  # type(): True == 1
        raise BatchError(f"version {version!r}")
    base = None
    if version in _FULL_OF:  # a delta: its base out of the way, the fields are its full form's
        base, version = fields.pop(3), _FULL_OF[version]
        if type(base) is not int or base < 0 or type(fields[2]) is not int or base >= fields[2]:
            raise BatchError("base")
    if len(fields) != (3 + len(_COLUMNS) if version == VERSION else _SIGNED_FIELDS):
        raise BatchError("not a state batch")
    signed = signature_of(fields, payload) if version == SIGNED_VERSION else None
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
        return StateBatch(rnd, ids[keep], taken[keep], msgs.take(keep), refused, evidence, signed, base)
    return StateBatch(rnd, ids, taken, msgs, 0, evidence, signed, base)
