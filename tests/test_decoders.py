"""The decoders refuse every malformed or out-of-range value, and take every value the system produces.

Each refused case is one row: the state message (agent/core/paper/wire.py) and the swept model's
(agent/core/swept/wire.py) and its report, the columnar batch
(agent/core/paper/batch_wire.py), the mission and the reading (agent/protocol/messages.py). The bounds come from
agent/core/limits.py, which the scenario format shares.
"""

from __future__ import annotations

import math
import struct
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from agent.core.batch_frame import BatchError
from agent.core.limits import (
    MAX_BEAMS,
    MAX_COST,
    MAX_COST_FACTOR,
    MAX_DISTANCE,
    MAX_PATH_COST,
    MAX_ROBOTS,
)
from agent.core.paper.batch_wire import decode_batch, encode_batch
from agent.core.paper.columns import Messages
from agent.core.paper.node import BellmanFordNode
from agent.core.paper.wire import decode, encode
from agent.core.swept import wire as swept_wire
from agent.core.swept.node import SweptMessage, SweptReport
from agent.core.swept.place import BINS, wire_scan
from agent.core.swept.report import SWEPT_REPORTS
from agent.core.types import CostParams, Metric, Mission, ObjectSpec, SafetyClass, StateMessage
from agent.core.wire import BATCH_TAG, WireError
from agent.protocol.messages import (
    MessageError,
    decode_mission,
    decode_reading,
    encode_mission,
    encode_reading,
    pack,
)
from agent.protocol.reports import Stats, decode_report, encode_report
from sim_world.scenario import load_scenario, shipped_scenarios
from sim_world.world import World

S, SM, U = SafetyClass.S, SafetyClass.SM, SafetyClass.U
HEAD = 1 << 30  # version 1, class S, round 0, seq 0, hops 0
SM_HEAD = HEAD | 1 << 28
BELOW_PI = math.nextafter(math.pi, 0.0)


# --- the state message ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (None, "types"),
        (5, "types"),  # bytes(5) would be five zero bytes, bytes(10**9) a gigabyte
        ("a str", "types"),
        ([HEAD, 1.0, None], "types"),
        (msgpack.packb([HEAD, -0.0, None]), "negative_cost"),
        (msgpack.packb([HEAD, -1e-300, None]), "negative_cost"),
        (msgpack.packb([HEAD, -math.inf, None]), "nan"),
        (msgpack.packb([HEAD, math.inf, None]), "nan"),
        (msgpack.packb([HEAD, 1e308, None]), "range"),
        (msgpack.packb([HEAD, math.nextafter(MAX_COST, math.inf), None]), "range"),
        (msgpack.packb([SM_HEAD, 1.0, -1e-9]), "range"),
        (msgpack.packb([SM_HEAD, 1.0, math.pi]), "range"),
        (msgpack.packb([SM_HEAD, 1.0, 4.0]), "range"),
        (msgpack.packb([SM_HEAD, 1.0, -math.inf]), "nan"),
        (msgpack.packb([SM_HEAD, 1.0, math.nan]), "nan"),
        (msgpack.packb([SM_HEAD, None, 7.0]), "range"),  # no route, but still a theta_d
        (msgpack.packb([HEAD, True, None]), "types"),
    ],
)
def test_a_bad_state_message_is_a_wire_error(payload: Any, reason: str) -> None:
    with pytest.raises(WireError) as info:
        decode(payload)
    assert info.value.reason == reason


@pytest.mark.parametrize(
    ("cost", "theta"),
    [(0.0, 0.0), (MAX_COST, BELOW_PI), (5e-324, -0.0), (MAX_PATH_COST, 1.0), (None, 0.5)],
)
def test_the_bounds_themselves_decode(cost: float | None, theta: float) -> None:
    msg = StateMessage(3, SM, cost, theta, 7, 2, False)
    assert decode(encode(msg)) == msg


@pytest.mark.parametrize("wrap", [bytearray, memoryview])
def test_a_bytes_like_payload_decodes(wrap: Any) -> None:
    msg = StateMessage(1, S, 2.5, None, 1, 0, True)
    assert decode(wrap(encode(msg))) == msg


