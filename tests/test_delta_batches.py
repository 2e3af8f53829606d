"""Delta batches (agent/run/packed/delta.py) against full batches, the simple path: what a receiver holds
from a publisher must be what full batches give it, under loss, whole batches lost, receivers that
lag, robots leaving, a door closing mid-run and signed mode; in the paper model and the swept one."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import msgpack
import numpy as np
import pytest

from agent.core.columns import SM_CODE, U_CODE
from agent.core.paper.batch import BatchNodes
from agent.core.paper.batch_wire import decode_batch, encode_batch
from agent.core.paper.columns import Messages
from agent.core.swept.batch_wire import decode_swept_batch, encode_swept_batch
from agent.core.swept.columns import SweptColumns
from agent.core.swept.place import BINS, step_scans
from agent.run.packed import delta
from agent.run.packed.delta import Chain, Outbox, members
from agent.run.packed.held import Held, Sample
from sim_world.reference.paper import plan
from sim_world.reference.swept import plan as plan_swept
from sim_world.reference.swept import swept_mismatches
from sim_world.scenario import parse_scenario
from sim_world.world import World
from tests.test_packed import _SWARMS, _plan_packed, _signers
from tests.twins import hinted
from tests.worlds import random_scenario


def _said(rng: np.random.Generator, n: int, before: Messages | None) -> Messages:
    """Messages of n robots, about a fifth of them changed from `before`."""
    cls = rng.choice([0, SM_CODE, U_CODE], n).astype(np.int8)
    fresh = Messages(
        cls,
        np.where((rng.random(n) < 0.2) | (cls == U_CODE), np.nan, rng.integers(0, 4, n) * 0.5),
        np.where(cls == SM_CODE, rng.integers(0, 3, n) * 0.5, np.nan),
        rng.integers(0, 3, n).astype(np.int64),
        rng.integers(0, 2, n).astype(np.int64),
        rng.random(n) < 0.1,
    )
    if before is None:
        return fresh
    keep = rng.random(n) < 0.8
    out = fresh.copy()
    out.put(np.flatnonzero(keep), before.take(np.flatnonzero(keep)))
    return out


_BEAMS = 6


def _swept_said(rng: np.random.Generator, n: int, before: SweptColumns | None) -> SweptColumns:
    """Swept messages of n robots (per bin costs and hops, beams), about a fifth changed from `before`."""
    costs = np.where(rng.random((n, BINS)) < 0.3, np.nan, rng.integers(0, 4, (n, BINS)) * 0.5)
    fresh = SweptColumns(
        costs,
        np.where(np.isnan(costs), 0, rng.integers(1, 4, (n, BINS))).astype(np.int64),
        rng.integers(0, 2, n).astype(np.int64),
        rng.random(n) < 0.1,
        step_scans(rng.integers(0, 3, (n, _BEAMS)).astype(np.uint16) * 500),
    )
    if before is None:
        return fresh
    keep = np.flatnonzero(rng.random(n) < 0.8)
    fresh.put(keep, before.take(keep))
    return fresh


class _Wire(NamedTuple):
    """A model's messages and batches, as the test below drives them."""

    said: Callable[[np.random.Generator, int, Any], Any]
    encode: Callable[..., bytes]  # (round, ids, sent, msgs, base=)
    decode: Callable[[bytes, int, int], Any]
    empty: Callable[[int], Any]


_WIRES = {
    "paper": _Wire(_said, encode_batch, decode_batch, Messages.empty),
    "swept": _Wire(
        _swept_said, encode_swept_batch, decode_swept_batch, lambda n: SweptColumns.empty(n, _BEAMS)
    ),
}


def _holder(wire: _Wire = _WIRES["paper"]) -> tuple[Held[Any], dict[int, np.ndarray]]:
    return Held(wire.empty), {}


def _hold(held: Held[Any], ids_of: dict[int, np.ndarray], sample: Sample[Any]) -> None:
    """Packed._hold for one source (0)."""
    ids_of[0], gone = members(ids_of.get(0), sample)
    if len(gone):
        held.clear(gone)
    held.put(sample.ids, sample.sent, sample.msgs)


