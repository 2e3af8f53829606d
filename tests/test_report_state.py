"""Reports held against the robots' signed state (deploy/observe/signed/): an observer given the roster
refuses a report that the reporter's signed state contradicts, and never an honest one.

Honest: the real runtimes in memory, signed (robots alone with their signers on the in-memory bus;
packed processes with delta batches, message loss, a robot killed and a door closing, a robot alone of
its own and one between the gaps of a process's ids; the paper's and the swept model), every state and
report they put replayed into a SwarmView with the check, in the order put, with the states held
back a few puts, with the reports held back, and with states lost: nothing refused, and the
comparisons made. The attack: forged reports (cost, next hop, hops, class; per bin) at the rounds the
states speak for, before and after the state that refutes them: refused or dropped, counted, and
the honest report held in the end; a forged state that fails its signature is dropped, the honest
report stands."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
from test_packed import Bus, MemoryBatchNet, WorldSensors, _signers
from test_packed_swept import SWEPT
from test_swept_node import swept_world
from test_zenoh_swept import signers_of

from agent.core.synchronizer import SyncConfig
from agent.core.types import Mission, NodeReport, SafetyClass
from agent.protocol.keys import id_spans
from agent.protocol.report_batch import decode_report_batch, is_report_batch
from agent.protocol.reports import Report, Stats, decode_report, encode_report
from agent.run.agent import AgentConfig
from agent.run.memnet import MemoryBus
from agent.run.packed.loop import packed_kind
from agent.signing.envelope import encode_core, encode_envelope, sign_core
from agent.signing.material import Roster, SigningKey, write_signing_material
from agent.signing.signers import LoneSigner
from deploy.launch.memory.asyncmem import run_async_memory
from deploy.observe.signed.paper import PAPER_STATE
from deploy.observe.signed.state import (
    Said,
    StateCheck,
    contradicted,
    lone_verdict,
    row,
    said,
)
from deploy.observe.signed.swept import SWEPT_STATE
from deploy.observe.view import SwarmView
from sim_world.generated_worlds import generated_with_path
from sim_world.scenario import parse_scenario
from sim_world.world import World
from tests.worlds import random_scenario

Put = tuple[str, tuple[int, int], bytes]  # ("state" | "report", run, payload)
STATS = Stats(0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, None, None)


# --- the windows a report speaks for -----------------------------------------------------------------


def test_a_robot_alones_report_speaks_for_its_cost_from_changed_and_its_class_from_its_node_part() -> None:
    honest = row((2.0,), (5,), (3,), 1, 0.5, 4095)
    r = (40, 36, 30)  # round, node part's round, changed
    for s_round, lie in [(30, row((1.0,), (5,), (3,), 1, 0.5, 4095)), (33, row((2.0,), (6,), (3,), 1, 0.5, 4095)),
                         (36, row((2.0,), (5,), (3,), 0, None, 4095)), (40, row((2.0,), (5,), (4,), 1, 0.5, 4095))]:  # fmt: skip
        assert lone_verdict(s_round, lie, *r, honest) == (True, True), s_round
        assert lone_verdict(s_round, honest, *r, honest)[0] is False
    # outside its windows a report says nothing: before `changed`, after its round, hops between
    assert lone_verdict(29, row((1.0,), (5,), (3,), 1, 0.5, 4095), *r, honest) == (False, False)
    assert lone_verdict(41, row((1.0,), (5,), (3,), 1, 0.5, 4095), *r, honest) == (False, False)
    assert (
        lone_verdict(33, row((2.0,), (5,), (3,), 0, None, 4095), *r, honest)[0] is False
    )  # before node part
    assert lone_verdict(38, row((2.0,), (5,), (9,), 1, 0.5, 4095), *r, honest)[0] is False  # hops unreported
    assert row((None,), (-1,), (0,), 2, None, 4095)[2] == (-1,)  # no route: no hops
    assert row((1.0,), (3,), (5000,), 0, None, 4095)[2] == (4095,)  # the wire's 12 bits


def test_a_packed_rows_report_speaks_for_every_column_from_its_row() -> None:
    def one(cost: float, nxt: int, hops: int, cls: int) -> Said:
        return said(([cost], [nxt], [hops], [cls], [math.nan]), 1, 4095)

    honest = one(2.0, 5, 3, 0)
    rounds = (np.array([40]), np.array([36]), np.array([30]))  # round, the row's round, changed
    for lo, hi, lie in [
        (36, 36, one(2.0, 5, 4, 0)),
        (38, 50, one(2.0, 5, 3, 1)),
        (20, 31, one(1.0, 5, 3, 0)),
    ]:
        bad, _ = contradicted(np.array([lo]), np.array([hi]), lie, *rounds, honest)
        assert bad[0], (lo, hi)
    bad, agreed = contradicted(np.array([37]), np.array([45]), honest, *rounds, honest)
    assert not bad[0] and agreed[0]
    for lo, hi in [(41, 45), (10, 29)]:  # its state said nothing of the report's rounds
        assert not contradicted(np.array([lo]), np.array([hi]), one(0.0, 1, 1, 2), *rounds, honest)[0][0]
    assert not contradicted(np.array([20]), np.array([33]), one(2.0, 5, 3, 1), *rounds, honest)[0][0]


# --- recording the real runtimes -----------------------------------------------------------------------


class Tape(MemoryBus):
    """The in-memory bus of robots alone, every state and report put kept in order."""

    def __init__(self, **kw: Any) -> None:
        self.tape: list[Put] = []
        super().__init__(**kw)

    def _deliver(self, sender: int, payload: bytes) -> None:
        self.tape.append(("state", (sender, sender), payload))
        super()._deliver(sender, payload)

    @property  # type: ignore[override]
    def on_report(self) -> Callable[[int, bytes], None]:
        return self._recorded

    @on_report.setter
    def on_report(self, f: Callable[[int, bytes], None] | None) -> None:
        def recorded(rid: int, payload: bytes) -> None:
            self.tape.append(("report", (rid, rid), payload))
            if f is not None:
                f(rid, payload)

        self._recorded = recorded


class TapeNet(MemoryBatchNet):
    """A packed process's in-memory transport that keeps what it puts."""

    def __init__(self, bus: Bus, runs: list[tuple[int, int]], tape: list[Put]) -> None:
        super().__init__(bus, runs)
        self.tape = tape

    def publish_state(self, run: tuple[int, int], payload: bytes) -> None:
        self.tape.append(("state", run, payload))
        super().publish_state(run, payload)

    def publish_report(self, run: tuple[int, int], payload: bytes) -> None:
        self.tape.append(("report", run, payload))
        super().publish_report(run, payload)


