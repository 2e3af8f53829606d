"""The world service's reading payloads made as columns: every robot's encode_reading from the world's
links, nearest obstacles and scans at once, without a SensorReading, a NeighborObs or a msgpack call
per robot. At 100,000 robots those were most of the service's start, and of every change after it.

A payload of agent/protocol/messages.py encode_reading is one msgpack map: its head ("v", "ep", "sv")
and its body ("nb", "ob", then "ca" and "sc" where the reading has them). The head holds the versions,
which the service chooses; the body is the reading, so a robot's reading changed exactly when its body's
bytes did. A Body is (v, fields, bytes): the message version (a scan's reading is v3), how many fields
the body has and their bytes, each key and value as msgpack writes them.

encode_reading of the world's own readings (World.sense_all) stays the specification:
tests/test_reading_payloads.py requires the same bytes robot by robot (scans, doors, the carried object,
max_neighbours, removed and added robots). The few robots near a carried object get their notice from
the world's own code (World._tell_carried) and their body from encode_reading itself.
"""

from __future__ import annotations

from typing import NamedTuple

import msgpack
import numpy as np
import numpy.typing as npt

from agent.core.types import NeighborObs, SensorReading
from agent.protocol.messages import READING_VERSION, SCAN_READING_VERSION, encode_reading
from sim_world.carried_view import near
from sim_world.world import World, _obstacle_bearing, _relative

U8 = npt.NDArray[np.uint8]
Ints = npt.NDArray[np.int64]

_NB, _OB, _SC = b"\xa2nb", b"\xa2ob", b"\xa2sc"  # the body's keys as msgpack fixstr
_HEAD = 12  # bytes of encode_reading's head at version 0, epoch 0: map, "v" v, "ep" 0, "sv" 0


class Body(NamedTuple):
    v: int  # the payload's message version
    fields: int  # the body's map entries
    data: bytes  # their keys and values


def payload(body: Body, version: int, epoch: int) -> bytes:
    """encode_reading's payload of a reading whose body is `body`, at world version `version`."""
    head: bytes = msgpack.packb({"v": body.v, "ep": epoch, "sv": version})
    return bytes((0x80 | (3 + body.fields),)) + head[1:] + body.data


def body_of(reading: SensorReading) -> Body:
    """A reading's body, cut from encode_reading's own payload (the scalar way, for a few robots)."""
    p = encode_reading(reading, 0, 0)
    return Body(p[3], (p[0] & 0x0F) - 3, p[_HEAD:])


def bodies(world: World) -> dict[int, Body]:
    """Every live robot's body, by id ascending, as World.sense_all's readings would encode."""
    links = world.links()
    ids, poses, src, dst, d_min, p_near = (
        links.ids, links.poses, links.src, links.dst, links.d_min, links.p_near
    )  # fmt: skip
    n = len(ids)
    if n == 0:
        return {}
    rng, bearing, rel = _relative(poses[src], poses[dst])
    records, ends = _neighbour_records(ids[dst], rng, bearing, rel)
    bounds = np.searchsorted(src, np.arange(n + 1))
    at = np.concatenate([[0], ends])[bounds].tolist()  # byte offsets of each robot's records
    counts = np.diff(bounds).tolist()
    ob = _floats_after(_OB + b"\x92", np.stack([d_min, _obstacle_bearing(poses, d_min, p_near)], axis=1))
    scans: list[bytes] | None = None
    noisy = None
    if world.scan is not None:
        _true, noisy = world._scans(ids, poses, d_min)
        spec = world.scan
        scan_head = _SC + b"\x93" + msgpack.packb(spec.max_range) + msgpack.packb(spec.noise)
        beams = np.ascontiguousarray(noisy, dtype="<f8")
        width = beams.shape[1] * 8
        scans = [scan_head + _bin_header(width) + row for row in _rows(beams.view(np.uint8), width)]
    ob_rows = _rows(ob, ob.shape[1])
    v, fields = (READING_VERSION, 2) if scans is None else (SCAN_READING_VERSION, 3)
    id_list = ids.tolist()
    out: dict[int, Body] = {}
    for k, rid in enumerate(id_list):
        c = counts[k]
        nb = _NB + (bytes((0x90 | c,)) if c < 16 else _array_header(c)) + records[at[k] : at[k + 1]]
        data = nb + ob_rows[k] + (scans[k] if scans is not None else b"")
        out[rid] = Body(v, fields, data)
    carried = world.carried
    if carried is not None:
        close = np.flatnonzero(near(carried, poses[:, :2], world.comm_range))
        if len(close):
            told = _carried_readings(world, close, noisy)
            for rid, reading in told.items():
                out[rid] = body_of(reading)
    return out