@pytest.mark.parametrize(
    ("model", "seed"), [*(("paper", k) for k in range(12)), *(("swept", k) for k in range(6))]
)
def test_a_receiver_of_delta_batches_holds_what_full_batches_give(model: str, seed: int) -> None:
    """A publisher's rounds with changing rows, losses of single messages, a robot leaving; a receiver
    that gets every batch (a few lost whole, full ones too, fewer in a row than the span) and holds at its own pace
    the newest one it has (or the oldest), as the synchronizer hands it on: after each hold it holds,
    from every robot, its newest message of the full batches received up to that one. That is what a
    robot alone holds from its neighbours (its synchronizer keeps each one's newest message), and
    what a receiver of full batches holds when it skips none."""
    wire = _WIRES[model]
    rng = np.random.default_rng(seed)
    ids = np.arange(100, 140, dtype=np.int64)
    outbox: Outbox[Any] = Outbox()
    chain: Chain[Any] = Chain()
    full, full_ids = _holder(wire)
    part, part_ids = _holder(wire)
    said: Any = None
    pending: list[tuple[Sample[Messages], Sample[Messages]]] = []  # (full, as delivered) not yet held
    lost_in_row = 0
    for rnd in range(1, 4 * delta.FULL_EVERY):
        if rnd in (40, 77, 101):  # a robot killed: it leaves the publisher's batches
            keep = np.flatnonzero(ids != ids[rng.integers(len(ids))])
            ids, said = ids[keep], None if said is None else said.take(keep)
        said = wire.said(rng, len(ids), said)
        sent = rng.random(len(ids)) > 0.1
        nxt = rng.integers(-1, 3, len(ids)).astype(np.int64) if model == "paper" else None
        always = np.zeros(len(ids), bool)
        pick, base = outbox.rows(rnd, ids, sent, said, nxt, always)
        if pick is None:
            payload = wire.encode(rnd, ids, sent, said)
        else:
            payload = wire.encode(rnd, ids[pick], np.ones(len(pick), bool), said.take(pick), base=base)
        whole = Sample(rnd, ids, sent, wire.decode(wire.encode(rnd, ids, sent, said), 100, 139).msgs)
        b = wire.decode(payload, 100, 139)
        assert not b.refused
        lost = lost_in_row < delta.SPAN - 1 and rng.random() < 0.15
        lost_in_row = lost_in_row + 1 if lost else 0
        if not lost:
            got = chain.take(0, Sample(b.round, b.ids, b.sent, b.msgs, None, None, b.base))
            pending.append((whole, got))
        if pending and rng.random() < 0.6:  # the receiver's round: the newest batch it has
            k = len(pending) - 1 if rng.random() < 0.7 else 0
            for whole, _ in pending[: k + 1]:  # every batch received up to the one held
                _hold(full, full_ids, whole)
            got = pending[k][1]
            del pending[: k + 1]
            _hold(part, part_ids, got)
            chain.held(0, got.round)
            top = int(max(ids.max(), 139))
            f_heard, f_msgs, _ = full.table(top)
            p_heard, p_msgs, _ = part.table(top)
            assert np.array_equal(f_heard, p_heard), rnd
            assert not np.any(f_msgs.differs(p_msgs)[f_heard]), rnd
    assert chain.gaps == 0


