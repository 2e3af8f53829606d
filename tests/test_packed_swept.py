"""Packed processes in the swept model (agent/run/packed/loop.py PackedSwept): the swept batch on the wire
(agent/core/swept/batch_wire.py, versions 10 and 11) and its strict decoder, the per-bin report batch
(agent/protocol/report_batch.py, version 2), and packed processes, mixed with robots alone, planning the swept
reference's tree (sim_world/reference/swept.py), signed and not, and again after a door closes."""

from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
from processes import assert_gone, logged_pids
from test_packed import Bus, MemoryBatchNet, WorldSensors, _signers
from test_swept_node import swept_world
from test_zenoh_swept import PATIENT, swept_generated
from test_zenoh_swept import _bins as result_bins

from agent.core.batch_frame import BatchError
from agent.core.paper.batch_wire import decode_batch, encode_batch
from agent.core.paper.columns import Messages
from agent.core.swept import wire as swept_wire
from agent.core.swept.batch_wire import (
    MAX_WIRE_HOPS,
    decode_swept_batch,
    encode_swept_batch,
    is_swept_batch,
    on_the_wire,
)
from agent.core.swept.columns import SweptColumns
from agent.core.swept.node import SweptMessage, SweptReport
from agent.core.swept.place import BINS, wire_scan
from agent.core.swept.report import SWEPT_REPORTS, Bins
from agent.core.synchronizer import SyncConfig
from agent.core.types import CostParams, Mission, SafetyClass, SensorReading
from agent.core.wire import is_state_batch
from agent.protocol.keys import id_spans
from agent.protocol.report_batch import ReportBatcher, decode_report_batch, own_reports
from agent.protocol.reports import Stats
from agent.run.agent import AgentConfig, UnfitMission
from agent.run.packed.loop import packed_kind
from agent.run.packed.paper import PackedAgents
from agent.run.packed.swept import PackedSwept, best_bins
from agent.signing.batches import BatchSigner
from agent.signing.swept import SweptEnvelope, lone_rows, open_batch
from sim_world.generated_worlds import generated_with_path
from sim_world.reference.swept import SweptReference, plan, swept_mismatches
from sim_world.scenario import load_scenario
from sim_world.world import World

SWARMPATH = [sys.executable, "-m", "deploy.cli"]
SWEPT = CostParams(alpha=2.0, torque=1.0, model="swept")
BEAMS = 6


def columns(n: int, beams: int = BEAMS) -> SweptColumns:
    """n rows: row k routed at bins k..k+2 (cost k + bin, hops bin + 1), seq k, beams of k + 1 m."""
    cols = SweptColumns.empty(n, beams)
    for k in range(n):
        for h in range(k, min(k + 3, BINS)):
            cols.costs[k, h], cols.hops[k, h] = k + h + 0.1, h + 1
    cols.seq[:] = np.arange(n)
    cols.request[::2] = True
    cols.scan[:] = (np.arange(n, dtype=np.float32) + 1)[:, None]
    return cols


def same(a: SweptColumns, b: SweptColumns) -> bool:
    return not np.any(a.differs(b))


def wired(cols: SweptColumns) -> SweptColumns:
    """The columns as a receiver decodes them."""
    costs, hops = on_the_wire(cols.costs, cols.hops)
    return SweptColumns(costs, hops, cols.seq, cols.request, cols.scan)


# --- the wire ----------------------------------------------------------------------------------------------


def test_a_swept_batch_round_trips_as_the_wire_rounds_it() -> None:
    cols = columns(4)
    cols.costs[0, 0] = 1 / 3  # not a float32: goes as it is
    cols.hops[1, 1] = MAX_WIRE_HOPS + 10  # saturates
    payload = encode_swept_batch(9, np.array([3, 4, 5, 6]), np.array([True, False, True, True]), cols)
    assert is_state_batch(payload) and is_swept_batch(payload)
    batch = decode_swept_batch(payload, 3, 6)
    assert (batch.round, batch.refused, batch.ids.tolist()) == (9, 0, [3, 4, 5, 6])
    assert batch.sent.tolist() == [True, False, True, True]
    received = wired(cols)
    assert received.hops[1, 1] == MAX_WIRE_HOPS and received.costs[0, 0] == 1 / 3
    assert same(batch.msgs, received)
    # a row is the message its robot would send alone, in the lone wire too
    msg = batch.msgs.message(2, 9)
    assert swept_wire.decode(swept_wire.encode(msg), 9, 2) == msg