def _lone_tape(
    world: World, tmp: Path, rounds: int, signers: dict[int, Any] | None = None
) -> tuple[list[Put], Roster]:
    """Robots alone until each has run `rounds` rounds (settled, and rounds after it)."""
    ids = world.robot_ids()
    if signers is None:
        roster = Roster.load(write_signing_material(tmp, [(f"robot-{i}", [i]) for i in ids], "default"))
        signers = {i: LoneSigner(i, roster, SigningKey.load(tmp / f"robot-{i}.sign"), world.scenario.goal)
                   for i in ids}  # fmt: skip
    bus = Tape()  # what the observer loses, replay() loses
    cfg = AgentConfig(sync=SyncConfig(timeout=60.0))

    def until(agents: Any) -> bool:
        return all(a.report is not None and a.report.round >= rounds for a in agents.values())

    out = asyncio.run(
        run_async_memory(world, world.scenario.mission, config=cfg, bus=bus, signers=signers, until=until)
    )
    assert out.converged
    return bus.tape, next(iter(signers.values())).roster


def _packed_tape(
    world: World, parts: list[list[int]], tmp: Path, rounds: int, events=None
) -> tuple[list[Put], Roster]:  # type: ignore[no-untyped-def]
    scn = world.scenario
    mission = Mission(scn.obj, scn.cost, scn.goal)
    signers = _signers(tmp, parts, scn.goal)
    bus, tape = Bus(), []
    # the killed robot is dropped by its neighbours then; a report batch every round, however fast
    config = AgentConfig(sync=SyncConfig(timeout=1.0), change_gap=0.0)
    swarm = [packed_kind(mission)(ids, mission, TapeNet(bus, id_spans(ids), tape), WorldSensors(world, ids),
                                  config, signer=s) for ids, s in zip(parts, signers, strict=True)]  # fmt: skip

    async def go() -> None:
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
                await asyncio.sleep(0.005)
            for a in swarm:
                a.stop()

    asyncio.run(go())
    return tape, signers[0].reader.roster