@pytest.mark.parametrize("seed", range(10))
def test_own_rows_held_with_the_touched_rows_are_those_held_comparing_every_row(seed: int) -> None:
    """Held.put_own, told the rows that may have changed since its last call (the batch core's), holds
    what Held.put holds comparing every row, and names the same changed rows, through lost messages
    (a row not sent is compared again the round after), other sources' rows, clears and a robot
    leaving (new ids: no rows named). Every changed row left out of the hint shows."""
    rng = np.random.default_rng(seed)
    ids = np.arange(100, 140, dtype=np.int64)
    told, plain, wrong = (Held(Messages.empty) for _ in range(3))
    said = _said(rng, len(ids), None)
    differed = 0
    for rnd in range(60):
        if rnd == 30:  # a robot leaves: its rows go, the others' positions move
            keep = np.flatnonzero(ids != 117)
            ids, said = ids[keep], said.take(keep)
            for h in (told, plain, wrong):
                h.clear(np.array([117], np.int64))
        new = _said(rng, len(ids), said)
        moved = np.flatnonzero(new.differs(said))
        touched = None if rnd in (0, 30) or rng.random() < 0.1 else np.union1d(moved, rng.choice(len(ids), 2))
        sent = rng.random(len(ids)) > 0.15
        told.put_own(ids, sent, new, touched=touched)
        plain.put(ids, sent, new)
        short = None if touched is None else np.setdiff1d(touched, moved[:1])
        wrong.put_own(ids, sent, new, touched=short)
        if rng.random() < 0.3:  # another source's rows
            other, theirs = np.arange(200, 210, dtype=np.int64), _said(rng, 10, None)
            for h in (told, plain, wrong):
                h.put(other, np.ones(10, bool), theirs)
        said = new
        t, p, w = told.table(220), plain.table(220), wrong.table(220)
        assert np.array_equal(t[0], p[0]) and not np.any(t[1].differs(p[1])), rnd
        assert np.array_equal(np.sort(t[2]), np.sort(p[2])), rnd
        differed += bool(np.any(w[1].differs(p[1])) or not np.array_equal(np.sort(w[2]), np.sort(p[2])))
    assert differed


def test_a_robot_alone_heard_twice_before_a_round_is_taken_as_it_came() -> None:
    """Its message of round 1 arrives before the round that would hold its round 0: the one filed is
    the message as received, envelope and all, so that signed mode checks its claim (a merge that
    dropped the envelope held the claim unchecked, and refused an honest proof as one of round 0)."""
    rng = np.random.default_rng(3)
    chain: Chain[Messages] = Chain()
    envelopes = [object(), object()]  # stand-ins: what matters is which one is filed
    samples = [Sample(r, np.array([7]), np.ones(1, bool), _said(rng, 1, None), None, e)  # type: ignore[arg-type]
               for r, e in enumerate(envelopes)]  # fmt: skip
    assert chain.take(7, samples[0]) is samples[0]
    assert chain.take(7, samples[1]) is samples[1]


def test_a_delta_over_more_lost_batches_than_its_span_heals_at_the_next_full_one() -> None:
    rng = np.random.default_rng(5)
    ids = np.arange(10, dtype=np.int64)
    outbox: Outbox[Messages] = Outbox()
    chain: Chain[Messages] = Chain()
    part, part_ids = _holder()
    said = None
    for rnd in range(1, 3 * delta.FULL_EVERY):
        said = _said(rng, len(ids), said)
        sent = np.ones(len(ids), bool)
        pick, base = outbox.rows(rnd, ids, sent, said, np.zeros(len(ids), np.int64), np.zeros(len(ids), bool))
        if 3 <= rnd < 3 + delta.SPAN + 1:
            continue  # lost
        sample = Sample(rnd, ids, sent, said.copy())
        if pick is not None:
            sample = Sample(rnd, ids[pick], sent[pick], said.take(pick), None, None, base)
        _hold(part, part_ids, chain.take(0, sample))
        chain.held(0, rnd)
        heard, msgs, _ = part.table(9)
        if pick is None and rnd > 3:
            assert heard.all() and not msgs.take(ids).differs(said).any()
    assert chain.gaps == 1


def test_a_delta_batch_round_trips_and_its_base_is_checked() -> None:
    msgs = Messages.empty(2)
    payload = encode_batch(9, np.array([3, 5]), np.ones(2, bool), msgs, base=7)
    b = decode_batch(payload, 0, 10)
    assert (b.round, b.base, b.ids.tolist()) == (9, 7, [3, 5])
    assert (
        decode_batch(encode_batch(9, np.array([3]), np.ones(1, bool), Messages.empty(1)), 0, 10).base is None
    )
    fields = msgpack.unpackb(payload, raw=True)
    for bad in (9, 10, -1, "x"):
        forged = msgpack.packb([*fields[:3], bad, *fields[4:]])
        with pytest.raises(ValueError, match="base"):
            decode_batch(forged, 0, 10)