def test_a_swept_delta_batch_round_trips_with_its_base() -> None:
    cols = columns(2)
    payload = encode_swept_batch(9, np.array([3, 5]), np.ones(2, bool), cols, base=7)
    assert is_swept_batch(payload)
    batch = decode_swept_batch(payload, 0, 10)
    assert (batch.round, batch.base, batch.ids.tolist()) == (9, 7, [3, 5]) and same(batch.msgs, wired(cols))
    assert (
        decode_swept_batch(encode_swept_batch(9, np.array([3]), np.ones(1, bool), columns(1)), 0, 10).base
        is None
    )


def test_the_paper_batch_and_the_swept_batch_are_told_apart() -> None:
    msgs = Messages.empty(2)
    paper = encode_batch(1, np.array([0, 1]), np.ones(2, bool), msgs)
    swept = encode_swept_batch(1, np.array([0, 1]), np.ones(2, bool), columns(2))
    assert not is_swept_batch(paper) and is_swept_batch(swept)
    with pytest.raises(BatchError, match="version"):
        decode_batch(swept, 0, 1)
    with pytest.raises(BatchError, match="version"):
        decode_swept_batch(paper, 0, 1)


def test_bytes_per_row() -> None:
    """What one robot costs a swept batch: 12 float64 costs, 12 uint16 hops, the beams as uint16 mm."""
    three = len(encode_swept_batch(0, np.arange(3), np.ones(3, bool), columns(3, 90)))
    four = len(encode_swept_batch(0, np.arange(4), np.ones(4, bool), columns(4, 90)))
    assert four - three == 4 + 1 + 8 * BINS + 2 * BINS + 8 + 1 + 2 * 90  # (no column's header grows)


def _broken(what: str) -> tuple[SweptColumns, np.ndarray]:
    cols = columns(3)
    ids = np.array([10, 11, 12])
    if what == "negative cost":
        cols.costs[1, 1] = -1.0
    elif what == "minus zero":
        cols.costs[1, 1] = -0.0
    elif what == "infinite cost":
        cols.costs[1, 1] = math.inf
    elif what == "hops without a route":
        cols.hops[1, 0] = 3
    elif what == "seq below 0":
        cols.seq[1] = -1
    elif what == "id outside the range":
        ids = np.array([10, 11, 99])
    return cols, ids


@pytest.mark.parametrize(
    "what",
    ["negative cost", "minus zero", "infinite cost", "hops without a route", "seq below 0",
     "id outside the range"],
)  # fmt: skip
def test_a_row_out_of_bounds_is_refused_the_others_taken(what: str) -> None:
    cols, ids = _broken(what)
    batch = decode_swept_batch(encode_swept_batch(2, ids, np.ones(3, bool), cols), 10, 12)
    assert batch.refused == 1
    bad = 2 if what == "id outside the range" else 1
    assert batch.ids.tolist() == [i for k, i in enumerate(ids.tolist()) if k != bad]
    assert same(batch.msgs, wired(cols).take(np.array([k for k in range(3) if k != bad])))


def test_a_swept_batch_takes_only_the_beams_the_wire_rounds_and_every_uint16_is_one() -> None:
    for beam in (0.5004, -0.5, math.nan, math.inf, 70.0):
        cols = columns(2)
        cols.scan[1, 2] = beam
        with pytest.raises(ValueError, match="wire_scan"):
            encode_swept_batch(2, np.array([10, 11]), np.ones(2, bool), cols)
    steps = np.array([0, 1, 1302, 65535] + [7] * (2 * BEAMS - 4), "<u2")
    batch = decode_swept_batch(_fields(scan=steps.tobytes()), 0, 1)
    assert batch.refused == 0 and batch.msgs.scan.dtype == np.float32
    assert batch.msgs.scan.reshape(-1).tolist() == list(wire_scan([k / 1000 for k in steps.tolist()]))