def _view(world: World, roster: Roster, reader: Any = PAPER_STATE) -> SwarmView:
    scn = world.scenario
    truth = {"v": 1, "scenario": scn.to_json(), "ops": [], "version": 0, "sv": {}, "started": True}
    view = SwarmView(truth)
    view.check = StateCheck(reader, roster, scn.goal)
    return view


def replay(view: SwarmView, tape: list[Put], *, lag: int = 0, lose: int = 0) -> None:
    """Every put into the view as the monitor takes it: lag > 0 holds each state back that many puts,
    lag < 0 each report; lose > 0 loses every lose-th state."""
    order = sorted(
        range(len(tape)), key=lambda k: k + (max(lag, 0) if tape[k][0] == "state" else max(-lag, 0))
    )
    check = view.check
    assert check is not None
    for t, k in enumerate(order):
        kind, (lo, hi), payload = tape[k]
        now = t * 1e-3
        if kind == "report":
            if lo == hi and not is_report_batch(payload):
                view.on_report(lo, payload, now)
            else:
                view.on_report_batch(lo, hi, decode_report_batch(payload, lo, hi), now)
        elif lose and k % lose == 0:
            continue
        elif lo == hi:
            view.drop(check.on_state(lo, payload))
        else:
            view.drop(check.on_batch(lo, hi, payload))


def _honest(view: SwarmView) -> None:
    assert view.check is not None
    assert "signed_state" not in view.refused and not view.check.refused, (view.refused, view.check.refused)


# --- honest runs are never refused ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def lone(tmp_path_factory: pytest.TempPathFactory) -> tuple[World, list[Put], Roster]:
    world = World(parse_scenario(generated_with_path(30, 2)))
    tape, roster = _lone_tape(
        world, tmp_path_factory.mktemp("lone"), 140
    )  # past 128: rounds wrap on the wire
    return world, tape, roster


@pytest.mark.parametrize(("lag", "lose"), [(0, 0), (5, 0), (-5, 0), (0, 7), (3, 5)])
def test_honest_robots_alone_are_never_refused(lone, lag: int, lose: int) -> None:  # type: ignore[no-untyped-def]
    world, tape, roster = lone
    view = _view(world, roster)
    replay(view, tape, lag=lag, lose=lose)
    _honest(view)
    assert view.check is not None and view.check.compared > 10 * len(world.robot_ids())
    assert set(view.reports) == set(world.robot_ids())


def _events(world: World, victim: int) -> Callable[[list[Any], int], None]:
    def events(swarm: list[Any], at: int) -> None:  # as tests/test_delta_batches.py: loss, a kill, a door
        if at == 3:
            for a in swarm:
                for rid in a.nodes.ids.tolist()[::7]:
                    a._on_control(rid, msgpack.packb({"loss": 0.3, "seed": 1}))
        if at in (12, 20):
            if at == 12:
                world.remove_robot(victim)
            else:
                world.set_door("d", True)
            for a in swarm:
                a._on_control(victim, msgpack.packb({"kill": True}))
                a.sensors.on_change(set(a.nodes.ids.tolist()) | {victim})
        if at == 30:
            for a in swarm:
                for rid in a.nodes.ids.tolist():
                    a._on_control(rid, msgpack.packb({"loss": 0.0}))

    return events


@pytest.fixture(scope="module")
def packed(tmp_path_factory: pytest.TempPathFactory) -> tuple[World, list[Put], Roster, list[int]]:
    world = World(parse_scenario(random_scenario(1, 60, 1.0, 1, "euclidean", False)))
    ids = world.robot_ids()
    parts = [ids[:20], [*ids[20:40], ids[41]], ids[42:], [ids[40]]]  # a gap (robot 40 alone) in the second
    lossy = [rid for part in parts if len(part) > 1 for rid in part[::7]]
    tape, roster = _packed_tape(
        world, parts, tmp_path_factory.mktemp("packed"), 4 * len(ids), _events(world, ids[25])
    )
    return world, tape, roster, lossy


@pytest.mark.parametrize(("lag", "lose"), [(0, 0), (2, 0), (-2, 0), (0, 4)])
def test_honest_packed_processes_are_never_refused(packed, lag: int, lose: int) -> None:  # type: ignore[no-untyped-def]
    world, tape, roster, lossy = packed
    view = _view(world, roster)
    check = view.check
    assert check is not None
    check._fit(max(world.robot_ids()))
    check.lossy[lossy] = (
        True  # the monitor hears the loss on their control keys (deploy/observe/signed/state.py)
    )
    replay(view, tape, lag=lag, lose=lose)
    _honest(view)
    assert check.compared > 10 * len(world.robot_ids())