def _carried_readings(
    world: World, close: Ints, noisy: npt.NDArray[np.float64] | None
) -> dict[int, SensorReading]:
    """The readings of the robots near the carried object, as World._compute_all makes them."""
    links = world.links()
    ids, poses = links.ids, links.poses
    bounds = np.searchsorted(links.src, np.arange(len(ids) + 1))
    ob_bearing = _obstacle_bearing(poses, links.d_min, links.p_near)
    readings: dict[int, SensorReading] = {}
    for i in close.tolist():
        lo, hi = int(bounds[i]), int(bounds[i + 1])
        src, dst = links.src[lo:hi], links.dst[lo:hi]
        rng, bearing, rel = _relative(poses[src], poses[dst])
        obs = tuple(map(NeighborObs, ids[dst].tolist(), rng.tolist(), bearing.tolist(), rel.tolist()))
        reading = SensorReading(
            neighbors=obs, obstacle_range=float(links.d_min[i]), obstacle_bearing=float(ob_bearing[i])
        )
        if noisy is not None:
            reading = world._with_scan(reading, tuple(noisy[i].tolist()))
        readings[int(ids[i])] = reading
    world._tell_carried(ids, poses, readings)
    return readings


# The id's bytes after its tag byte, picked from its 4 big-endian bytes, by size class (fixint, uint8,
# uint16, uint32): a class uses the first 0, 1, 2 or 4 of them.
_ID_BYTES = np.array([[3, 3, 3, 3], [3, 3, 3, 3], [2, 3, 3, 3], [0, 1, 2, 3]])
_ID_TAG = np.array([0, 0xCC, 0xCD, 0xCE], dtype=np.uint8)
_ID_LEN = np.array([1, 2, 3, 5])  # the tag and the bytes


def _neighbour_records(
    nb_ids: Ints, rng: npt.NDArray[np.float64], bearing: npt.NDArray[np.float64], rel: npt.NDArray[np.float64]
) -> tuple[bytes, Ints]:
    """Every link's [id, range, bearing, rel_heading] as msgpack writes it (a fixarray of 4: the id as
    the shortest unsigned int, three float64), end to end; and where each record ends. Each record is
    a row of the widest record's 33 bytes, the id's unused bytes masked out."""
    m = len(nb_ids)
    size = np.searchsorted(np.array([128, 256, 65536]), nb_ids, side="right")  # the id's size class
    table = np.empty((m, 33), dtype=np.uint8)
    table[:, 0] = 0x94
    table[:, 1] = np.where(size == 0, nb_ids & 0x7F, _ID_TAG[size])
    be = nb_ids.astype(">u4").view(np.uint8).reshape(m, 4)
    table[:, 2:6] = np.take_along_axis(be, _ID_BYTES[size], axis=1)
    floats = table[:, 6:].reshape(m, 3, 9)
    floats[:, :, 0] = 0xCB
    floats[:, :, 1:] = np.stack([rng, bearing, rel], axis=1).astype(">f8").view(np.uint8).reshape(m, 3, 8)
    keep = np.ones((m, 33), dtype=bool)
    keep[:, 1:6] = np.arange(5) < _ID_LEN[size][:, None]
    return table[keep].tobytes(), np.cumsum(28 + _ID_LEN[size])


def _floats_after(prefix: bytes, values: npt.NDArray[np.float64]) -> U8:
    """Rows of `prefix` then each value of the row as msgpack float64."""
    n, k = values.shape
    out = np.empty((n, len(prefix) + 9 * k), dtype=np.uint8)
    out[:, : len(prefix)] = np.frombuffer(prefix, dtype=np.uint8)
    be = values.astype(">f8").view(np.uint8).reshape(n, k, 8)
    for j in range(k):
        at = len(prefix) + 9 * j
        out[:, at] = 0xCB
        out[:, at + 1 : at + 9] = be[:, j, :]
    return out


def _rows(table: U8, width: int) -> list[bytes]:
    data = np.ascontiguousarray(table).tobytes()
    return [data[i : i + width] for i in range(0, len(data), width)]


def _array_header(n: int) -> bytes:
    return b"\xdc" + n.to_bytes(2, "big") if n < 65536 else b"\xdd" + n.to_bytes(4, "big")


def _bin_header(n: int) -> bytes:
    if n < 256:
        return b"\xc4" + bytes((n,))
    return b"\xc5" + n.to_bytes(2, "big") if n < 65536 else b"\xc6" + n.to_bytes(4, "big")