def _run(world: World, parts: list[list[int]], rounds: int, tmp_path: Path | None, events) -> dict:  # type: ignore[no-untyped-def]
    signers = None if tmp_path is None else _signers(tmp_path, parts, world.scenario.goal)
    return asyncio.run(_plan_packed(world, parts, rounds, signers=signers, events=events))


def _planned(swarm, world: World, model: str) -> dict[int, tuple[float | None, ...]]:  # type: ignore[no-untyped-def]
    """Every robot's costs (swept: per bin) after the run, each checked against the reference of the
    world as it ends."""
    scn = world.scenario
    if model == "paper":
        ref = plan(world, scn.obj, scn.cost, scn.goal)
        out: dict[int, tuple[float | None, ...]] = {}
        for a in swarm:
            for k, rid in enumerate(a.nodes.ids.tolist()):
                c = float(a._last.said.cost[k])
                out[rid] = (None if math.isnan(c) else c,)
        for rid, truth in ref.robots.items():
            want = None if truth.cost is None else pytest.approx(truth.cost, rel=1e-9)
            assert out[rid] == (want,), rid
        return out
    reports = {
        rid: a._last.report(a.nodes, k, a.sync.round)
        for a in swarm
        for k, rid in enumerate(a.nodes.ids.tolist())
    }
    ref_swept = plan_swept(world, scn.obj, scn.cost, scn.goal)
    assert ref_swept.cost is not None and swept_mismatches(reports, ref_swept) == []
    return {rid: r.costs for rid, r in reports.items()}