def test_message_loss_unknown_to_the_monitor_is_told_by_the_processes_own_counts(packed) -> None:  # type: ignore[no-untyped-def]
    """Without the control messages, the loss shows in the report batches' `lost` and the full
    batches' unsent rows: nothing refused."""
    world, tape, roster, _ = packed
    view = _view(world, roster)
    replay(view, tape)
    _honest(view)


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> tuple[World, list[Put], Roster]:
    """Packed processes without loss: every delta tells of the rows it leaves out."""
    world = World(parse_scenario(random_scenario(1, 60, 1.0, 1, "euclidean", False)))
    ids = world.robot_ids()
    tape, roster = _packed_tape(world, [ids[:30], ids[30:]], tmp_path_factory.mktemp("clean"), 60)
    return world, tape, roster


@pytest.mark.parametrize("lag", [0, 2, -2])
def test_honest_packed_processes_without_loss_are_never_refused_and_held_to_every_round(clean, lag) -> None:  # type: ignore[no-untyped-def]
    world, tape, roster = clean
    view = _view(world, roster)
    replay(view, tape, lag=lag)
    _honest(view)
    check = view.check
    assert check is not None
    ids = world.robot_ids()
    assert check.confirmed[ids].all() and check.inferred > 10 * len(ids)


# --- the attacks ---------------------------------------------------------------------------------------


def _reports_of(tape: list[Put], rid: int) -> list[tuple[int, Report]]:
    out, known = [], None
    for k, (kind, run, payload) in enumerate(tape):
        if kind == "report" and run == (rid, rid):
            rep = decode_report(payload, rid, known)
            assert rep is not None
            known = rep
            out.append((k, rep))
    return out


def _forged(rep: Report, rnd: int, changed: int, **lie: Any) -> bytes:
    node: NodeReport = rep.node._replace(round=rnd, **lie)
    return encode_report(node, changed=changed, sense_version=rep.sense_version, stats=STATS)


def test_forged_reports_of_a_robot_alone_are_refused_or_dropped_and_the_honest_one_stands(lone) -> None:  # type: ignore[no-untyped-def]
    world, tape, roster = lone
    goal = world.scenario.goal
    rid = next(
        i for i in world.robot_ids() if i != goal and _reports_of(tape, i)[-1][1].node.cost is not None
    )
    reps = _reports_of(tape, rid)
    k, last = reps[-4]
    r = last.round
    lies = [
        (k, _forged(last, r, max(0, r - 2), cost=0.0)),  # its state of round r is in: refused
        (k, _forged(last, r, last.changed, next_hop=goal if last.node.next_hop != goal else None)),
        (k, _forged(last, r, last.changed, hops=(last.node.hops or 0) + 5)),
        (k, _forged(last, r, last.changed, cls=SafetyClass.U if last.node.cls is not SafetyClass.U else SafetyClass.S)),
        (k, _forged(last, r + 1, r + 1, cost=0.0)),  # ahead of its state: dropped once that comes
    ]  # fmt: skip
    forged = list(tape)
    for at, payload in reversed(lies):
        forged.insert(at + 1, ("report", (rid, rid), payload))
    view = _view(world, roster)
    replay(view, forged)
    assert view.refused["signed_state"] == len(lies), view.refused
    assert not view.check.refused  # type: ignore[union-attr]
    final = view.reports[rid]
    assert final.node.cost == reps[-1][1].node.cost and final.node.next_hop == reps[-1][1].node.next_hop


def test_a_forged_state_that_fails_its_signature_is_dropped_and_the_report_stands(lone, tmp_path) -> None:  # type: ignore[no-untyped-def]
    world, tape, roster = lone
    rid = next(i for i in world.robot_ids() if i != world.scenario.goal)
    k, last = _reports_of(tape, rid)[-1]
    j = max(j for j in range(k) if tape[j][:2] == ("state", (rid, rid)))  # its state of the report's round
    from agent.core.paper.wire import encode
    from agent.core.types import StateMessage

    msg = StateMessage(last.round, last.node.cls, 0.0, last.node.theta_d, 1)
    core = encode_core(rid, encode(msg), None, last.node.neighbors)
    stranger = SigningKey.generate()  # not robot rid's key
    bad = encode_envelope(sign_core(stranger, roster, core), None, None)
    forged = [*tape[:j], ("state", (rid, rid), bad), *tape[j : k + 1]]  # then its own state is a repeat
    view = _view(world, roster)
    replay(view, forged)
    assert view.check is not None and view.check.refused["state_signature"] == 1
    assert "signed_state" not in view.refused and view.reports[rid].round == last.round