def test_a_nan_other_than_the_quiet_one_is_refused() -> None:
    payload = bytearray(encode_swept_batch(2, np.array([10]), np.ones(1, bool), columns(1)))
    quiet = np.array([np.nan], "<f8").tobytes()
    at = bytes(payload).index(quiet)  # the first bin without a route
    payload[at : at + 8] = np.array([0x7FF8000000000001], "<u8").tobytes()
    assert decode_swept_batch(bytes(payload), 10, 10).refused == 1


def _fields(**change: Any) -> bytes:
    n = 2
    fields: dict[str, Any] = {
        "tag": b"SB", "version": 10, "round": 0, "base": None, "beams": BEAMS, "ids": np.arange(n).astype("<u4").tobytes(),
        "sent": b"\1" * n, "costs": np.full(n * BINS, np.nan, "<f8").tobytes(), "hops": bytes(2 * n * BINS),
        "seq": bytes(8 * n), "request": bytes(n), "scan": np.ones(n * BEAMS, "<u2").tobytes(),
    }  # fmt: skip
    fields.update(change)
    return msgpack.packb(list(fields.values()))


def test_the_form_above_is_a_batch() -> None:
    assert decode_swept_batch(_fields(), 0, 1).ids.tolist() == [0, 1]


@pytest.mark.parametrize(
    "payload",
    [
        b"",
        b"\xc1",
        _fields(version=11),
        _fields(version=8),  # full batches without a base
        _fields(version=9),
        _fields(round=3, base=3),  # a delta's base is an earlier round
        _fields(round=3, base=-1),
        _fields(base="x"),
        _fields(version=3),  # float32 beams
        _fields(version=3, scan=np.ones(2 * BEAMS, "<f4").tobytes()),
        _fields(version=5),
        _fields(round=-1),
        _fields(beams=-1),
        _fields(beams=100_000),
        _fields(beams=BEAMS + 1),  # the scan column is then too short
        _fields(costs=b"\0" * 7),
        _fields(hops=b""),
        _fields(scan="text"),
        msgpack.packb([b"SB", 10, 0, None, 0]),
        msgpack.packb([b"SB", 4, 0, 0, b"", b"", b"", b"", b"", b"", b"", [], b"\0" * 63]),  # the sig
        msgpack.packb({"a": 1}),
    ],
)
def test_what_is_not_a_swept_batch_is_refused_whole(payload: bytes) -> None:
    with pytest.raises(BatchError):
        decode_swept_batch(payload, 0, 100)


