"""What every model's messages share on the wire: WireError, the short counters and how they
unwrap (serial-number arithmetic, RFC 1982), and the tag that tells a packed process's batch.

A model's message is its own (its wire.py, as agent/core/paper/wire.py); its round and seq
go as ROUND_BITS and SEQ_BITS counters, read back near the receiver's own with unwrap."""

from __future__ import annotations

ROUND_BITS, SEQ_BITS, HOPS_BITS = 7, 8, 12
BATCH_TAG = b"SB"  # first field of a packed process's columnar batch (agent/core/paper/batch_wire.py)


def is_state_batch(payload: bytes) -> bool:
    """Is this a columnar batch (not the older [id, payload, ...] one)? Told here, without numpy,
    for the one-robot processes that hear packed neighbours."""
    return payload[1:5] == b"\xc4\x02" + BATCH_TAG  # after the array header: bin8 of two bytes, the tag


class WireError(ValueError):
    """A neighbour's message that is not a valid state message. `reason` is a short counter name."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


def unwrap(value: int, near: int, bits: int) -> int:
    """The full counter congruent to `value` (mod 2**bits) nearest to `near`, ties read as behind."""
    mod = 1 << bits
    diff = (value - near) % mod
    if diff >= mod // 2:
        diff -= mod
    return near + diff
