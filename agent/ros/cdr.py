"""The CDR of the three messages the ROS 2 sensors binding reads, decoded by hand: an agent process
stays free of rosbags (hundreds of them start at once), and tests/test_ros_sensing.py holds this
decoder against rosbags' encoder.

CDR (XCDR1, as rmw_zenoh and rosbag2 write it): a 4-byte encapsulation header (00 01 little-endian,
00 00 big-endian, then two option bytes), then the fields in order, each aligned to its own size
counted from the end of that header; a string is a uint32 length (its NUL included), the bytes and
the NUL; a sequence is a uint32 count and its elements.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass

LASER_SCAN = "sensor_msgs/msg/LaserScan"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"
UINT32_ARRAY = "std_msgs/msg/UInt32MultiArray"

# RIHS01 type hashes, as rosbags computes them from the definitions (tests/test_ros_sensing.py asks it):
# the binding's subscription tokens name them, as rmw_zenoh's do
TYPE_HASH = {
    LASER_SCAN: "RIHS01_64c191398013af96509d518dac71d5164f9382553fce5c1f8cca5be7924bd828",
    POSE_ARRAY: "RIHS01_af0cc36d190e104d546d168d6b39df04fa4b4ccecf59cb4c9ed328d3d5004aa0",
    UINT32_ARRAY: "RIHS01_6c2577c7ad3cbdcc2164a41c12f1d5ad314ea320f3fb1ee47e78019fe16bb5b0",
}

MAX_ITEMS = 1 << 16  # a sequence longer than any scan or neighbourhood is refused before allocating


class CdrError(ValueError):
    """A payload that is not a CDR message of the expected type (truncated, bad header, bad string)."""


class _Reader:
    def __init__(self, data: bytes) -> None:
        if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
            raise CdrError("not a CDR payload (encapsulation header)")
        self.order = "<" if data[1] == 1 else ">"
        self.buf = memoryview(data)[4:]
        self.pos = 0

    def _take(self, fmt: str, size: int, count: int = 1) -> tuple[object, ...]:
        self.pos += -self.pos % size
        end = self.pos + size * count
        if end > len(self.buf):
            raise CdrError("truncated")
        out = struct.unpack_from(f"{self.order}{count}{fmt}", self.buf, self.pos)
        self.pos = end
        return out

    def u32(self) -> int:
        return int(self._take("I", 4)[0])  # type: ignore[call-overload]

    def i32(self) -> int:
        return int(self._take("i", 4)[0])  # type: ignore[call-overload]

    def count(self) -> int:
        n = self.u32()
        if n > MAX_ITEMS:
            raise CdrError(f"a sequence of {n} items")
        return n

    def f32s(self, n: int) -> tuple[float, ...]:
        return self._take("f", 4, n)  # type: ignore[return-value]

    def f64s(self, n: int) -> tuple[float, ...]:
        return self._take("d", 8, n)  # type: ignore[return-value]

    def u32s(self, n: int) -> tuple[int, ...]:
        return self._take("I", 4, n)  # type: ignore[return-value]

    def string(self) -> str:
        n = self.u32()
        if n == 0 or self.pos + n > len(self.buf) or self.buf[self.pos + n - 1] != 0:
            raise CdrError("bad string")
        raw = bytes(self.buf[self.pos : self.pos + n - 1])
        self.pos += n
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise CdrError("a string that is not UTF-8") from None

    def header(self) -> tuple[int, str]:
        sec, nanosec = self.i32(), self.u32()
        return sec * 1_000_000_000 + nanosec, self.string()


@dataclass(frozen=True)
class LaserScan:
    stamp_ns: int
    frame_id: str
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    ranges: tuple[float, ...]


@dataclass(frozen=True)
class PoseArray:
    stamp_ns: int
    frame_id: str
    poses: tuple[tuple[float, ...], ...]  # each x, y, z, qx, qy, qz, qw


def laser_scan(data: bytes) -> LaserScan:
    r = _Reader(data)
    stamp, frame = r.header()
    angle_min, _angle_max, inc, _time_inc, _scan_time, range_min, range_max = r.f32s(7)
    ranges = r.f32s(r.count())
    r.f32s(r.count())  # intensities: read, so that a payload cut inside them is refused too
    return LaserScan(stamp, frame, angle_min, inc, range_min, range_max, ranges)


def pose_array(data: bytes) -> PoseArray:
    r = _Reader(data)
    stamp, frame = r.header()
    return PoseArray(stamp, frame, tuple(r.f64s(7) for _ in range(r.count())))


def uint32_array(data: bytes) -> tuple[int, ...]:
    """The data of a std_msgs/msg/UInt32MultiArray (its layout read past)."""
    r = _Reader(data)
    for _ in range(r.count()):  # MultiArrayDimension: label, size, stride
        r.string()
        r.u32s(2)
    r.u32()  # data_offset
    return r.u32s(r.count())


class _Writer:
    """Little-endian CDR, as rmw_zenoh writes it on every machine this runs on."""

    def __init__(self) -> None:
        self.buf = bytearray()

    def put(self, fmt: str, size: int, *values: float) -> None:
        self.buf += bytes(-len(self.buf) % size)
        self.buf += struct.pack(f"<{len(values)}{fmt}", *values)

    def string(self, text: str) -> None:
        raw = text.encode("utf-8") + b"\0"
        self.put("I", 4, len(raw))
        self.buf += raw

    def header(self, stamp_ns: int, frame: str) -> None:
        self.put("i", 4, stamp_ns // 1_000_000_000)
        self.put("I", 4, stamp_ns % 1_000_000_000)
        self.string(frame)

    def payload(self) -> bytes:
        return b"\x00\x01\x00\x00" + bytes(self.buf)


def encode_laser_scan(
    stamp_ns: int, frame: str, angle_min: float, increment: float, range_max: float, ranges: Sequence[float]
) -> bytes:
    """A LaserScan of these beams from angle_min, range_min 0, no intensities."""
    w = _Writer()
    w.header(stamp_ns, frame)
    angle_max = angle_min + increment * (len(ranges) - 1)
    w.put("f", 4, angle_min, angle_max, increment, 0.0, 0.0, 0.0, range_max)
    w.put("I", 4, len(ranges))
    w.put("f", 4, *ranges)
    w.put("I", 4, 0)
    return w.payload()


def encode_pose_array(stamp_ns: int, frame: str, poses: Sequence[tuple[float, ...]]) -> bytes:
    """Each pose x, y, z, qx, qy, qz, qw."""
    w = _Writer()
    w.header(stamp_ns, frame)
    w.put("I", 4, len(poses))
    for pose in poses:
        w.put("d", 8, *pose)
    return w.payload()


def encode_uint32_array(values: Sequence[int]) -> bytes:
    """A UInt32MultiArray of these values, its layout empty (one dimension, implied)."""
    w = _Writer()
    w.put("I", 4, 0, 0)  # no dimensions, data_offset 0
    w.put("I", 4, len(values))
    w.put("I", 4, *values)
    return w.payload()