def _messages() -> st.SearchStrategy[StateMessage]:
    """Every state message a robot may send: the costs a node computes, theta_d of geometry.mod_pi."""

    def build(rnd: int, cls: SafetyClass, cost: float | None, theta: float, hops: int, seq: int, r: bool):
        return StateMessage(rnd, cls, None if cls is U else cost, theta if cls is SM else None, hops, seq, r)

    return st.builds(
        build,
        st.integers(0, 10**6),
        st.sampled_from([S, SM, U]),
        st.one_of(st.none(), st.floats(0.0, MAX_COST)),
        st.floats(0.0, math.pi, exclude_max=True),
        st.integers(0, 4095),
        st.integers(0, 10**6),
        st.booleans(),
    )


@given(_messages())
def test_every_message_a_robot_sends_decodes(msg: StateMessage) -> None:
    assert decode(encode(msg), msg.round, msg.seq) == msg


# --- the columnar batch -----------------------------------------------------------------------------------


def _batch_of(msgs: list[StateMessage], round_no: int = 4) -> bytes:
    cols, _ = Messages.of(msgs)
    ids = np.arange(10, 10 + len(msgs))
    return encode_batch(round_no, ids, np.ones(len(msgs), bool), cols)


def _raw_row(cls: int, cost: float, theta: float) -> bytes:
    """A one-row batch with these columns as they are (encode_batch takes Messages as given)."""
    cols = Messages(
        np.array([cls], np.int8),
        np.array([cost]),
        np.array([theta]),
        np.zeros(1, np.int64),
        np.zeros(1, np.int64),
        np.zeros(1, bool),
    )
    return encode_batch(4, np.array([10]), np.ones(1, bool), cols)


@pytest.mark.parametrize(
    ("cls", "cost", "theta"),
    [
        (0, -0.0, math.nan),
        (0, -1.0, math.nan),
        (0, math.inf, math.nan),
        (0, -math.inf, math.nan),
        (0, 1e308, math.nan),
        (0, math.nextafter(MAX_COST, math.inf), math.nan),
        (1, 1.0, -1e-9),
        (1, 1.0, math.pi),
        (1, 1.0, 4.0),
        (1, 1.0, math.inf),
        (1, 1.0, math.nan),  # SM without theta_d
        (0, 1.0, 0.5),  # S with theta_d
        (2, 1.0, math.nan),  # U with a cost
        (3, 1.0, math.nan),  # no such class
    ],
)
def test_a_bad_batch_row_is_refused_and_counted(cls: int, cost: float, theta: float) -> None:
    batch = decode_batch(_raw_row(cls, cost, theta), 10, 10)
    assert batch.refused == 1 and len(batch.ids) == 0


@pytest.mark.parametrize(
    "fields",
    [
        [BATCH_TAG, True, 4, *[b""] * 8],  # True == 1, but it is not the version
        [BATCH_TAG, 1, -1, *[b""] * 8],
        [BATCH_TAG, 1, True, *[b""] * 8],
        [BATCH_TAG, 1, 4, *[b""] * 7],
        [BATCH_TAG, 1, 4, b"\0\0\0", *[b""] * 7],
    ],
)
def test_a_batch_that_is_not_one_is_a_batch_error(fields: list[Any]) -> None:
    with pytest.raises(BatchError):
        decode_batch(msgpack.packb(fields), 0, 100)


@given(st.floats(allow_nan=True), st.floats(allow_nan=True), st.sampled_from([S, SM]))
def test_a_batch_row_is_refused_exactly_when_its_message_would_be(
    cost: float, theta: float, cls: SafetyClass
):
    """One bound, two decoders: the scalar checks of wire.py and the columns of batch_wire.py agree."""
    code = 0 if cls is S else 1
    wire_theta = theta if cls is SM else None
    try:
        decode(msgpack.packb([HEAD | code << 28, cost, wire_theta]))
        scalar_ok = True
    except WireError:
        scalar_ok = False
    batch = decode_batch(_raw_row(code, cost, theta if cls is SM else math.nan), 10, 10)
    assert (batch.refused == 0) == scalar_ok or math.isnan(cost)  # NaN is "no cost" in a column


