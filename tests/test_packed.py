"""The packed runtime (agent/run/packed/loop.py) without Zenoh: several PackedAgents in one event loop over an
in-memory BatchTransport, sensing from a World, must plan the reference tree; and the batch wire
format's decoder refuses what is not a batch, row by row where it can."""

from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys
from collections import Counter
from collections.abc import Callable, Mapping
from pathlib import Path

import msgpack
import numpy as np
import pytest
from processes import assert_gone, logged_pids

from agent.core.batch_frame import BatchError
from agent.core.paper.batch_wire import Evidence, decode_batch, encode_batch
from agent.core.paper.columns import Messages
from agent.core.paper.wire import encode
from agent.core.synchronizer import SyncConfig
from agent.core.types import Mission, SafetyClass, SensorReading, StateMessage
from agent.core.wire import is_state_batch
from agent.interfaces import Run
from agent.protocol.keys import id_spans
from agent.run.agent import AgentConfig
from agent.run.packed.loop import packed_kind
from agent.run.packed.paper import PackedAgents
from agent.signing.batches import BatchReader, BatchSigner
from agent.signing.envelope import encode_core, make_token
from agent.signing.material import Roster, SigningKey, write_signing_material
from sim_world.reference.paper import plan
from sim_world.scenario import parse_scenario
from sim_world.world import World
from tests.twins import hinted
from tests.worlds import random_scenario

SWARMPATH = [sys.executable, "-m", "deploy.cli"]
_SWARMS: list[list[PackedAgents]] = []  # of the last runs, for tests that look at their counters


class Bus:
    """The network between in-memory transports: every put reaches the others' watchers next pass."""

    def __init__(self) -> None:
        self.nets: list[MemoryBatchNet] = []
        self.runs: set[Run] = set()
        self.alone: set[int] = set()  # robots alone in their process, their tokens declared

    def announce(self, run: Run) -> None:
        self.runs.add(run)
        for net in self.nets:
            net.told_run(run, True)

    def vanish(self, gone: MemoryBatchNet) -> None:
        """A process cut off (its host's cable pulled): its batch tokens go, nothing it says arrives."""
        self.nets.remove(gone)
        for run in gone.runs:
            self.runs.discard(run)
            for net in self.nets:
                net.told_run(run, False)

    def put(self, sender: MemoryBatchNet, run: Run, payload: bytes) -> None:
        if sender not in self.nets:
            return
        for net in self.nets:
            if net is not sender:
                asyncio.get_running_loop().call_soon(net.deliver, run, payload)


class MemoryBatchNet:
    """agent.interfaces.BatchTransport in memory."""

    def __init__(self, bus: Bus, runs: list[Run]) -> None:
        self.bus, self.runs = bus, runs
        self.refused: Counter[str] = Counter()
        self.watched: set[Run] = set()
        self.reports = 0
        self._handlers: tuple[Callable[..., None], ...] = ()
        bus.nets.append(self)

    def bind(self, on_batch, on_state, on_run, on_alive, on_control) -> None:  # type: ignore[no-untyped-def]
        self._handlers = (on_batch, on_state, on_run, on_alive, on_control)
        for run in self.bus.runs:
            on_run(run, True)

    def announce(self) -> None:
        for run in self.runs:
            if run[1] > run[0]:
                self.bus.announce(run)
        self.bus.alone.update(lo for lo, hi in self.runs if lo == hi)
        for net in self.bus.nets:
            for lo in self.bus.alone:
                if net._handlers:
                    net._handlers[3](lo, True)

    def warm(self) -> None: ...

    def told_run(self, run: Run, present: bool) -> None:
        if self._handlers:
            self._handlers[2](run, present)

    def deliver(self, run: Run, payload: bytes) -> None:
        if run in self.watched:
            on_batch, on_state = self._handlers[:2]
            on_batch(run, payload) if run[1] > run[0] else on_state(run[0], payload)

    def watch_run(self, run: Run) -> None:
        self.watched.add(run)

    def unwatch_run(self, run: Run) -> None:
        self.watched.discard(run)

    def watch_robot(self, rid: int) -> None:
        self.watched.add((rid, rid))

    def unwatch_robot(self, rid: int) -> None:
        self.watched.discard((rid, rid))

    def publish_state(self, run: Run, payload: bytes) -> None:
        self.bus.put(self, run, payload)

    def publish_report(self, run: Run, payload: bytes) -> None:
        self.reports += 1

    def gone(self, rid: int) -> None: ...

    def poll(self) -> bool:
        return False

    def close(self) -> None: ...