def test_a_signed_swept_batch_is_checked_whole_and_its_rows_need_tokens(tmp_path: Path) -> None:
    goal_side, other = _signers(tmp_path, [list(range(10, 15)), list(range(20, 25))], 10)
    cols = columns(3)
    cols.seq[:] = 3
    token = goal_side.token(3)
    assert token is not None
    payload = encode_swept_batch(7, np.array([10, 11, 12]), np.ones(3, bool), cols, [(3, token.sig)],
                                 goal_side.sign_batch)  # fmt: skip
    batch, dropped = open_batch(other.reader, payload, (10, 14))
    assert batch.sent.all() and not dropped and same(batch.msgs, wired(cols))
    tampered = bytearray(payload)
    tampered[len(payload) // 2] ^= 1
    with pytest.raises(BatchError):
        open_batch(other.reader, bytes(tampered), (10, 14))
    with pytest.raises(BatchError, match="unsigned"):
        open_batch(
            other.reader, encode_swept_batch(7, np.array([10]), np.ones(1, bool), columns(1)), (10, 14)
        )
    # without the goal's token its rows are dropped
    untokened = encode_swept_batch(7, np.array([20, 21, 22]), np.ones(3, bool), cols, [], other.sign_batch)
    batch, dropped = open_batch(goal_side.reader, untokened, (20, 24))
    assert not batch.sent.any() and dropped == Counter(seq_token=3)
    # a robot alone hears the rows it watches as the envelopes they stand for, vouched by the batch
    entries, _ = lone_rows(other.reader, payload, (10, 14), {11})
    assert [rid for rid, _ in entries] == [11]
    env = entries[0][1]
    assert isinstance(env, SweptEnvelope) and env.vouched and env.msg == wired(cols).message(1, 7)
    assert env.token == token


# --- the report batch ---------------------------------------------------------------------------------------


def test_the_best_bin_is_node_reports() -> None:
    rng = np.random.default_rng(5)
    costs = rng.choice([np.nan, 1.0, 2.0, 3.0], size=(200, BINS))
    hops = np.where(np.isnan(costs), -1, rng.integers(0, 3, size=(200, BINS)))
    best, routed = best_bins(costs, hops)
    for k in range(200):
        c = tuple(None if math.isnan(x) else float(x) for x in costs[k])
        h = tuple(None if x is None else int(y) for x, y in zip(c, hops[k], strict=True))
        nxt = tuple(None if x is None else (0, 0) for x in c)
        rep = SweptReport(k, 0, SafetyClass.S, 1.0, None, c, nxt, h).node_report()
        assert (rep.cost is not None) == routed[k]
        if routed[k]:
            assert (rep.cost, rep.hops) == (costs[k, best[k]], hops[k, best[k]])


STATS = Stats(1, 0, 0, 2, 30, 0, 0, 0, 0, 0, 0, 0, None, None)


def _report(batcher: ReportBatcher, rnd: int, bins: Bins) -> bytes | None:
    n = len(bins.cost)
    best, routed = best_bins(bins.cost, bins.hops)
    rows = np.arange(n)
    return batcher.encode(
        rnd, np.arange(n), np.zeros(n, np.int8), np.ones(n), np.full(n, np.nan),
        np.where(routed, bins.cost[rows, best], np.nan), np.where(routed, bins.next_id[rows, best], -1),
        np.where(routed, bins.hops[rows, best], -1), np.zeros(n, np.int64), np.zeros(n, bool),
        np.arange(n + 1), np.arange(n), np.zeros(n, np.int64), STATS, plan=bins,
    )  # fmt: skip


def _bins(n: int) -> Bins:
    cost = np.full((n, BINS), np.nan)
    next_id, next_bin, hops = (np.full((n, BINS), -1, np.int64) for _ in range(3))
    cost[:, 2], next_id[:, 2], next_bin[:, 2], hops[:, 2] = np.arange(n) + 1.0, 7, 3, 2
    return Bins(cost, next_id, next_bin, hops)


def test_a_swept_report_batch_carries_every_bin_and_a_bins_change_is_a_row() -> None:
    batcher = ReportBatcher(0, 3, form=SWEPT_REPORTS, first_fulls=1)
    bins = _bins(4)
    first = decode_report_batch(_report(batcher, 0, bins) or b"", 0, 3)
    assert first.full and first.plan is not None
    got = Bins(*first.plan)
    assert np.array_equal(got.cost, bins.cost, equal_nan=True)
    assert got.next_bin[0, 2] == 3 and first.cost.tolist() == [1.0, 2.0, 3.0, 4.0]
    assert _report(batcher, 1, bins) is None  # quiet
    bins.next_bin[1, 2] = 4  # another next state of the same cost: a change of the settled state
    later = decode_report_batch(_report(batcher, 2, bins) or b"", 0, 3)
    assert later.n == 1 and later.ids.tolist() == [1] and later.changed.tolist() == [2]
    assert later.plan is not None and Bins(*later.plan).next_bin[0, 2] == 4


@pytest.mark.parametrize(
    "change",
    [
        {"sc": np.full(4 * BINS, -1.0).tobytes()},
        {"sn": b"\0" * 3},
        {"sk": np.full(4 * BINS, 99, "<i1").tobytes()},  # bins without a route with a next bin
        {"v": 1},  # version 1 has no bins
    ],
)
def test_a_malformed_swept_report_batch_is_refused(change: dict[str, Any]) -> None:
    from agent.protocol.messages import MessageError

    m = msgpack.unpackb(_report(ReportBatcher(0, 3, form=SWEPT_REPORTS), 0, _bins(4)) or b"")
    m.update(change)
    with pytest.raises(MessageError):
        decode_report_batch(msgpack.packb(m), 0, 3)


# --- packed processes plan the swept tree ---------------------------------------------------------------


class Sensors(WorldSensors):
    """WorldSensors that tell their process when the world changed."""

    def __init__(self, world: World, ids: list[int]) -> None:
        super().__init__(world, ids)
        self.on_change: Callable[[set[int]], None] | None = None

    def bind(self, on_change: Callable[[set[int]], None]) -> None:
        self.on_change = on_change

    def changed(self) -> None:
        assert self.on_change is not None
        self.on_change(set(self.ids))


class Swarm:
    """Packed processes over an in-memory bus, each part one process (signed by `signers`)."""

    def __init__(
        self, world: World, parts: list[list[int]], signers: list[BatchSigner] | None = None
    ) -> None:
        scn = world.scenario
        mission = Mission(scn.obj, scn.cost, scn.goal)
        bus = Bus()
        config = AgentConfig(sync=SyncConfig(timeout=30.0))
        self.sensors = [Sensors(world, ids) for ids in parts]
        self.processes = [
            packed_kind(mission)(ids, mission, MemoryBatchNet(bus, id_spans(ids)), sensors, config,
                                 signer=None if signers is None else signers[k])
            for k, (ids, sensors) in enumerate(zip(parts, self.sensors, strict=True))
        ]  # fmt: skip
        assert all(isinstance(a, PackedSwept) for a in self.processes)

    async def run(self, rounds: int, between: Callable[[], int] | None = None) -> None:
        """`rounds` rounds; then, with `between`, that change and the number of rounds it returns."""
        swarm = self.processes
        async with asyncio.timeout(120), asyncio.TaskGroup() as tg:
            for a in swarm:
                tg.create_task(a.run())
            for a in swarm:
                await a.ready.wait()
            for a in swarm:
                a.start()
            await self._until(rounds)
            if between is not None:
                more = between()
                for s in self.sensors:
                    s.changed()
                await self._until(max(a.sync.round for a in swarm) + more)
            for a in swarm:
                a.stop()

    async def _until(self, rounds: int) -> None:
        while min(a.sync.round for a in self.processes) < rounds:
            await asyncio.sleep(0.005)

    def reports(self) -> dict[int, SweptReport]:
        out = {}
        for a in self.processes:
            assert isinstance(a, PackedSwept) and a._last is not None
            for k, rid in enumerate(a.nodes.ids.tolist()):
                out[rid] = a._last.report(a.nodes, k, a.sync.round)
        return out


def differences(reports: Mapping[int, SweptReport], ref: SweptReference) -> list[str]:
    """The judge's mismatches (sim_world/convergence.py), and any robot of another class than truth's."""
    classes = [f"{i}: class {r.cls}" for i, r in reports.items() if r.cls is not ref.robots[i].cls]
    return swept_mismatches(reports, ref) + classes


def reference(world: World) -> SweptReference:
    scn = world.scenario
    return plan(world, scn.obj, scn.cost, scn.goal)


def test_the_mission_picks_the_packed_process() -> None:
    scn, _ = swept_world(generated_with_path(24, 4), SWEPT)
    assert packed_kind(scn.mission) is PackedSwept
    assert packed_kind(Mission(scn.obj, CostParams(), scn.goal)) is PackedAgents


@pytest.mark.slow
def test_two_packed_processes_and_robots_alone_plan_the_swept_reference() -> None:
    """60 robots: two packed processes (one with a gap of its ids, whose robot between the gaps speaks
    alone) and two robots alone in their processes (their own keys, the lone swept wire)."""
    _, world = swept_world(generated_with_path(60, 1), SWEPT)
    ref = reference(world)
    ids = world.robot_ids()
    parts = [[*ids[:25], ids[27]], ids[28:], [ids[25]], [ids[26]]]
    swarm = Swarm(world, parts)
    asyncio.run(swarm.run(ref.hop_depth + 4))
    assert ref.cost and differences(swarm.reports(), ref) == []
    for a in swarm.processes:
        assert not a.bad, a.bad


@pytest.mark.slow
def test_signed_packed_swept_processes_plan_the_reference(tmp_path: Path) -> None:
    _, world = swept_world(generated_with_path(40, 3), SWEPT)
    ref = reference(world)
    ids = world.robot_ids()
    parts = [ids[:20], ids[20:39], [ids[39]]]
    swarm = Swarm(world, parts, _signers(tmp_path, parts, world.scenario.goal))
    asyncio.run(swarm.run(ref.hop_depth + 4))
    assert ref.cost and differences(swarm.reports(), ref) == []
    for a in swarm.processes:
        assert not a.bad, a.bad


@pytest.mark.slow
def test_after_a_door_closes_packed_processes_follow_the_new_reference() -> None:
    _, world = swept_world(load_scenario("fig8_doors").to_json(), CostParams(alpha=2.0, model="swept"))
    before = reference(world)
    ids = world.robot_ids()
    half = len(ids) // 2
    swarm = Swarm(world, [ids[:half], ids[half:]])
    after: list[SweptReference] = []

    def toggle() -> int:
        assert differences(swarm.reports(), before) == []
        for name in world.door_names():
            world.set_door(name, not world.door_closed(name))
        after.append(reference(world))
        return 3 * (max(after[0].hop_depth, before.hop_depth) + 2)

    asyncio.run(swarm.run(before.hop_depth + 4, toggle))
    assert after[0].cost != before.cost  # the doors matter, or this would test nothing
    assert differences(swarm.reports(), after[0]) == []


def test_own_robots_hear_each_other_as_the_wire_carries_them() -> None:
    """A process's robots hear each other's rows rounded as a remote receiver decodes them."""
    msg = SweptMessage(
        0, (1 / 3, *(None,) * (BINS - 1)), (70_000, *(0,) * (BINS - 1)), 1, False, (1.0,) * BEAMS
    )
    cols, _ = SweptColumns.of([msg])
    costs, hops = on_the_wire(cols.costs, cols.hops)
    lone = swept_wire.decode(swept_wire.encode(msg), 0, 1)
    assert costs[0, 0] == lone.costs[0] and hops[0, 0] == lone.hops[0] == MAX_WIRE_HOPS


def test_an_observer_reads_a_swept_report_batch_as_the_robots_swept_reports() -> None:
    bins = _bins(4)
    batch = decode_report_batch(_report(ReportBatcher(0, 3, form=SWEPT_REPORTS), 0, bins) or b"", 0, 3)
    reports = own_reports(batch, len(batch.ids))
    assert [r.id for r in reports] == [0, 1, 2, 3]
    r = reports[1]
    assert r.costs == (None, None, 2.0, *(None,) * (BINS - 3)) and r.next[2] == (7, 3) and r.hops[2] == 2
    assert r.neighbors == (1,) and r.node_report().cost == batch.cost[1]


# --- over Zenoh ------------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.zenoh
def test_two_packed_swept_processes_and_a_robot_alone_plan_the_swept_reference_over_zenoh(
    tmp_path: Path,
) -> None:
    """61 robots of a generated world in processes of 30, 30 and 1 (the robot alone's Agent hears its
    packed neighbours' batches through StateBus), signed: the tree is the swept reference's and nothing
    is refused. (A door closing: test_after_a_door_closes_packed_processes_follow_the_new_reference.)"""
    path = tmp_path / "swept.json"
    path.write_text(json.dumps(swept_generated(61, 1)))
    out = tmp_path / "run"
    proc = subprocess.run(
        [*SWARMPATH, "run", str(path), "--out", str(out), "--agents-per-process", "30", "--swarm", "ps-mixed",
         *PATIENT],
        check=False, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert_gone(logged_pids(out))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "61 agents in 3 processes" in proc.stdout
    result = json.loads((out / "result.json").read_text())
    assert result["converged"] and result["totals"]["bad"] == 0, result["totals"]["bad_reasons"]
    assert not result["totals"]["refused_reports"]
    ref = reference(World(load_scenario(path)))
    assert ref.cost and swept_mismatches(result_bins(result), ref) == []
    assert result["carry"]["collision_free"] and result["carry"]["min_clearance"] >= 0


def test_a_packed_swept_process_without_scans_refuses_its_mission() -> None:
    scn, world = swept_world(generated_with_path(24, 4), SWEPT)
    ids = world.robot_ids()

    class Blind(Sensors):
        def readings(self) -> Mapping[int, SensorReading | None]:
            return {rid: r if r is None else replace(r, scan=()) for rid, r in super().readings().items()}

    agents = PackedSwept(ids, scn.mission, MemoryBatchNet(Bus(), id_spans(ids)), Blind(world, ids))
    with pytest.raises(UnfitMission, match="needs a range scan"):
        asyncio.run(agents.run())