@given(st.lists(_messages(), min_size=1, max_size=20))
def test_every_batch_a_process_sends_decodes(msgs: list[StateMessage]) -> None:
    batch = decode_batch(_batch_of(msgs), 10, 10 + len(msgs) - 1)
    assert batch.refused == 0
    back = [
        StateMessage(
            4,
            [S, SM, U][int(batch.msgs.cls[k])],
            None if math.isnan(batch.msgs.cost[k]) else float(batch.msgs.cost[k]),
            None if math.isnan(batch.msgs.theta[k]) else float(batch.msgs.theta[k]),
            int(batch.msgs.hops[k]),
            int(batch.msgs.seq[k]),
            bool(batch.msgs.request[k]),
        )
        for k in range(len(msgs))
    ]
    assert back == [m._replace(round=4) for m in msgs]


# --- the swept model's state message ---------------------------------------------------------------------


SCAN = wire_scan([0.5 + 0.01 * k for k in range(90)])
SWEPT = SweptMessage(9, (None, 0.0) + (2.5,) * (BINS - 2), (0, 0) + (3,) * (BINS - 2), 4, False, SCAN)


def _swept_fields(**changes: Any) -> list[Any]:
    """The five fields of SWEPT's payload, some replaced (by name) with raw values."""
    fields = dict(
        zip(
            ("tag", "version", "control", "routes", "scan"),
            msgpack.unpackb(swept_wire.encode(SWEPT), raw=True),
            strict=True,
        )
    )
    fields.update(changes)
    return list(fields.values())


def _routes(index: list[int], *entries: tuple[float, int]) -> bytes:
    """A routes field: the bins' 4-bit indices (the rest 0), then the table's (cost, hops) (hops
    below 128: one byte)."""
    index = index + [0] * (BINS - len(index))
    halves = bytes(lo | hi << 4 for lo, hi in zip(index[0::2], index[1::2], strict=True))
    return halves + b"".join(struct.pack("<dB", c, h) for c, h in entries)


def _bad_cost(bits: int) -> bytes:
    return _routes([0] * BINS) + struct.pack("<QB", bits, 1)


def _hops(raw: bytes) -> bytes:
    """Routes of one entry (cost 1.0) whose hop count is these bytes."""
    return _routes([0] * BINS) + struct.pack("<d", 1.0) + raw


def _scan(*halves: int) -> bytes:
    """A scan field of these 4-bit halves (the low half of a byte first; an odd count padded)."""
    h = [*halves, *([0xF] if len(halves) % 2 else [])]
    return bytes(lo | hi << 4 for lo, hi in zip(h[0::2], h[1::2], strict=True))


def _varint3(z: int) -> list[int]:
    """z as the scan's varint of 3-bit halves."""
    out = []
    while z >= 8:
        out.append(z & 7 | 8)
        z >>= 3
    return [*out, z]


