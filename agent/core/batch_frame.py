"""What every model's batches share on the wire: the frame of a packed process's round.

A batch is a msgpack array led by the tag b"SB" and its version (each model's batch_wire.py, as
agent/core/paper/batch_wire.py). A signed one ends in the process's 64-byte signature over every byte
before it, in its one encoding; its tokens are the goal's signed words for the rows' seqs. Here: the
frame's parsing, the signature's place, the tokens, and BatchError for what is not a batch at all."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import msgpack

from agent.core.wire import BATCH_TAG as TAG

SIG_BYTES = 64
# A core names its robot's neighbours (at most a few thousand ids of up to 5 bytes each): a bound on
# what one list entry may hold, so a hostile batch cannot make a receiver keep megabytes per row.
MAX_CORE = 64 + 8 * 4096  # [bytes]
SIG_FIELD = b"\xc4" + bytes([SIG_BYTES])  # msgpack bin8 header of the signature
packer = msgpack.Packer()
pack = packer.pack
Sign = Callable[[bytes], bytes]  # the signer's signature over the batch's bytes (its context added)


class BatchError(ValueError):
    """A batch that is not a batch at all (its rows are never looked at)."""


def is_sig(x: object) -> bool:
    return type(x) is bytes and len(x) == SIG_BYTES


def is_core(x: object) -> bool:
    return type(x) is bytes and 0 < len(x) <= MAX_CORE


def read_tokens(items: list[object]) -> list[tuple[int, bytes]]:
    tokens: list[tuple[int, bytes]] = []
    for t in items:
        if type(t) is not list or len(t) != 2 or type(t[0]) is not int or t[0] <= 0 or not is_sig(t[1]):
            raise BatchError("token")
        tokens.append((t[0], t[1]))
    return tokens


def signature_of(fields: list[object], payload: bytes) -> tuple[bytes, bytes]:
    """(signed bytes, signature) of a signed batch: the signature is the last field, in its one
    encoding, and signs every byte before it."""
    sig = fields[-1]
    if not is_sig(sig) or payload[-SIG_BYTES - 2 : -SIG_BYTES] != SIG_FIELD:
        raise BatchError("signature field")
    assert type(sig) is bytes
    return payload[: -SIG_BYTES - 2], sig


def fields_of(payload: bytes) -> list[Any]:
    try:
        fields = msgpack.unpackb(payload, raw=True)
    except Exception as exc:  # noqa: BLE001 - msgpack raises several unrelated types for garbage
        raise BatchError(f"undecodable: {type(exc).__name__}") from None
    if type(fields) is not list or len(fields) < 3 or fields[0] != TAG:
        raise BatchError("not a state batch")
    return fields