class WorldSensors:
    """agent.interfaces.BulkSensors from a World."""

    def __init__(self, world: World, ids: list[int]) -> None:
        self.world, self.ids = world, ids

    @property
    def versions(self) -> Mapping[int, int]:
        return dict.fromkeys(self.ids, self.world.version)

    async def wait_ready(self) -> None: ...

    def readings(self) -> Mapping[int, SensorReading | None]:
        everyone = self.world.sense_all()
        return {rid: everyone.get(rid) for rid in self.ids}

    def bind(self, on_change: Callable[[set[int]], None]) -> None:
        self.on_change = on_change  # a test that changes the world tells the process

    def close(self) -> None: ...


async def _plan_packed(
    world: World,
    parts: list[list[int]],
    rounds: int,
    vanish: int | None = None,
    signers: list[BatchSigner] | None = None,
    nets: list[MemoryBatchNet] | None = None,
    events: Callable[[list[PackedAgents], int], None] | None = None,
) -> dict[int, float | None]:
    """Each part a packed process (signed by `signers`, if given); run `rounds` rounds (and, with
    `vanish`, cut that process off then and run `rounds` more); the costs of the processes still
    running. `events(swarm, r)` is called once the slowest process has reached round r, for each r."""
    scn = world.scenario
    mission = Mission(scn.obj, scn.cost, scn.goal)
    config = AgentConfig(sync=SyncConfig(timeout=30.0))
    if nets is None:
        bus = Bus()
        nets = [MemoryBatchNet(bus, id_spans(ids)) for ids in parts]
    bus = nets[0].bus
    swarm = [
        packed_kind(mission)(  # the mission's model's (tests/test_delta_batches.py runs both)
            ids, mission, net, WorldSensors(world, ids), config, signer=None if signers is None else s
        )
        for ids, net, s in zip(parts, nets, signers or [None] * len(parts))
    ]
    _SWARMS.append(swarm)
    async with asyncio.timeout(60), asyncio.TaskGroup() as tg:
        for a in swarm:
            tg.create_task(a.run())
        for a in swarm:
            await a.ready.wait()
        for a in swarm:
            a.start()
        seen = 0
        while (now := min(a.sync.round for a in swarm)) < rounds:
            for r in range(seen + 1, now + 1) if events is not None else ():
                events(swarm, r)
            seen = max(seen, now)
            await asyncio.sleep(0.01)
        if vanish is not None:
            bus.vanish(nets[vanish])
            swarm.pop(vanish).stop()
            target = max(a.sync.round for a in swarm) + rounds
            while min(a.sync.round for a in swarm) < target:
                await asyncio.sleep(0.01)
        for a in swarm:
            a.stop()
    costs: dict[int, float | None] = {}
    for a in swarm:
        assert a._last is not None
        best = a._report_rows(a._last).cost  # (swept: the best bin's)
        for k, rid in enumerate(a.nodes.ids.tolist()):
            cost = float(best[k])
            costs[rid] = None if math.isnan(cost) else cost
    return costs