F = swept_wire.NO_ROUTE


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (None, "types"),
        ("a str", "types"),
        (b"", "undecodable"),
        (swept_wire.encode(SWEPT)[:-1], "undecodable"),  # truncated
        (swept_wire.encode(SWEPT)[:40], "undecodable"),
        (msgpack.packb([HEAD, 1.0, None]), "shape"),  # the paper model's message
        (msgpack.packb(_swept_fields()[:4]), "shape"),
        (msgpack.packb([*_swept_fields(), b""]), "shape"),
        (msgpack.packb(_swept_fields(tag=b"SB")), "shape"),
        (msgpack.packb(_swept_fields(version=1)), "version"),  # every bin's float64 cost, float32 beams
        (msgpack.packb(_swept_fields(version=2)), "version"),  # uint16 hops, a varint a beam
        (msgpack.packb(_swept_fields(version=4)), "version"),
        (msgpack.packb(_swept_fields(version=0)), "version"),
        (msgpack.packb(_swept_fields(version=True)), "version"),
        (msgpack.packb(_swept_fields(control=-1)), "types"),
        (msgpack.packb(_swept_fields(control=1 << 16)), "types"),
        (msgpack.packb(_swept_fields(control=1.0)), "types"),
        (msgpack.packb(_swept_fields(routes=b"\xff" * 5)), "shape"),  # not every bin's index
        (msgpack.packb(_swept_fields(routes=_routes([0] * BINS, (1.0, 1))[:-1])), "shape"),
        (msgpack.packb(_swept_fields(routes=_routes([0] * BINS, *((k, 1) for k in range(13))))), "types"),
        (msgpack.packb(_swept_fields(routes=_routes([0] * BINS, *((k, 1) for k in range(16))))), "shape"),
        (msgpack.packb(_swept_fields(routes=_hops(b"\x81"))), "shape"),  # a hop count cut short
        (msgpack.packb(_swept_fields(routes=_hops(b"\x81\x00"))), "types"),  # overlong
        (msgpack.packb(_swept_fields(routes=_hops(b"\x80\x80\x04"))), "range"),  # 65536
        (msgpack.packb(_swept_fields(routes=_hops(b"\x80\x80\x80\x01"))), "range"),
        (msgpack.packb(_swept_fields(routes=_hops(b"\x01\x01"))), "shape"),  # an entry cut short
        (msgpack.packb(_swept_fields(routes=[1.0] * 2)), "types"),
        (msgpack.packb(_swept_fields(routes=[1.0] * BINS)), "undecodable"),  # no long arrays at all
        (msgpack.packb(_swept_fields(routes=_routes([F] * BINS, (1.0, 1)))), "types"),  # nobody's entry
        (msgpack.packb(_swept_fields(routes=_routes([0, 2, 1], (1.0, 1), (2.0, 1), (3.0, 1)))), "types"),
        (msgpack.packb(_swept_fields(routes=_routes([1, 0], (1.0, 1), (2.0, 1)))), "types"),  # out of order
        (msgpack.packb(_swept_fields(routes=_routes([0, 1], (1.0, 1)))), "types"),  # past the table
        (msgpack.packb(_swept_fields(routes=_routes([0, 12], (1.0, 1)))), "types"),
        (msgpack.packb(_swept_fields(routes=_routes([0, 1], (1.0, 1), (1.0, 1)))), "types"),  # one twice
        (msgpack.packb(_swept_fields(routes=_routes([0], (-0.0, 1)))), "negative_cost"),
        (msgpack.packb(_swept_fields(routes=_routes([0], (-1.0, 1)))), "negative_cost"),
        (msgpack.packb(_swept_fields(routes=_routes([0], (math.inf, 1)))), "nan"),
        (msgpack.packb(_swept_fields(routes=_routes([0], (-math.inf, 1)))), "nan"),
        (msgpack.packb(_swept_fields(routes=_routes([0], (3e38, 1)))), "range"),
        (msgpack.packb(_swept_fields(routes=_bad_cost(0x7FF8000000000000))), "nan"),  # NaN: no route is F
        (msgpack.packb(_swept_fields(routes=_bad_cost(0xFFF8000000000000))), "nan"),
        (msgpack.packb(_swept_fields(scan=b"")), "shape"),  # a swept robot always has a scan
        (msgpack.packb(_swept_fields(scan=_scan(0xF, 8))), "shape"),  # cut short
        (msgpack.packb(_swept_fields(scan=_scan(2, 8))), "shape"),
        (msgpack.packb(_swept_fields(scan=_scan(0xF))), "shape"),  # nothing but the padding
        (msgpack.packb(_swept_fields(scan=b"\xff")), "shape"),  # a padding byte
        (msgpack.packb(_swept_fields(scan=_scan(0))), "shape"),  # a run without its length
        (msgpack.packb(_swept_fields(scan=_scan(8, 0))), "types"),  # overlong: 0 in two halves
        (msgpack.packb(_swept_fields(scan=_scan(2, 8, 0))), "types"),
        (msgpack.packb(_swept_fields(scan=_scan(2, 0, 1, 0, 1))), "types"),  # a run after a run
        (msgpack.packb(_swept_fields(scan=_scan(*[8] * 6, 1))), "range"),  # longer than a beam's
        (msgpack.packb(_swept_fields(scan=_scan(1))), "range"),  # -1 mm
        (msgpack.packb(_swept_fields(scan=_scan(4, 5))), "range"),  # 2 mm, then 3 mm less
        (msgpack.packb(_swept_fields(scan=_scan(*_varint3(2 * 65536)))), "range"),  # 65536 mm
        (msgpack.packb(_swept_fields(scan=_scan(0, *_varint3(MAX_BEAMS)))), "shape"),  # a run too long
        (msgpack.packb(_swept_fields(scan=_scan(0, *_varint3(MAX_BEAMS - 2), 2, 1))), "shape"),
        (msgpack.packb(_swept_fields(scan=b"\x00" * (3 * MAX_BEAMS + 128))), "oversize"),
        (msgpack.packb(_swept_fields(scan=[1.0])), "types"),
    ],
)
def test_a_bad_swept_message_is_a_wire_error(payload: Any, reason: str) -> None:
    with pytest.raises(WireError) as info:
        swept_wire.decode(payload)
    assert info.value.reason == reason