@pytest.mark.parametrize("ahead", [False, True])
def test_a_forged_report_batch_row_is_dropped_counted_and_never_held(clean, ahead: bool) -> None:  # type: ignore[no-untyped-def]
    """A packed process's certificate puts a report batch whose row for one robot says cost 0 since
    the round it last changed; the next honest batch of the process is then not taken (it is not
    newer). With `ahead`, it claims a change in its own round (no state of it yet): dropped once the
    next state batch comes."""
    world, tape, roster = clean
    run = next(r for _, r, _ in tape if r[1] > r[0])
    batches = [k for k, (kind, r, _) in enumerate(tape) if kind == "report" and r == run]

    def costs(k: int) -> np.ndarray:
        return np.frombuffer(msgpack.unpackb(tape[k][2], raw=False)["c"], "<f8")

    i = max(i for i in range(len(batches) - 3) if np.any(costs(batches[i]) > 0))  # a late batch with a row
    k, nxt = batches[i], batches[i + 1]
    m = msgpack.unpackb(tape[k][2], raw=False)
    ids = np.frombuffer(m["id"], "<i4")
    cost = costs(k).copy()
    at = int(np.flatnonzero(cost > 0)[0])
    victim = int(ids[at])
    cost[at] = 0.0
    rnd = msgpack.unpackb(tape[nxt][2], raw=False)["r"]  # the next batch's round: taken before it
    changed = np.frombuffer(m["ch"], "<i4").copy()
    if ahead:
        changed[at] = rnd
    forged = m | {"c": cost.tobytes(), "r": rnd, "ch": changed.tobytes()}
    tape = [*tape[:nxt], ("report", run, msgpack.packb(forged, use_bin_type=True)), *tape[nxt:]]
    view = _view(world, roster)
    held_lie = []
    for t in range(len(tape)):
        replay(view, tape[t : t + 1])
        rep = view.reports.get(victim)
        held_lie.append(rep is not None and rep.node.cost == 0.0)
    assert view.refused["signed_state"] == 1
    assert sum(held_lie) <= (3 if ahead else 0), sum(held_lie)  # until the state batch of its round


# --- the swept model ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def swept_lone(tmp_path_factory: pytest.TempPathFactory) -> tuple[World, list[Put], Roster]:
    _, world = swept_world(generated_with_path(24, 4), SWEPT)
    tmp = tmp_path_factory.mktemp("swept")
    tape, roster = _lone_tape(world, tmp, 20, signers_of(world, tmp))
    return world, tape, roster


@pytest.mark.parametrize("lag", [0, 4, -4])
def test_honest_swept_robots_alone_are_never_refused_and_a_lie_in_a_bin_is(swept_lone, lag: int) -> None:  # type: ignore[no-untyped-def]
    world, tape, roster = swept_lone
    view = _view(world, roster, SWEPT_STATE)
    replay(view, tape, lag=lag)
    _honest(view)
    assert view.check is not None and view.check.compared > 5 * len(world.robot_ids())
    goal = world.scenario.goal
    rid = next(
        i for i in world.robot_ids() if i != goal and _reports_of(tape, i)[-1][1].node.cost is not None
    )
    k, last = _reports_of(tape, rid)[-1]
    plan = last.plan
    assert plan is not None
    lie = plan._replace(costs=tuple(None if c is None else 0.0 for c in plan.costs))
    payload = encode_report(lie, changed=last.changed, sense_version=last.sense_version, stats=STATS)
    view = _view(world, roster, SWEPT_STATE)
    replay(view, [*tape[: k + 1], ("report", (rid, rid), payload)])
    assert view.refused["signed_state"] == 1


def test_honest_packed_swept_processes_are_never_refused(tmp_path) -> None:  # type: ignore[no-untyped-def]
    _, world = swept_world(generated_with_path(40, 3), SWEPT)
    ids = world.robot_ids()
    parts = [ids[:20], ids[20:39], [ids[39]]]
    tape, roster = _packed_tape(world, parts, tmp_path, 20)
    view = _view(world, roster, SWEPT_STATE)
    replay(view, tape, lag=2)
    _honest(view)
    assert view.check is not None and view.check.confirmed.sum() > len(ids) // 2