@pytest.mark.parametrize("seed", range(4))
def test_packed_processes_plan_the_reference_tree(seed: int) -> None:
    world = World(
        parse_scenario(random_scenario(seed, 60, [0.0, 1.0, 0.5, 2.0][seed], seed % 2, "euclidean", False))
    )
    ref = plan(world, world.scenario.obj, world.scenario.cost, world.scenario.goal)
    ids = world.robot_ids()
    # contiguous runs, and one process with a gap (robots alone between gaps keep their own key)
    parts = [ids[:20], ids[20:45], [*ids[45:50], *ids[52:]], ids[50:52]]
    costs = asyncio.run(_plan_packed(world, parts, 2 * ref.hop_depth + 10))
    for rid, truth in ref.robots.items():
        if truth.cost is None:
            assert costs[rid] is None, rid
        else:
            assert costs[rid] == pytest.approx(truth.cost, rel=1e-9), rid


@pytest.mark.parametrize("seed", range(3))
def test_when_a_process_is_cut_off_the_others_forget_what_its_robots_said(
    seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Its batch token goes and its batches stop (a partition): the other processes must plan the
    tree of the world without its robots, not keep routing through their last messages. (The passes
    that follow the batch core's touched rows are held to those over every row: tests/twins.py.)"""
    checked = hinted(monkeypatch)
    world = World(parse_scenario(random_scenario(seed, 60, 1.0, 0.0, "euclidean", False)))
    ids = world.robot_ids()
    parts = [ids[:20], ids[20:40], ids[40:]]
    cut = 1 + seed % 2  # never the goal's (robot 0's) process
    ref_world = World(parse_scenario(random_scenario(seed, 60, 1.0, 0.0, "euclidean", False)))
    for i in parts[cut]:
        ref_world.remove_robot(i)
    ref = plan(ref_world, ref_world.scenario.obj, ref_world.scenario.cost, ref_world.scenario.goal)
    costs = asyncio.run(_plan_packed(world, parts, 2 * len(ids) + 10, vanish=cut))
    for rid, truth in ref.robots.items():
        assert costs[rid] == (None if truth.cost is None else pytest.approx(truth.cost, rel=1e-9)), rid
    assert len(checked) == 4 and min(checked.values()) > 20, checked


def test_a_process_cut_off_leaves_its_robots_absent_until_one_speaks_alone() -> None:
    """Its robots are nobody's: the others neither wait for them, nor subscribe to each (tens of
    thousands at 100,000 robots, seconds of a process's CPU), nor send them rows; one whose own token
    comes is a robot alone from the next pass on."""
    world = World(parse_scenario(random_scenario(1, 60, 1.0, 0.0, "euclidean", False)))
    ids = world.robot_ids()
    parts = [ids[:20], ids[20:40], ids[40:]]
    bus = Bus()
    nets = [MemoryBatchNet(bus, id_spans(p)) for p in parts]
    asyncio.run(_plan_packed(world, parts, 2 * len(ids) + 10, vanish=1, nets=nets))
    survivors = dict(zip((0, 2), _SWARMS[-1], strict=True))
    heard = {k: set(a._heard()[1]) & set(parts[1]) for k, a in survivors.items()}
    assert any(heard.values())  # the cut-off process's robots were neighbours of the others'
    for k, a in survivors.items():
        assert not heard[k] & a._sources and not any((j, j) in nets[k].watched for j in parts[1])
        assert not a._outboxes.always.any()  # no robot sends its rows every batch for them
        assert (parts[1][0], parts[1][-1]) not in nets[k].watched
    k = next(k for k in survivors if heard[k])
    j = min(heard[k])
    survivors[k]._on_alive(j, True)  # it comes back on its own
    assert survivors[k]._reroute
    survivors[k]._route()  # (the loop's next pass)
    assert j in survivors[k]._sources and (j, j) in nets[k].watched


def _batch(n: int = 5) -> bytes:
    msgs = Messages.empty(n)
    msgs.cls[:] = 0
    msgs.cost[:] = np.arange(n, dtype=float)
    return encode_batch(7, np.arange(10, 10 + n), np.ones(n, bool), msgs)


def test_a_batch_round_trips_and_is_told_from_the_older_form() -> None:
    payload = _batch()
    assert is_state_batch(payload)
    assert not is_state_batch(msgpack.packb([10, b"x", 11, b"y"]))
    batch = decode_batch(payload, 10, 14)
    assert batch.round == 7 and batch.refused == 0
    assert batch.ids.tolist() == [10, 11, 12, 13, 14]
    assert batch.msgs.cost.tolist() == [0.0, 1.0, 2.0, 3.0, 4.0]


def test_rows_outside_the_publishers_range_or_invalid_are_refused_one_by_one() -> None:
    n = 4
    msgs = Messages.empty(n)
    msgs.cls[:] = [0, 2, 1, 0]
    msgs.cost[:] = [1.0, 2.0, 3.0, -1.0]  # a U with a cost, an SM without theta, a negative cost
    batch = decode_batch(encode_batch(3, np.array([10, 11, 12, 13]), np.ones(n, bool), msgs), 10, 13)
    assert batch.ids.tolist() == [10] and batch.refused == 3
    batch = decode_batch(_batch(), 11, 20)  # robot 10 is not the publisher's
    assert batch.ids.tolist() == [11, 12, 13, 14] and batch.refused == 1


@pytest.mark.parametrize(
    "payload",
    [
        b"",
        b"\xc1",
        msgpack.packb([b"SB", 2, 0, b"", b"", b"", b"", b"", b"", b"", b""]),  # another version
        msgpack.packb([b"SB", 1, -1, b"", b"", b"", b"", b"", b"", b"", b""]),  # a negative round
        msgpack.packb([b"SB", 1, 0, b"\0\0\0\0", b"", b"", b"", b"", b"", b"", b""]),  # short columns
        msgpack.packb([b"SB", 1, 0, "text", b"", b"", b"", b"", b"", b"", b""]),
        msgpack.packb([b"XX", 1, 0]),
        msgpack.packb({"a": 1}),
    ],
)
def test_what_is_not_a_batch_is_refused_whole(payload: bytes) -> None:
    with pytest.raises(BatchError):
        decode_batch(payload, 0, 100)


@pytest.mark.slow
@pytest.mark.zenoh
@pytest.mark.parametrize("signed", [True, False], ids=["signed", "insecure"])
def test_packed_processes_and_a_robot_alone_plan_together_over_zenoh(tmp_path: Path, signed: bool) -> None:
    """fig5_simple's 275 robots in processes of 137, 137 and 1: two batches and a one-robot process
    (scalar node, its own key) that hears its packed neighbours through StateBus. Signed (the
    default): signed batches and envelopes, each process its own signer, and nothing refused."""
    out = tmp_path / "mixed"
    proc = subprocess.run(
        [*SWARMPATH, "run", "fig5_simple", "--out", str(out), "--verify", "--swarm", "mixed",
         "--agents-per-process", "137", *([] if signed else ["--insecure"])],
        check=False, capture_output=True, text=True, timeout=240,
    )  # fmt: skip
    assert_gone(logged_pids(out))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "3 agent processes" in proc.stdout
    assert "verify: all 275 robots match" in proc.stdout
    assert (out / "creds" / "roster.json").exists() == signed
    totals = json.loads((out / "result.json").read_text())["totals"]
    assert totals["bad"] == 0, totals["bad_reasons"]


def _signers(tmp_path: Path, parts: list[list[int]], goal: int) -> list[BatchSigner]:
    cns = [f"agents-{k}" if len(ids) > 1 else f"robot-{ids[0]}" for k, ids in enumerate(parts)]
    roster_path = write_signing_material(tmp_path, list(zip(cns, parts)), "default")
    roster = Roster.load(roster_path)
    return [
        BatchSigner(BatchReader(roster, goal), SigningKey.load(tmp_path / f"{cn}.sign"), cn) for cn in cns
    ]


@pytest.mark.parametrize("seed", range(3))
def test_signed_packed_processes_plan_the_reference_tree(seed: int, tmp_path: Path) -> None:
    """Signed batches between packed processes, a robot alone of another signer (a process of one)
    and a robot alone between the gaps of a packed process's ids: the same tree, and nothing refused."""
    world = World(
        parse_scenario(random_scenario(seed, 60, [0.0, 1.0, 0.5][seed], seed % 2, "euclidean", False))
    )
    ref = plan(world, world.scenario.obj, world.scenario.cost, world.scenario.goal)
    ids = world.robot_ids()
    parts = [ids[:20], [*ids[20:40], ids[41]], ids[42:], [ids[40]]]
    signers = _signers(tmp_path, parts, world.scenario.goal)
    costs = asyncio.run(_plan_packed(world, parts, 2 * ref.hop_depth + 10, signers=signers))
    for rid, truth in ref.robots.items():
        assert costs[rid] == (None if truth.cost is None else pytest.approx(truth.cost, rel=1e-9)), rid
    for a in _SWARMS[-1]:
        assert not a.bad, a.bad


class FirstBatchLost(MemoryBatchNet):
    """A process whose first batch goes astray: the others' synchronizers take its round 1 for round 0."""

    def __init__(self, bus: Bus, runs: list[Run]) -> None:
        super().__init__(bus, runs)
        self.lost: list[int] = []

    def publish_state(self, run: Run, payload: bytes) -> None:
        if run[1] > run[0] and not self.lost:
            self.lost.append(decode_batch(payload, *run).round)
            return
        super().publish_state(run, payload)


def test_claims_resting_on_a_process_that_ran_ahead_are_admitted(tmp_path: Path) -> None:
    """The goal's process loses its round-0 batch, so the other process steps its round 1 on the
    goal's process's round 1 (the synchronizer's oldest later message): those claims name proofs of
    the round they were made in, as honest as any, and nothing is refused."""
    world = World(parse_scenario(random_scenario(1, 60, 0.0, 0.0, "euclidean", False)))
    goal = world.scenario.goal
    ref = plan(world, world.scenario.obj, world.scenario.cost, goal)
    ids = world.robot_ids()
    near = [i for i in ids if i == goal or ref.robots[i].next_hop == goal]
    parts = [near, [i for i in ids if i not in near]]  # the goal and the robots that hear it
    signers = _signers(tmp_path, parts, goal)
    bus = Bus()
    nets = [FirstBatchLost(bus, id_spans(parts[0])), MemoryBatchNet(bus, id_spans(parts[1]))]
    costs = asyncio.run(_plan_packed(world, parts, 2 * ref.hop_depth + 10, signers=signers, nets=nets))
    assert nets[0].lost == [0]
    for rid, truth in ref.robots.items():
        assert costs[rid] == (None if truth.cost is None else pytest.approx(truth.cost, rel=1e-9)), rid
    for a in _SWARMS[-1]:
        assert not a.bad, a.bad


class LyingNet(MemoryBatchNet):
    """A packed process that signs, with its real key, rows claiming half the cost they computed."""

    def __init__(self, bus: Bus, runs: list[Run], signer: BatchSigner) -> None:
        super().__init__(bus, runs)
        self.signer = signer

    def publish_state(self, run: Run, payload: bytes) -> None:
        if run[1] > run[0]:
            batch = decode_batch(payload, *run)
            assert batch.evidence is not None
            batch.msgs.cost[:] = np.where(batch.msgs.cost > 0, batch.msgs.cost / 2, batch.msgs.cost)
            payload = encode_batch(batch.round, batch.ids, batch.sent, batch.msgs, batch.evidence,
                                   self.signer.sign_batch)  # fmt: skip
        super().publish_state(run, payload)


def test_a_packed_process_lying_about_its_rows_is_refused_where_the_proof_is_held(tmp_path: Path) -> None:
    """Its rows routed through the goal's process claim less than the rows they route through: the
    goal's process refuses them (below_proof). (Its rows routed through its own robots it vouches
    for: a packed process is one trust unit.)"""
    world = World(parse_scenario(random_scenario(1, 60, 1.0, 0.0, "euclidean", False)))
    ref = plan(world, world.scenario.obj, world.scenario.cost, world.scenario.goal)
    ids = world.robot_ids()
    parts = [ids[:30], ids[30:]]
    signers = _signers(tmp_path, parts, world.scenario.goal)
    bus = Bus()
    nets = [MemoryBatchNet(bus, id_spans(parts[0])), LyingNet(bus, id_spans(parts[1]), signers[1])]
    asyncio.run(_plan_packed(world, parts, 2 * ref.hop_depth + 10, signers=signers, nets=nets))
    honest = _SWARMS[-1][0]
    assert honest.bad["below_proof"] > 0


def _signed_setup(tmp_path: Path) -> tuple[BatchSigner, BatchSigner]:
    """Two signers: agents-0 hosting 10..14 (and the goal, 10), agents-1 hosting 20..24."""
    goal_side, other = _signers(tmp_path, [list(range(10, 15)), list(range(20, 25))], 10)
    return goal_side, other


def _signed_batch(signer: BatchSigner, ids: list[int], seq: int = 0) -> bytes:
    n = len(ids)
    msgs = Messages.empty(n)
    msgs.cls[:] = 0
    msgs.cost[:] = np.arange(n, dtype=float)
    msgs.seq[:] = seq
    tokens = [] if seq == 0 or (t := signer.token(seq)) is None else [(t.seq, t.sig)]
    ev = Evidence(np.full(n, -1, np.int64), tokens, {}, [])
    return encode_batch(7, np.array(ids), np.ones(n, bool), msgs, ev, signer.sign_batch)


def test_a_signed_batch_round_trips_and_is_checked_whole(tmp_path: Path) -> None:
    goal_side, other = _signed_setup(tmp_path)
    reader = other.reader
    payload = _signed_batch(goal_side, [10, 11, 12], seq=3)  # the goal's signer issues seq 3's token
    assert is_state_batch(payload)
    batch, dropped = reader.open(payload, (10, 14))
    assert batch.round == 7 and batch.sent.all() and not dropped
    assert batch.evidence is not None and batch.evidence.next_hop.tolist() == [-1, -1, -1]
    # one byte changed anywhere: the signature fails
    for at in (5, len(payload) // 2, len(payload) - 70):
        tampered = bytearray(payload)
        tampered[at] ^= 1
        with pytest.raises(BatchError):
            reader.open(bytes(tampered), (10, 14))
    # signed by another process's real key: refused whole
    with pytest.raises(BatchError, match="signature"):
        reader.open(_signed_batch(other, [10, 11]), (10, 14))
    # rows of another signer's robots
    with pytest.raises(BatchError, match="signer"):
        reader.open(_signed_batch(goal_side, [13, 14, 20]), (10, 20))
    # the unsigned form, in signed mode
    with pytest.raises(BatchError, match="unsigned"):
        reader.open(_batch(), (10, 14))


def test_rows_whose_seq_has_no_valid_token_are_dropped(tmp_path: Path) -> None:
    goal_side, other = _signed_setup(tmp_path)
    # a process that does not sign for the goal has no token to give: its rows of seq 5 are dropped
    batch, dropped = goal_side.reader.open(_signed_batch(other, [20, 21], seq=5), (20, 24))
    assert not batch.sent.any() and dropped == Counter(seq_token=2)
    # a token it made itself is not the goal's
    n = 2
    msgs = Messages.empty(n)
    msgs.seq[:] = 5
    forged = make_token(other.key, other.roster, 10, 5)
    ev = Evidence(np.full(n, -1, np.int64), [(forged.seq, forged.sig)], {}, [])
    payload = encode_batch(7, np.array([20, 21]), np.ones(n, bool), msgs, ev, other.sign_batch)
    batch, dropped = goal_side.reader.open(payload, (20, 24))
    assert not batch.sent.any() and dropped == Counter(seq_token=2)


@pytest.mark.parametrize(
    "lists",
    [
        [[[0, bytes(64)]], [], []],  # a token of seq 0
        [[[1, bytes(63)]], [], []],  # a short signature
        [[], [[99, b"core", bytes(64)]], []],  # a proof for a robot not in the batch
        [[], [], [[b"", bytes(64)]]],  # an empty cert
        [[], [], [[b"c", bytes(64)]] * 3],  # more certs than rows
        [[], []],
    ],
)
def test_malformed_evidence_refuses_the_batch(lists: list[object]) -> None:
    cols = [b"\x0a\0\0\0\x0b\0\0\0", b"\1\1", b"\0\0", bytes(16), bytes(16), bytes(8), bytes(16), b"\0\0"]
    fields = [b"SB", 2, 1, *cols, b"\xff\xff\xff\xff" * 2, lists, bytes(64)]
    with pytest.raises(BatchError):
        decode_batch(msgpack.packb(fields), 10, 11)


def test_statebus_gets_a_packed_neighbours_rows_as_the_envelopes_they_stand_for(tmp_path: Path) -> None:
    """lone_rows: each watched row with its cert as its signed core and its token; vouched for by the
    batch's signer when its next hop is of that signer, left to the robot's claim check (with the
    proof the row carries) when its next hop is a robot alone."""
    parts = [list(range(10, 15)), [30]]
    packed, lone = _signers(tmp_path, parts, 10)
    reader = lone.reader
    lone_core = lone.sign_core(
        encode_core(30, encode(StateMessage(6, SafetyClass.S, 1.0, None, 1, 2, False)), 10, [12, 13])
    )
    n = 5
    msgs = Messages.empty(n)
    msgs.cls[:] = 0
    msgs.cost[:] = [0.0, 1.0, 2.0, 1.5, 9.0]
    msgs.hops[:] = [0, 1, 2, 2, 3]
    msgs.seq[:] = 2
    nxt = np.array([-1, 10, 11, 30, 13], np.int64)
    cert = packed.sign_core(encode_core(12, encode(msgs.message(2, 7)), 11, [11, 30]))
    token = packed.token(2)
    assert token is not None
    ev = Evidence(nxt, [(token.seq, token.sig)], {13: lone_core}, [cert])
    payload = encode_batch(7, np.arange(10, 15), np.ones(n, bool), msgs, ev, packed.sign_batch)
    entries, dropped = reader.lone_rows(payload, (10, 14), {10, 12, 13})
    assert not dropped
    got = dict(entries)
    assert sorted(got) == [10, 12, 13]
    assert got[12].core == cert.core and got[12].sig == cert.sig and got[12].advert.heard == {11, 30}
    assert got[12].vouched and got[12].token == token  # next hop 11: the batch's own signer's
    assert not got[10].vouched  # the goal: the claim rule's goal check
    assert not got[13].vouched and got[13].proof == lone_core  # through robot 30, alone
    assert got[13].advert.msg.cost == 1.5 and got[13].advert.next_hop == 30


class ForgingNet(MemoryBatchNet):
    """A packed process whose every row claims a cheap route through robot `alone`, each carrying a
    made-up core of that robot (cost 0.25, hearing everybody) signed with the process's own key."""

    def __init__(self, bus: Bus, runs: list[Run], signer: BatchSigner, alone: int) -> None:
        super().__init__(bus, runs)
        self.signer, self.alone = signer, alone

    def publish_state(self, run: Run, payload: bytes) -> None:
        if run[1] > run[0]:
            b = decode_batch(payload, *run)
            assert b.evidence is not None
            routed = ~np.isnan(b.msgs.cost) & (b.msgs.cost > 0)
            b.msgs.cost[routed], b.msgs.hops[routed] = 0.5, 1
            nxt = np.where(routed, self.alone, b.evidence.next_hop)
            proofs = {}
            for k in np.flatnonzero(routed).tolist():
                fake = StateMessage(b.round - 1, SafetyClass.S, 0.25, None, 0, int(b.msgs.seq[k]), False)
                core = encode_core(self.alone, encode(fake), 0, range(200))
                proofs[int(b.ids[k])] = (core, self.signer.key.sign(b"anything" + core))
            ev = b.evidence._replace(next_hop=nxt, proofs=proofs)
            payload = encode_batch(b.round, b.ids, b.sent, b.msgs, ev, self.signer.sign_batch)
        super().publish_state(run, payload)


@pytest.mark.slow
def test_a_forged_proof_of_a_robot_alone_is_refused_by_its_signature(tmp_path: Path) -> None:
    """The claims pass the claim rule against the proofs they carry, but those proofs are not signed by
    the robot alone's key: refused (proof_signature), and no honest robot takes the route."""
    world = World(parse_scenario(random_scenario(1, 60, 1.0, 0.0, "euclidean", False)))
    ref = plan(world, world.scenario.obj, world.scenario.cost, world.scenario.goal)
    ids = world.robot_ids()
    parts = [ids[:30], [ids[30]], ids[31:]]
    signers = _signers(tmp_path, parts, world.scenario.goal)
    bus = Bus()
    nets = [
        MemoryBatchNet(bus, id_spans(parts[0])),
        MemoryBatchNet(bus, id_spans(parts[1])),
        ForgingNet(bus, id_spans(parts[2]), signers[2], ids[30]),
    ]
    costs = asyncio.run(_plan_packed(world, parts, 2 * ref.hop_depth + 10, signers=signers, nets=nets))
    honest = _SWARMS[-1][0]
    assert honest.bad["proof_signature"] > 0
    for rid in parts[0]:
        truth = ref.robots[rid].cost
        assert costs[rid] is None or truth is None or costs[rid] >= truth * (1 - 1e-9), rid


class NoNextHopNet(MemoryBatchNet):
    """A packed process whose rows claim costs without naming a next hop, from its first batch on."""

    def __init__(self, bus: Bus, runs: list[Run], signer: BatchSigner) -> None:
        super().__init__(bus, runs)
        self.signer = signer

    def publish_state(self, run: Run, payload: bytes) -> None:
        if run[1] > run[0]:
            b = decode_batch(payload, *run)
            assert b.evidence is not None
            b.msgs.cls[:], b.msgs.theta[:], b.msgs.cost[:], b.msgs.hops[:] = 0, np.nan, 1.0, 1
            ev = b.evidence._replace(next_hop=np.full(len(b.ids), -1, np.int64))
            payload = encode_batch(b.round, b.ids, b.sent, b.msgs, ev, self.signer.sign_batch)
        super().publish_state(run, payload)


def test_claims_without_a_next_hop_are_refused_from_the_first_round(tmp_path: Path) -> None:
    world = World(parse_scenario(random_scenario(2, 30, 1.0, 0.0, "euclidean", False)))
    ids = world.robot_ids()
    parts = [ids[:15], ids[15:]]
    signers = _signers(tmp_path, parts, world.scenario.goal)
    bus = Bus()
    nets = [MemoryBatchNet(bus, id_spans(parts[0])), NoNextHopNet(bus, id_spans(parts[1]), signers[1])]
    asyncio.run(_plan_packed(world, parts, 5, signers=signers, nets=nets))
    assert _SWARMS[-1][0].bad["no_next_hop"] > 0
