"""One packed process's round on the wire: every hosted robot's state message as columns.

Layout: a msgpack array [b"SB", VERSION, round, ids, sent, cls, cost, theta_d, hops, seq, request]
    round    the round of every message in the batch (full integer: no wrap, a batch is not 24 bytes)
    ids      uint32 little-endian, ascending: every robot the process hosts now
    sent     uint8 0/1: the robot's message is in this batch (0: lost by fault injection; a receiver
             keeps the message it holds from that robot, as it would for a lost one of its own)
    cls      uint8 class codes (0 S, 1 SM, 2 U)
    cost     float64, NaN for no cost;  theta_d float64 in the sender's frame, NaN unless SM
    hops     uint32;  seq int64;  request uint8 0/1
Column payloads are raw little-endian bytes, so a receiving process decodes a batch with a few numpy
views, whatever its size. The checks of agent/core/wire.py apply row by row, its bounds included (a
cost NaN or in [0, MAX_COST] and never -0.0, theta_d in [0, pi) for SM): a row that fails them (or
names a robot outside the publisher's range) is refused and counted, the others are taken.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import msgpack
import numpy as np

from agent.core.batch import SM_CODE, U_CODE, Bools, Ints, Messages
from agent.core.limits import MAX_COST
from agent.core.wire import BATCH_TAG as TAG

VERSION = 1
_COLUMNS: tuple[tuple[str, str], ...] = (
    ("ids", "<u4"), ("sent", "u1"), ("cls", "u1"), ("cost", "<f8"), ("theta", "<f8"),
    ("hops", "<u4"), ("seq", "<i8"), ("request", "u1"),
)  # fmt: skip
_pack = msgpack.Packer().pack


class BatchError(ValueError):
    """A batch that is not a batch at all (its rows are never looked at)."""


class StateBatch(NamedTuple):
    round: int
    ids: Ints  # every robot the publisher hosts
    sent: Bools  # rows whose message was sent
    msgs: Messages
    refused: int  # rows refused by the checks (taken as not sent)


def encode_batch(round_no: int, ids: Ints, sent: Bools, msgs: Messages) -> bytes:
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
    out: bytes = _pack([TAG, VERSION, int(round_no), *(c.tobytes() for c in cols)])
    return out


def decode_batch(payload: bytes, lo: int, hi: int) -> StateBatch:
    """The batch of the publisher of robots lo..hi; BatchError if it is not one."""
    try:
        fields = msgpack.unpackb(payload, raw=True)
    except Exception as exc:  # noqa: BLE001 - msgpack raises several unrelated types for garbage
        raise BatchError(f"undecodable: {type(exc).__name__}") from None
    if type(fields) is not list or len(fields) != 3 + len(_COLUMNS) or fields[0] != TAG:
        raise BatchError("not a state batch")
    if type(fields[1]) is not int or fields[1] != VERSION:  # type(): True == 1
        raise BatchError(f"version {fields[1]!r}")
    rnd = fields[2]
    if type(rnd) is not int or rnd < 0:
        raise BatchError("round")
    raw = fields[3:]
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
        return StateBatch(rnd, ids[keep], taken[keep], msgs.take(keep), refused)
    return StateBatch(rnd, ids, taken, msgs, 0)