@pytest.mark.parametrize(
    ("model", "seed", "signed"),
    [("paper", 0, False), ("paper", 1, True), ("paper", 2, False), ("paper", 3, True),
     ("swept", 0, False), ("swept", 1, True)],
)  # fmt: skip
def test_packed_processes_on_delta_batches_plan_what_full_batches_plan(
    model: str, seed: int, signed: bool, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Three packed processes (one with a gap: a robot alone between its ids), message loss on a few
    robots, one robot killed and the door closing mid-run, in either model: the same costs (swept:
    every bin's) with delta batches as with full batches only, both the reference's for the world as
    it ends; and nothing refused but what the door's closing makes stale for a moment."""
    scn = random_scenario(seed, 60, [0.0, 1.0, 0.5, 2.0][seed], seed % 2, "euclidean", False)
    scn["cost"]["model"] = model

    def once(full_every: int, where: Path | None) -> dict[int, tuple[float | None, ...]]:
        monkeypatch.setattr(delta, "FULL_EVERY", full_every)
        world = World(parse_scenario(scn))
        ids = world.robot_ids()
        parts = [ids[:20], [*ids[20:40], ids[42]], [*ids[40:42], *ids[43:]]]
        victim = ids[25]

        def events(swarm, at: int) -> None:  # type: ignore[no-untyped-def]
            if at == 3:
                for a in swarm:
                    for rid in a.nodes.ids.tolist()[::7]:
                        a._on_control(rid, msgpack.packb({"loss": 0.3, "seed": seed}))
            if at in (12, 20):  # a robot killed (it leaves the world), the door closing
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

        _run(world, parts, 4 * len(ids), where, events)
        for a in _SWARMS[-1]:  # (offers of a class the door's closing refutes, for a round or two)
            assert set(a.bad) <= {"class_witness"}, a.bad
        costs = _planned(_SWARMS[-1], world, model)
        assert victim not in costs
        return costs

    full = once(1, tmp_path / "full" if signed else None)
    # The runs below also hold every per-round pass that follows the batch core's touched rows to the
    # same pass over every row, and the core to its rows (tests/twins.py).
    checked = hinted(monkeypatch)
    # 10**6: after the first rounds, deltas only, so that no full batch heals what a wrong delta did
    for every in (delta.FULL_EVERY, 10**6):
        part = once(every, tmp_path / f"delta-{every}" if signed else None)
        assert full.keys() == part.keys()
        for rid, costs in full.items():
            assert len(costs) == len(part[rid]), rid
            for a, b in zip(costs, part[rid], strict=True):
                assert (a is None) == (b is None) and (a is None or math.isclose(a, b)), rid
    assert min(checked.values()) > 20 and len(checked) == 4, checked  # every pass had rows to follow


@pytest.mark.parametrize("left_out", ["core", "held"])
def test_a_changed_row_left_out_of_the_touched_rows_fails_the_checks(
    left_out: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The checks of the run above (tests/twins.py) catch a wrong hint: the batch core's touched rows,
    or the rows the held table compares, less one."""
    if left_out == "core":
        step = BatchNodes._round

        def short_round(self: BatchNodes, *args: Any) -> Any:
            out = step(self, *args)
            if self.touched is not None and len(self.touched) > 1:
                self.touched = self.touched[1:]
            return out

        monkeypatch.setattr(BatchNodes, "_round", short_round)
    else:
        put = Held.put

        def short_put(self: Held[Any], ids: Any, sent: Any, msgs: Any, maybe: Any = None) -> None:
            put(self, ids, sent, msgs, None if maybe is None or len(maybe) < 2 else maybe[1:])

        monkeypatch.setattr(Held, "put", short_put)
    with pytest.raises(ExceptionGroup) as caught:
        test_packed_processes_on_delta_batches_plan_what_full_batches_plan(
            "paper", 0, False, tmp_path, monkeypatch
        )
    assert caught.group_contains(AssertionError)


def test_a_source_is_partial_from_a_gap_to_its_next_full_batch_and_its_hearers_are_not_settled() -> None:
    """A newcomer's first batches of a source are deltas over rounds it never heard: until a full one
    comes, some of the rows it holds may be missing, so the robots that hear that source count as
    changed (agent/run/packed/loop.py), however many of the source's full batches were lost."""
    ids = np.arange(10, dtype=np.int64)
    chain: Chain[Messages] = Chain()
    said = _said(np.random.default_rng(1), len(ids), None)
    rows = np.arange(3, dtype=np.int64)

    def delta_of(rnd: int) -> Sample[Messages]:
        return Sample(rnd, ids[rows], np.ones(3, bool), said.take(rows), None, None, rnd - delta.SPAN)

    for rnd in (7, 8, 9):  # the newcomer's first batches: deltas; the full ones between were lost
        chain.take(~0, delta_of(rnd))
        chain.held(~0, rnd)
        assert chain.partial == {~0}
    chain.take(~0, Sample(10, ids, np.ones(len(ids), bool), said))
    assert chain.partial == set()
    chain.take(~0, delta_of(30))  # lost more than the span in a row: partial again, until forgotten
    assert chain.partial == {~0}
    chain.forget(~0)
    assert chain.partial == set()


def test_hearing_names_the_robots_with_a_neighbour_of_a_partial_source() -> None:
    nbr = np.array(
        [3, 12, 5, 40, 41], np.int64
    )  # robot 0 hears 3, 12; robot 1 none; robot 2 5; robot 3 40, 41
    off = np.array([0, 2, 2, 3, 5], np.int64)
    announced = {10: 19, 40: 49}
    assert delta.hearing({~10}, announced, nbr, off).tolist() == [True, False, False, False]
    assert delta.hearing({5}, announced, nbr, off).tolist() == [False, False, True, False]
    assert delta.hearing({~40, 3}, announced, nbr, off).tolist() == [True, False, False, True]
    assert delta.hearing({~60}, announced, nbr, off).tolist() == [False] * 4  # a run no longer announced
    also = np.array([False, True, False, False])
    assert delta.hearing({5}, announced, nbr, off, also).tolist() == [False, True, True, False]