def test_the_swept_bounds_themselves_decode() -> None:
    msg = SWEPT._replace(
        costs=(0.0, MAX_COST, 5e-324) + (None,) * (BINS - 3),
        hops=(0, swept_wire.MAX_HOPS, 1) + (0,) * (BINS - 3),
        scan=wire_scan((0.0, 65.535, 1.0, 0.0) * (MAX_BEAMS // 4)),  # each difference the largest
        request=True,
    )
    payload = swept_wire.encode(msg)
    assert swept_wire.decode(payload, msg.round, msg.seq) == msg
    every_cost = SWEPT._replace(costs=tuple(1.0 + k for k in range(BINS)), hops=(7,) * BINS)
    assert swept_wire.decode(swept_wire.encode(every_cost), 9, 4) == every_cost
    assert len(payload) <= swept_wire.MAX_PAYLOAD


def test_a_route_is_sent_once_for_the_bins_that_share_it_and_hops_saturate() -> None:
    one = swept_wire.encode(SWEPT._replace(costs=(2.5,) * BINS, hops=(3,) * BINS))
    two = swept_wire.encode(SWEPT._replace(costs=(2.5,) * BINS, hops=(3,) * (BINS - 1) + (4,)))
    assert len(two) == len(one) + 9  # one more (cost, hops) entry: float64, a byte
    huge = SWEPT._replace(hops=(0, 0) + (10**6,) * (BINS - 2))
    assert swept_wire.decode(swept_wire.encode(huge), 9, 4).hops[2:] == (swept_wire.MAX_HOPS,) * (BINS - 2)


def test_a_swept_message_of_90_beams_along_a_wall_is_38_bytes() -> None:
    # header 9; routes 2 + 6 + 2 entries of 9; the beams 2 of header, the first (500 mm: 4 halves),
    # the second (10 mm on: 2), the other 88 as predicted (their run: 1 and 3 halves), 5 bytes
    assert len(swept_wire.encode(SWEPT)) == 9 + 26 + 2 + 5


def test_a_swept_message_refuses_beams_that_are_not_the_wires() -> None:
    with pytest.raises(ValueError, match="wire_scan"):
        swept_wire.encode(SWEPT._replace(scan=(0.5004,)))


# the edges of a beam: 0, the scan's range (of the shipped scenarios too), past what 16 bits carry, inf
_EDGE_BEAMS = (0.0, 0.0004, 0.0005, 1.3022050238058398, 2.347213595499958, 65.535, 65.5355, 100.0, math.inf)


def _swept_messages() -> st.SearchStrategy[SweptMessage]:
    """Every swept message a robot may send: costs a node computes (bins sharing one or not), hops,
    wire_scan beams, the edge ones among them."""
    cost = st.one_of(st.none(), st.sampled_from([0.0, 2.5, MAX_COST]), st.floats(0.0, MAX_COST))
    beam = st.one_of(st.sampled_from(_EDGE_BEAMS), st.floats(0.0, 1e3))
    return st.builds(
        lambda rnd, costs, hops, seq, request, scan: SweptMessage(
            rnd,
            tuple(costs),
            tuple(0 if c is None else h for c, h in zip(costs, hops, strict=True)),
            seq,
            request,
            wire_scan(scan),
        ),
        st.integers(0, 10**6),
        st.lists(cost, min_size=BINS, max_size=BINS),
        st.lists(st.sampled_from([0, 1, 2, swept_wire.MAX_HOPS]), min_size=BINS, max_size=BINS),
        st.integers(0, 10**6),
        st.booleans(),
        st.one_of(st.lists(beam, min_size=1, max_size=MAX_BEAMS), _walls()),
    )


def _walls() -> st.SearchStrategy[list[float]]:
    """Beams [m] as walls give them: ramps of a few millimetres a beam, runs, jumps (the scan's
    predictions and runs of zeros)."""
    piece = st.tuples(st.integers(0, 65_535), st.integers(-400, 400), st.integers(1, 200))
    return st.lists(piece, min_size=1, max_size=12).map(
        lambda ps: [min(max(v + d * k, 0), 65_535) / 1000.0 for v, d, n in ps for k in range(n)][:MAX_BEAMS]
    )


@given(_swept_messages())
def test_every_swept_message_a_robot_sends_decodes_to_itself(msg: SweptMessage) -> None:
    assert swept_wire.decode(swept_wire.encode(msg), msg.round, msg.seq) == msg


def test_a_beam_at_the_edges_goes_as_the_wire_rounds_it() -> None:
    got = swept_wire.decode(swept_wire.encode(SWEPT._replace(scan=wire_scan(_EDGE_BEAMS))), 9, 4).scan
    mm = (0, 0, 0, 1302, 2347, 65535, 65535, 65535, 65535)  # 0.5 mm rounds to even
    assert got == tuple(float(np.float32(k / 1000)) for k in mm)
    assert wire_scan(()) == () and swept_wire.encode(SWEPT._replace(scan=())) != b""


# --- the swept model's report ------------------------------------------------------------------------------

REPORT_STATS = Stats(41, 2, 0, 480, 9000, 1, 3, 1, 0, 2, 0, 1, 12.5, None)
SWEPT_REPORT = SweptReport(
    7,
    40,
    SM,
    0.73,
    1.25,
    (None, 3.5, 2.25) + (None,) * (BINS - 3),
    (None, (3, 4), (8, 0)) + (None,) * (BINS - 3),
    (None, 4, 3) + (None,) * (BINS - 3),
    (3, 8),
)


def _swept_report(**node: Any) -> bytes:
    """SWEPT_REPORT's full report with some node fields replaced by raw values."""
    fields = dict(zip(SweptReport._fields, SWEPT_REPORT, strict=True)) | node
    head = (SWEPT_REPORTS.version, 7, 40, 30, 2, REPORT_STATS)
    part = [fields[f] for f in ("cls", "gamma", "theta_d", "costs", "next", "hops", "neighbors")]
    return msgpack.packb([*head, *part], use_bin_type=True)


def test_a_swept_report_round_trips_with_its_best_bin_as_the_node() -> None:
    payload = encode_report(SWEPT_REPORT, changed=30, sense_version=2, stats=REPORT_STATS)
    assert payload == _swept_report()
    rep = decode_report(payload, 7)
    assert rep is not None and rep.plan == SWEPT_REPORT
    assert rep.node == SWEPT_REPORT.node_report()
    assert (rep.node.cost, rep.node.next_hop, rep.node.hops) == (2.25, 8, 3)
    short = encode_report(
        SWEPT_REPORT._replace(round=44), changed=30, sense_version=2, stats=REPORT_STATS, base=40
    )
    again = decode_report(short, 7, rep)
    assert again is not None and again.round == 44 and again.plan == SWEPT_REPORT


def test_a_short_report_applies_only_to_a_full_one_of_its_model() -> None:
    paper = decode_report(
        encode_report(SWEPT_REPORT.node_report(), changed=30, sense_version=2, stats=REPORT_STATS), 7
    )
    short = encode_report(
        SWEPT_REPORT._replace(round=44), changed=30, sense_version=2, stats=REPORT_STATS, base=40
    )
    assert paper is not None and paper.plan is None and decode_report(short, 7, paper) is None


@pytest.mark.parametrize(
    "node",
    [
        {"costs": (1.0,) * (BINS - 1)},
        {"costs": [1.0] * BINS},
        {"costs": (math.nan,) + (None,) * (BINS - 1)},
        {"costs": (-1.0,) + (None,) * (BINS - 1)},
        {"costs": (True,) + (None,) * (BINS - 1)},
        {"next": ((3, 4),) + (None,) * (BINS - 1)},  # a next hop on a bin without a cost
        {"hops": (None,) * BINS},  # a cost without hops
        {"hops": (None, -1, 3) + (None,) * (BINS - 3)},
        {"next": (None, (3, BINS), (8, 0)) + (None,) * (BINS - 3)},
        {"next": (None, (3,), (8, 0)) + (None,) * (BINS - 3)},
        {"next": (None, (-3, 1), (8, 0)) + (None,) * (BINS - 3)},
        {"next": (None, (MAX_ROBOTS, 1), (8, 0)) + (None,) * (BINS - 3)},
        {"cls": "X"},
        {"gamma": math.inf},
        {"theta_d": "1"},
        {"neighbors": (3, -8)},
    ],
)
def test_a_bad_swept_report_is_a_message_error(node: dict[str, Any]) -> None:
    with pytest.raises(MessageError):
        decode_report(_swept_report(**node), 7)


# --- the mission ------------------------------------------------------------------------------------------


def _mission(**changes: Any) -> bytes:
    m: dict[str, Any] = {
        "v": 1,
        "object": {"length": 0.8, "width": 0.4},
        "cost": {"alpha": 2.0, "force": 1.0, "torque": 0.5, "metric": "euclidean"},
        "goal": 3,
    }
    for dotted, value in changes.items():
        section, _, field = dotted.partition("__")
        if field:
            m[section][field] = value
        else:
            m[section] = value
    return pack(m)


@pytest.mark.parametrize(
    ("payload", "expected"),
    [
        (_mission(cost__force=-1.0), "mission: cost.force: expected a number >= 0"),
        (_mission(cost__alpha=-0.5), "mission: cost.alpha: expected a number >= 0"),
        (_mission(cost__torque=-1), "mission: cost.torque: expected a number >= 0"),
        (_mission(cost__force=math.inf), "mission: cost.force: expected a finite number"),
        (_mission(cost__alpha=math.nan), "mission: cost.alpha: expected a finite number"),
        (_mission(cost__torque=-math.inf), "mission: cost.torque: expected a finite number"),
        (_mission(cost__force=1e308), "mission: cost.force: expected a number at most 1e+06"),
        (_mission(cost__alpha=MAX_COST_FACTOR * 2), "mission: cost.alpha: expected a number at most 1e+06"),
        (_mission(cost__torque=1e7), "mission: cost.torque: expected a number at most 1e+06"),
        (_mission(cost__alpha=True), "mission: cost.alpha: expected a number"),
        (_mission(cost__force="1"), "mission: cost.force: expected a number"),
        (_mission(cost__metric="manhattan"), "mission: cost.metric: expected one of"),
        (_mission(cost__metric=3), "mission: cost.metric: expected one of"),
        (
            _mission(object__length=0.0, object__width=0.0),
            "mission: object.length: expected a positive number",
        ),
        (_mission(object__width=-0.4), "mission: object.width: expected a positive number"),
        (_mission(object__width=0), "mission: object.width: expected a positive number"),
        (_mission(object__length=math.inf), "mission: object.length: expected a finite number"),
        (_mission(object__length=1e8), "mission: object.length: expected a number at most 1e+07"),
        (_mission(object__width=None), "mission: object.width: expected a number"),
        (_mission(object__length=0.3), "mission: object: expected length >= width"),
        (_mission(object=[0.8, 0.4]), "mission: object is not a map"),
        (_mission(cost=None), "mission: cost is not a map"),
        (_mission(goal=-1), "goal: not a robot id 0..99999"),
        (_mission(goal=MAX_ROBOTS), "goal: not a robot id 0..99999"),
        (_mission(goal=2**64 - 1), "goal: not a robot id 0..99999"),
        (_mission(goal=True), "goal: not an integer"),
        (_mission(goal=3.0), "goal: not an integer"),
        (pack({"v": 1, "object": {"length": 0.8, "width": 0.4}, "cost": {}}), "mission: KeyError('goal')"),
        (pack({"v": 2, "object": {}, "cost": {}, "goal": 0}), "mission: unknown version 2"),
        (pack({"v": True, "object": {}, "cost": {}, "goal": 0}), "mission: unknown version True"),
        (b"\xc1", "mission: undecodable"),
        (pack([1, 2]), "mission: not a map"),
    ],
)
def test_a_bad_mission_is_a_message_error_naming_its_field(payload: bytes, expected: str) -> None:
    with pytest.raises(MessageError) as info:
        decode_mission(payload)
    assert str(info.value).startswith(expected)


def test_decode_mission_refuses_what_is_not_bytes() -> None:
    with pytest.raises(MessageError):
        decode_mission(None)


@given(
    st.floats(0.0, MAX_DISTANCE, exclude_min=True),
    st.floats(0.0, 1.0, exclude_min=True),
    st.floats(0.0, MAX_COST_FACTOR),
    st.floats(0.0, MAX_COST_FACTOR),
    st.floats(0.0, MAX_COST_FACTOR),
    st.sampled_from(list(Metric)),
    st.integers(0, MAX_ROBOTS - 1),
)
def test_every_mission_within_the_limits_decodes(
    length: float, share: float, alpha: float, force: float, torque: float, metric: Metric, goal: int
) -> None:
    width = max(length * share, 5e-324)
    mission = Mission(ObjectSpec(length, width), CostParams(alpha, force, torque, metric), goal)
    assert decode_mission(encode_mission(mission)) == mission


# --- the reading ------------------------------------------------------------------------------------------


def _reading(nb: Any = None, ob: Any = None) -> bytes:
    return pack(
        {"v": 2, "ep": 0, "sv": 1, "nb": [[1, 0.5, 0.1, 0.2]] if nb is None else nb, "ob": ob or [0.3, 1.0]}
    )


@pytest.mark.parametrize(
    "payload",
    [
        _reading(nb=[[1, -0.5, 0.1, 0.2]]),  # a negative range: a negative edge cost
        _reading(nb=[[1, MAX_DISTANCE * 2, 0.1, 0.2]]),
        _reading(nb=[[1, math.inf, 0.1, 0.2]]),
        _reading(nb=[[1, 0.5, math.nan, 0.2]]),
        _reading(nb=[[1, 0.5, 0.1, math.inf]]),
        _reading(nb=[[-1, 0.5, 0.1, 0.2]]),
        _reading(nb=[[MAX_ROBOTS, 0.5, 0.1, 0.2]]),
        _reading(nb=[[True, 0.5, 0.1, 0.2]]),
        _reading(nb=[[1.0, 0.5, 0.1, 0.2]]),
        _reading(nb=[[1, 0.5, 0.1]]),
        _reading(nb=[[1, 0.5, 0.1, 0.2, 0.3]]),
        _reading(nb=["abcd"]),  # four characters unpack like four fields
        _reading(nb=[{1: 0, 2: 0, 3: 0, 4: 0}]),
        _reading(nb=[[1, 0.5, 0.1, 0.2], [1, 0.7, 0.3, 0.2]]),  # one neighbour twice
        _reading(nb={"1": [0.5, 0.1, 0.2]}),
        _reading(ob=[-0.3, 1.0]),
        _reading(ob=[math.inf, 1.0]),
        _reading(ob=[0.3, math.nan]),
        _reading(ob=[0.3]),
        _reading(ob="ab"),
        pack({"v": 2, "ep": -1, "sv": 1, "removed": True}),
        pack({"v": 2, "ep": 0, "sv": True, "removed": True}),
        pack({"v": 2, "ep": 0, "sv": 1}),
        None,
    ],
)
def test_a_bad_reading_is_a_message_error(payload: Any) -> None:
    with pytest.raises(MessageError):
        decode_reading(payload)


# --- what the system itself produces ----------------------------------------------------------------------


def test_the_cost_bound_is_above_every_path_the_limits_allow() -> None:
    assert MAX_PATH_COST < MAX_COST and math.isfinite(MAX_COST * 1e6)


@pytest.mark.parametrize("name", shipped_scenarios())
def test_a_shipped_scenario_decodes_throughout(name: str) -> None:
    """Its mission and readings, and every state message its robots send until the tree settles."""
    scenario = load_scenario(name)
    mission = scenario.mission
    assert decode_mission(encode_mission(mission)) == mission
    world = World(scenario)
    readings = world.sense_all()
    for reading in readings.values():
        assert decode_reading(encode_reading(reading, 1)).reading == reading
    nodes = {i: BellmanFordNode(i, mission) for i in readings}
    said: dict[int, StateMessage] = {}
    for rnd in range(60):
        sent = {}
        for i, node in nodes.items():
            inbox = {j.id: said[j.id] for j in readings[i].neighbors if j.id in said}
            _, msg = node.step(rnd, readings[i], inbox)
            assert decode(encode(msg), rnd, msg.seq) == msg._replace(hops=min(msg.hops, 4095))
            sent[i] = msg
        settled = sent.keys() == said.keys() and all(sent[i][1:] == said[i][1:] for i in sent)
        said = sent
        if settled:
            break
    msgs = [said[i] for i in sorted(said)]
    assert decode_batch(_batch_of(msgs), 10, 10 + len(msgs) - 1).refused == 0
