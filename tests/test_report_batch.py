"""The columnar report batch (agent/protocol/report_batch.py, docs/protocol.md "Report batches"): what the
batcher sends when, its strict decoder, and SwarmView taking it in bulk as if it had got the same
robots' own reports."""

from __future__ import annotations

import asyncio
import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_reports import FakeHub

from agent.core.types import NodeReport, SafetyClass
from agent.protocol.keys import Keys
from agent.protocol.messages import MessageError
from agent.protocol.report_batch import (
    CLASS_CODES,
    SPAN,
    ReportBatch,
    ReportBatcher,
    decode_report_batch,
    is_report_batch,
)
from agent.protocol.reports import Stats, encode_report
from deploy.launch.memory.paper import MemorySwarm
from deploy.observe.packed_view import PackedReport
from deploy.observe.view import SwarmView, watch
from sim_world.events import CloseDoor, RemoveRobots
from sim_world.scenario import Scenario, load_scenario
from sim_world.world import World

STATS = Stats(41, 2, 0, 480, 9000, 1, 3, 1, 0, 2, 0, 1, 12.5, {"undecodable": 1})


def columns(nodes: list[NodeReport], sv: int | None = 0, stats: Stats = STATS) -> dict:
    """The batcher's columns of these NodeReports (sorted by id), as agent/run/packed/loop.py hands them."""
    nbrs = [n.neighbors for n in nodes]
    return {
        "ids": np.array([n.id for n in nodes], dtype=np.int64),
        "cls": np.array([CLASS_CODES.index(n.cls.value) for n in nodes], dtype=np.int8),
        "gamma": np.array([n.gamma for n in nodes], dtype=np.float64),
        "theta_d": np.array([math.nan if n.theta_d is None else n.theta_d for n in nodes], dtype=np.float64),
        "cost": np.array([math.nan if n.cost is None else n.cost for n in nodes], dtype=np.float64),
        "next_hop": np.array([-1 if n.next_hop is None else n.next_hop for n in nodes], dtype=np.int64),
        "hops": np.array([-1 if n.hops is None else n.hops for n in nodes], dtype=np.int64),
        "seq": np.array([n.seq for n in nodes], dtype=np.int64),
        "request": np.array([n.request for n in nodes], dtype=np.bool_),
        "nbr_offsets": np.concatenate(([0], np.cumsum([len(x) for x in nbrs]))).astype(np.int64),
        "nbr_ids": np.array([j for x in nbrs for j in x], dtype=np.int64),
        "sense_version": np.full(len(nodes), -1 if sv is None else sv, dtype=np.int64),
        "stats": stats,
    }


def node(rid: int, rnd: int = 0, **kw) -> NodeReport:
    base = NodeReport(rid, rnd, SafetyClass.S, 0.5, None, 2.0 + rid, rid + 1, 3, (rid + 1, rid + 2))
    return base._replace(**kw)


def view_of(scn: Scenario, ids: list[int], sv: int = 0) -> SwarmView:
    truth = {
        "v": 1,
        "scenario": scn.to_json(),
        "ops": [],
        "version": 0,
        "sv": dict.fromkeys(ids, sv),
        "started": True,
    }
    v = SwarmView(truth)
    keys = Keys()
    for i in ids:
        v.on_alive(keys.alive(i), True)
    return v


def small_view() -> SwarmView:
    scn = load_scenario("fig11a_rotation_penalty")
    return view_of(scn, World(scn).robot_ids())


def comparable(rep) -> tuple:
    """What an observer knows of a robot, but the round of the report its node came in."""
    return (rep.id, rep.round, rep.changed, rep.sense_version, rep.node._replace(round=0))


# --- the batcher -----------------------------------------------------------------------------------------


def test_a_batch_round_trips_and_the_first_is_full():
    nodes = [
        node(i, theta_d=0.25 if i % 2 else None, cost=None if i == 12 else 1.5 * i) for i in range(10, 15)
    ]
    nodes[2] = nodes[2]._replace(next_hop=None, hops=None, neighbors=(), cls=SafetyClass.U)
    b = ReportBatcher(10, 19)
    payload = b.encode(0, **columns(nodes))
    assert payload is not None and is_report_batch(payload)
    d = decode_report_batch(payload, 10, 19)
    assert (d.round, d.prev, d.full, d.n, d.refused) == (0, -1, True, 5, 0)
    assert d.hosted.tolist() == d.ids.tolist() == list(range(10, 15)) and d.stats == STATS
    assert d.changed.tolist() == [0] * 5 and d.sense_version.tolist() == [0] * 5
    got = [d.nbr_ids[d.nbr_offsets[k] : d.nbr_offsets[k + 1]].tolist() for k in range(5)]
    assert got == [list(n.neighbors) for n in nodes]
    assert np.isnan(d.cost[2]) and d.next_hop[2] == -1 and CLASS_CODES[d.cls[2]] == "U"
    assert np.isnan(d.theta_d[0]) and d.theta_d[1] == 0.25 and d.gamma.tolist() == [0.5] * 5


def test_nothing_is_due_in_a_quiet_round_and_a_change_is_one_row():
    nodes = [node(i) for i in range(100)]
    b = ReportBatcher(0, 99, report_every=2, full_every=8, first_fulls=1)
    sent = {r: b.encode(r, **columns([n._replace(round=r) for n in nodes])) for r in range(1, 10)}
    # full at 1 (the first), QUIET_ROUNDS past the change at 1 (4), every 2 rounds since the last, full at 9
    assert [r for r, p in sent.items() if p is not None] == [1, 3, 4, 6, 8, 9]
    assert decode_report_batch(sent[8], 0, 99).ids.tolist() == [] and decode_report_batch(sent[9], 0, 99).full
    quiet = sent[8]
    assert quiet is not None and len(quiet) < 200  # the header: the round and 100 bits of hosted ids
    nodes[42] = nodes[42]._replace(cost=1.0)
    d = decode_report_batch(b.encode(10, **columns(nodes)) or b"", 0, 99)
    # its base: the batch SPAN back (6, 8, 9 were the last three), whose view holds every other row
    assert (d.ids.tolist(), d.changed.tolist(), d.prev, d.full) == ([42], [10], 6, False)


def test_changed_is_the_round_of_the_last_change_of_the_settled_state():
    b = ReportBatcher(0, 9, report_every=100, full_every=100)
    base = [node(i) for i in range(4)]
    for r in range(5):
        b.encode(r, **columns(base))
    later = [
        base[0]._replace(seq=1),
        base[1]._replace(request=True),
        base[2]._replace(gamma=0.9, hops=7),
        base[3],
    ]
    d = decode_report_batch(b.encode(5, **columns(later)) or b"", 0, 9)
    # a seq flooding or a request is work too; gamma and hops are reported, but are not a change
    assert d.ids.tolist() == [0, 1, 2] and d.changed.tolist() == [5, 5, 0]


def test_rounds_skipped_by_a_jump_are_not_quiet_rounds():
    # A process that started alone at round 0 and jumped to its neighbours' round 90 has run one round
    # on its state from before: its rows change there, so the judge waits QUIET_ROUNDS past it.
    b = ReportBatcher(0, 9, report_every=100, full_every=100, first_fulls=1)
    alone = [node(i, cost=None) for i in range(3)]
    b.encode(0, **columns(alone))
    d = decode_report_batch(b.encode(90, **columns(alone)) or b"", 0, 9)
    assert d.ids.tolist() == [0, 1, 2] and d.changed.tolist() == [90] * 3
    assert b.encode(91, **columns(alone)) is None  # and then quiet, as in any round


def test_a_neighbour_list_of_the_same_length_that_changed_is_a_row():
    b = ReportBatcher(0, 9, report_every=100, full_every=100, first_fulls=1)
    nodes = [node(i) for i in range(5)]
    b.encode(0, **columns(nodes))
    nodes[3] = nodes[3]._replace(neighbors=(4, 9))
    d = decode_report_batch(b.encode(1, **columns(nodes)) or b"", 0, 9)
    assert d.ids.tolist() == [3] and d.nbr_ids.tolist() == [4, 9] and d.changed.tolist() == [0]


def test_robots_joining_and_leaving_the_process_change_the_hosted_ids():
    b = ReportBatcher(0, 19, report_every=100, full_every=100, first_fulls=1)
    b.encode(0, **columns([node(i) for i in range(5)]))
    d = decode_report_batch(b.encode(1, **columns([node(i) for i in (0, 1, 3, 4, 7)])) or b"", 0, 19)
    assert d.hosted.tolist() == [0, 1, 3, 4, 7] and d.ids.tolist() == [7] and d.changed.tolist() == [1]


def test_a_round_with_few_changes_costs_bytes_per_change():
    k = 5000
    nodes = [node(i) for i in range(k)]
    b = ReportBatcher(0, k - 1, first_fulls=1)
    full = b.encode(0, **columns(nodes)) or b""
    nodes = [n._replace(cost=n.cost + 1.0) if n.id % 20 == 0 else n for n in nodes]
    part = b.encode(1, **columns(nodes)) or b""
    assert len(decode_report_batch(part, 0, k - 1).ids) == k // 20
    assert len(part) < len(full) / 15 and len(part) < k // 20 * 100 + k // 8 + 200


def test_the_batcher_refuses_columns_that_do_not_fit():
    b = ReportBatcher(10, 19)
    with pytest.raises(ValueError):
        b.encode(0, **columns([node(i) for i in (9, 10)]))
    cols = columns([node(i) for i in (11, 12)])
    with pytest.raises(ValueError):
        b.encode(0, **{**cols, "cost": cols["cost"][:1]})


# --- the decoder -----------------------------------------------------------------------------------------


def valid() -> dict:
    b = ReportBatcher(10, 19)
    payload = b.encode(3, **columns([node(i, cost=None if i == 11 else 1.0) for i in (10, 11, 14)]))
    return msgpack.unpackb(payload or b"", raw=False)


def i32(*xs: int) -> bytes:
    return np.array(xs, dtype="<i4").tobytes()


def f64(*xs: float) -> bytes:
    return np.array(xs, dtype="<f8").tobytes()


MALFORMED = {
    "version": {"v": 2},
    "bool version": {"v": True},
    "round": {"r": -1},
    "prev not before round": {"p": 3},
    "n past the rows": {"n": 4},
    "full not a bool": {"full": 1},
    "bitmap too short": {"h": b""},
    "bitmap past the range": {"h": bytes([0b00010011, 0b00001100])},
    "column too short": {"g": f64(0.5, 0.5)},
    "column not bytes": {"c": [1.0, 2.0, 3.0]},
    "ids not ascending": {"id": i32(10, 14, 11), "h": bytes([0b00010011, 0])},
    "a row not hosted": {"id": i32(10, 11, 15)},
    "full without every hosted robot": {"h": bytes([0b00110011, 0])},
    "unknown class": {"cls": np.array([0, 3, 0], dtype="<i1").tobytes()},
    "NaN gamma": {"g": f64(0.5, math.nan, 0.5)},
    "infinite cost": {"c": f64(1.0, math.inf, 1.0)},
    "negative cost": {"c": f64(1.0, -1.0, 1.0)},
    "infinite theta": {"th": f64(math.nan, -math.inf, math.nan)},
    "next hop below -1": {"nh": i32(11, -2, 15)},
    "changed after the round": {"ch": i32(3, 4, 3)},
    "sv below -1": {"sv": i32(0, -5, 0)},
    "degrees past the ids": {"deg": np.array([2, 2, 3], dtype="<i4").tobytes()},
    "negative degree": {"deg": np.array([2, -2, 6], dtype="<i4").tobytes()},
    "negative neighbour": {"nb": i32(11, 12, 12, 13, -15, 16)},
    "nb not ids": {"nb": b"\x00" * 23},
    "stats": {"st": [1, 2]},
    "an extra key": {"x": 1},
}


@pytest.mark.parametrize("what", MALFORMED)
def test_a_malformed_batch_is_refused(what):
    payload = msgpack.packb({**valid(), **MALFORMED[what]}, use_bin_type=True)
    with pytest.raises(MessageError):
        decode_report_batch(payload, 10, 19)


@pytest.mark.parametrize("payload", [b"", b"\xc1", b"\x80", msgpack.packb({"v": 1}), msgpack.packb([1, 2])])
def test_garbage_is_refused(payload):
    with pytest.raises(MessageError):
        decode_report_batch(payload, 10, 19)


def test_a_missing_key_is_refused():
    m = valid()
    del m["sv"]
    with pytest.raises(MessageError):
        decode_report_batch(msgpack.packb(m, use_bin_type=True), 10, 19)


def test_rows_outside_the_range_are_dropped_and_counted():
    m = valid()
    m.update(full=False, id=i32(8, 11, 14), n=3)  # robot 8 is not this process's: its row goes
    d = decode_report_batch(msgpack.packb(m, use_bin_type=True), 10, 19)
    assert d.refused == 1 and d.ids.tolist() == [11, 14] and d.n == 2
    assert d.nbr_offsets.tolist() == [0, 2, 4] and d.nbr_ids.tolist() == [12, 13, 15, 16]
    assert np.isnan(d.cost[0]) and d.cost[1] == 1.0


# --- the observer ----------------------------------------------------------------------------------------


def feed(v: SwarmView, lo: int, hi: int, payload: bytes | None, now: float = 0.0) -> ReportBatch | None:
    if payload is None:
        return None
    batch = decode_report_batch(payload, lo, hi)
    v.on_report_batch(lo, hi, batch, now)
    return batch


def test_the_view_takes_a_batch_as_if_it_got_each_robots_own_report():
    """A swarm run in memory, with a door closing and two robots leaving, its robots packed in two
    processes: the view fed their batches holds what a view fed the same robots' own reports holds,
    round after round, and the judge says the same. A view fed every robot's report every round
    calls the swarm settled at most one round before the batches' view."""
    scn = load_scenario("fig8_doors")
    ids = World(scn).robot_ids()
    procs = [(0, 44), (45, max(ids))]
    swarm = MemorySwarm(World(scn), scn.mission)
    batchers = {p: ReportBatcher(*p) for p in procs}
    packed, same, every = (view_of(scn, ids, sv=1) for _ in range(3))
    settled: dict[int, tuple] = {}
    changed: dict[int, int] = {}
    verdicts = []
    keys = Keys()
    for rnd in range(110):
        if rnd == 30:
            swarm.fire(CloseDoor("upper"))
        if rnd == 60:
            swarm.fire(RemoveRobots((5, 50)))
            for v in (packed, same, every):
                for i in (5, 50):
                    v.on_alive(keys.alive(i), False)
        swarm.step()
        reports = swarm.reports
        sv = 0 if rnd < 10 else 1  # the reading's version moves on, to the world's
        for i, rep in reports.items():
            if settled.get(i) != rep.settled_state():
                changed[i] = rep.round
            settled[i] = rep.settled_state()

        own = {
            i: encode_report(rep, changed=changed[i], sense_version=sv, stats=STATS)
            for i, rep in reports.items()
        }

        for lo, hi in procs:
            mine = [reports[i] for i in sorted(reports) if lo <= i <= hi]
            if feed(packed, lo, hi, batchers[(lo, hi)].encode(rnd, **columns(mine, sv))) is not None:
                for n in mine:
                    same.on_report(n.id, own[n.id], 0.0)
        for i in reports:
            every.on_report(i, own[i], 0.0)
        assert sorted(packed.reports) == sorted(same.reports)
        assert [comparable(packed.reports[i]) for i in reports] == [
            comparable(same.reports[i]) for i in reports
        ]
        assert packed.converged() == same.converged()
        verdicts.append((every.converged(), packed.converged()))
        # the same but for the totals: a process's stats are its robots' together, counted once
        assert {**packed.status(), "bad_messages": 0} == {**same.status(), "bad_messages": 0}
    assert verdicts[-1] == (True, True)
    for r in range(1, len(verdicts)):
        if verdicts[r][0] and not verdicts[r - 1][0]:  # the freshest view calls it settled
            assert verdicts[r][1] or verdicts[r + 1][1], f"round {r}"


def test_a_lost_batch_is_made_up_by_the_next_and_span_lost_wait_for_a_full_one():
    v = small_view()
    lo, hi = 0, len(v.world.robot_ids()) - 1
    b = ReportBatcher(lo, hi, report_every=1, full_every=8, first_fulls=1)
    nodes = [node(i) for i in range(lo, hi + 1)]
    feed(v, lo, hi, b.encode(0, **columns(nodes)))
    assert v.reports[3].round == 0 and v.unresolved_live() == []
    nodes[3] = nodes[3]._replace(cost=0.5)
    b.encode(1, **columns(nodes))  # lost
    nodes[4] = nodes[4]._replace(cost=0.5)
    feed(v, lo, hi, b.encode(2, **columns(nodes)))  # robot 3's row is carried again, beside robot 4's
    assert v.reports[3].node.cost == 0.5 and v.reports[3].changed == 1 and v.reports[4].node.cost == 0.5
    assert v.unresolved_live() == [] and v.unresolved_reports == 0
    nodes[5] = nodes[5]._replace(cost=0.5)
    for r in (3, 4, 5):  # SPAN lost in a row: robot 5's change at 3 is no longer carried at 6
        b.encode(r, **columns(nodes))
    feed(v, lo, hi, b.encode(6, **columns(nodes)))
    assert v.reports[5].node.cost == 7.0 and 5 in v.unresolved_live()  # not moved on stale state
    assert not v.converged()
    feed(v, lo, hi, b.encode(7, **columns(nodes)))  # in step again, but robot 5 is still unknown
    assert 5 in v.unresolved_live()
    feed(v, lo, hi, b.encode(8, **columns(nodes)))  # full
    assert v.unresolved_live() == [] and v.reports[5].round == 8 and v.reports[5].node.cost == 0.5
    assert v.reports[5].changed == 3


def test_a_view_that_lost_a_process_s_first_batches_holds_every_robot_at_the_next():
    """The first SPAN batches are full: a monitor that lost the first SPAN - 1 of a process (a loaded
    start) resolves its robots at the next, not a full_gap later."""
    v = small_view()
    lo, hi = 0, len(v.world.robot_ids()) - 1
    b = ReportBatcher(lo, hi, report_every=1, full_every=1000, full_gap=1.0)
    nodes = [node(i) for i in range(lo, hi + 1)]
    for r in range(SPAN - 1):  # lost
        nodes[r] = nodes[r]._replace(cost=0.5)
        b.encode(r, **columns(nodes), now=r * 0.01)
    feed(v, lo, hi, b.encode(SPAN - 1, **columns(nodes), now=0.03))
    assert v.unresolved_live() == [] and v.unresolved_reports == 0
    assert [v.reports[i].node.cost for i in range(SPAN - 1)] == [0.5] * (SPAN - 1)
    nodes[5] = nodes[5]._replace(cost=0.25)
    later = decode_report_batch(b.encode(SPAN, **columns(nodes), now=0.04) or b"", lo, hi)
    assert not later.full  # and then deltas


def test_a_late_or_repeated_batch_is_ignored():
    v = small_view()
    b = ReportBatcher(0, 9, report_every=1)
    nodes = [node(i) for i in range(10)]
    first = b.encode(0, **columns(nodes))
    nodes[2] = nodes[2]._replace(cost=0.5)
    feed(v, 0, 9, b.encode(1, **columns(nodes)))
    feed(v, 0, 9, first)
    assert v.reports[2].node.cost == 0.5 and v.reports[2].round == 1


def test_a_process_s_stats_count_once_in_the_totals():
    v = small_view()
    stats = STATS._replace(sent=100, bad=2, bad_reasons={"x": 2})
    feed(v, 0, 9, ReportBatcher(0, 9).encode(0, **columns([node(i) for i in range(10)], stats=stats)))
    assert type(v.reports[0]) is PackedReport and v.reports[0].stats == stats
    totals = v.totals()
    assert (totals["sent"], totals["bad"], totals["bad_reasons"]) == (100, 2, {"x": 2})
    assert v.status()["bad_messages"] == 2


def test_watch_takes_both_kinds_of_batch_and_counts_what_it_refuses():
    keys = Keys()

    v = small_view()
    hub = FakeHub()
    m = valid()
    m.update(full=False, id=i32(8, 11, 14), n=3)
    outside = msgpack.packb(m, use_bin_type=True)
    own = encode_report(node(12), changed=0, sense_version=0, stats=STATS)

    async def run() -> None:
        watch(hub, keys, v, asyncio.Event())  # type: ignore[arg-type]
        on_batch = hub.samples[keys.report_batch_all]
        on_batch((keys.report_batch(10, 19), outside))
        on_batch((keys.report_batch(10, 19), msgpack.packb({**m, "v": 9})))
        on_batch((keys.report_batch(10, 19), msgpack.packb([12, own])))

    asyncio.run(run())
    assert v.refused == {"batch_entry": 1, "batch": 1}
    assert type(v.reports[11]) is PackedReport and v.reports[11].round == 3
    assert type(v.reports[12]) is not PackedReport and v.reports[12].node.cost == 14.0


@pytest.mark.parametrize("seed", range(20))
def test_whatever_changes_the_view_holds_every_robot_as_it_is_now(seed):
    """Random rounds of random changes (any field, neighbour lists, robots joining and leaving): after
    each round, sent or not, the view's node of every hosted robot is the robot's node now."""
    rng = np.random.default_rng(seed)
    lo, hi = 0, 39
    v = small_view()
    b = ReportBatcher(lo, hi, report_every=int(rng.integers(1, 4)), full_every=int(rng.integers(2, 9)))
    nodes = {i: node(i) for i in range(lo, hi + 1) if rng.random() < 0.7}
    sent = -1
    for rnd in range(25):
        for i in list(nodes):
            if rng.random() < 0.15:
                n = nodes[i]
                nodes[i] = n._replace(
                    cost=None if rng.random() < 0.2 else float(rng.integers(0, 4)),
                    gamma=float(rng.integers(0, 2)) / 2,
                    theta_d=None if rng.random() < 0.5 else 0.5,
                    neighbors=tuple(sorted(rng.choice(60, int(rng.integers(0, 4)), replace=False).tolist())),
                    seq=n.seq + int(rng.integers(0, 2)),
                )
        if rng.random() < 0.1:
            nodes.pop(int(rng.choice(list(nodes))), None)
        if rng.random() < 0.1:
            nodes.setdefault(int(rng.integers(lo, hi + 1)), node(0)._replace(id=0))
        hosted = [nodes[i]._replace(id=i) for i in sorted(nodes)]
        if feed(v, lo, hi, b.encode(rnd, **columns(hosted))) is not None:
            sent = rnd
        for n in hosted:
            got = v.reports[n.id]
            assert got.round == sent and got.node == n._replace(round=got.node.round, seq=0, request=False)


@settings(max_examples=150, deadline=None)
@given(
    st.lists(
        st.tuples(st.lists(st.sampled_from([1.0, 2.0, 3.0]), min_size=5, max_size=5), st.booleans()),
        min_size=2,
        max_size=30,
    )
)
def test_a_view_that_lost_fewer_than_span_batches_in_a_row_holds_every_row_again(rounds) -> None:
    """Rounds of (each robot's cost, is this round's batch lost). A batch carries every row that
    changed in its last SPAN batches and names the oldest as its base (`p`): a view holding a batch of
    that round or later is in step, and then holds every robot's row as the batcher has it. (A
    router's rate limit once dropped a report batch now and then, and the monitor waited up to a
    second for the next full batch.) Also with batches of changes waiting 10 ms, rounds 4 ms apart."""
    for gap, step in ((0.0, 0.0), (0.01, 0.004)):
        _lose_batches(rounds, ReportBatcher(0, 9, report_every=1, full_every=1000, change_gap=gap), step)


def _lose_batches(rounds: list[tuple[list[float], bool]], b: ReportBatcher, step: float) -> None:
    held: dict[int, float] = {}
    held_round: int | None = None
    lost_in_a_row = 0
    for r, (costs, lost) in enumerate(rounds):
        nodes = [node(i, r, cost=c) for i, c in enumerate(costs)]
        payload = b.encode(r, **columns(nodes), now=1.0 + r * step)
        if payload is None:
            continue
        if lost and lost_in_a_row < SPAN - 1:  # (the first SPAN are full)
            lost_in_a_row += 1
            continue
        lost_in_a_row = 0
        d = decode_report_batch(payload, 0, 9)
        assert d.full or (held_round is not None and d.prev <= held_round), (r, d.prev, held_round)
        held.update(zip(d.ids.tolist(), d.cost.tolist(), strict=True))
        held_round = d.round
        assert held == dict(enumerate(costs)), r


@pytest.mark.parametrize("seed", range(20))
def test_a_batch_that_waited_carries_every_row_that_changed_meanwhile(seed):
    """With change_gap, a batch due for changes waits until the gap has passed (the clock advances by
    random steps): after each batch sent, the view holds every hosted robot as it is now, whatever
    changed in the rounds that sent none (rows, neighbour lists, robots joining and leaving)."""
    rng = np.random.default_rng(seed)
    lo, hi = 0, 39
    v = small_view()
    b = ReportBatcher(lo, hi, report_every=2, full_every=int(rng.integers(4, 30)), change_gap=0.01)
    nodes = {i: node(i) for i in range(lo, hi + 1) if rng.random() < 0.7}
    now, waited = 1.0, 0
    for rnd in range(60):
        now += float(rng.choice([0.001, 0.003, 0.02]))
        for i in list(nodes):
            if rng.random() < 0.15:
                n = nodes[i]
                nodes[i] = n._replace(
                    cost=None if rng.random() < 0.2 else float(rng.integers(0, 4)),
                    theta_d=None if rng.random() < 0.5 else 0.5,
                    neighbors=tuple(sorted(rng.choice(60, int(rng.integers(0, 4)), replace=False).tolist())),
                )
        if rng.random() < 0.05:
            nodes.pop(int(rng.choice(list(nodes))), None)
        if rng.random() < 0.05:
            nodes.setdefault(int(rng.integers(lo, hi + 1)), node(0))
        hosted = [nodes[i]._replace(id=i) for i in sorted(nodes)]
        if feed(v, lo, hi, b.encode(rnd, **columns(hosted), now=now)) is None:
            waited += 1
            continue
        for n in hosted:
            got = v.reports[n.id]
            assert got.round == rnd and got.node == n._replace(round=got.node.round, seq=0, request=False)
    assert waited  # the gap held some batches back


def test_a_batch_of_changes_waits_for_the_gap_and_a_full_one_does_not():
    b = ReportBatcher(0, 9, report_every=1, full_every=3, change_gap=0.01, first_fulls=1)
    nodes = [node(i, cost=1.0) for i in range(3)]
    assert b.encode(0, **columns(nodes), now=1.0) is not None  # the first: full
    changed = [nodes[0]._replace(cost=2.0), *nodes[1:]]
    assert b.encode(1, **columns(changed), now=1.001) is None  # a change, 1 ms after the last batch
    assert b.encode(2, **columns(changed), now=1.002) is None
    batch = decode_report_batch(b.encode(3, **columns(changed), now=1.003) or b"", 0, 9)  # full: due
    assert batch.full and batch.n == 1 and batch.ids[0] == 0 and batch.cost[0] == 2.0


@pytest.mark.parametrize("pending", [1, 3, 64])
def test_rows_read_late_are_the_newest_of_each_robot(pending, monkeypatch):
    """The view builds a packed robot's NodeReport only when it is read (deploy/observe/packed_view.py
    Source.take): read after many batches, each robot's is its newest row, whether the batches waited
    (the source keeps at most `pending` of them before reading their rows) or not."""
    from deploy.observe import packed_view

    monkeypatch.setattr(packed_view, "PENDING", pending)
    rng = np.random.default_rng(pending)
    v = small_view()
    b = ReportBatcher(0, 39, report_every=1, full_every=5)
    nodes = {i: node(i) for i in range(40)}
    for rnd in range(30):
        for i in rng.choice(40, 6, replace=False).tolist():
            nodes[i] = nodes[i]._replace(
                cost=float(rng.integers(0, 9)), neighbors=(int(rng.integers(40, 60)),)
            )
        feed(v, 0, 39, b.encode(rnd, **columns([nodes[i] for i in range(40)])))
        if rnd % 7 == 6:
            for i, n in nodes.items():
                assert v.reports[i].node == n._replace(round=v.reports[i].node.round, seq=0, request=False)


def _rows_of(rng: np.random.Generator, k: int) -> dict[str, np.ndarray]:
    """Random report columns of k robots (values from few, so that rows repeat and tie)."""
    cls = rng.integers(0, 3, k).astype(np.int8)
    return {
        "cls": cls,
        "gamma": rng.integers(0, 3, k) * 0.25,
        "theta_d": np.where(cls == 1, rng.integers(0, 3, k) * 0.5, np.nan),
        "cost": np.where(rng.random(k) < 0.2, np.nan, rng.integers(0, 4, k) * 0.5),
        "next_hop": rng.integers(-1, 3, k).astype(np.int64),
        "hops": rng.integers(-1, 3, k).astype(np.int64),
        "seq": rng.integers(0, 2, k).astype(np.int64),
        "request": rng.random(k) < 0.1,
    }


def _told_and_plain(seed: int) -> int:
    """ReportBatcher.encode's `touched` (the batch core's rows, agent/core/columns.py Hosted) against
    the same batcher comparing every row, on random rounds: the same payload every round, through rows
    that change in any column, late rows, jumps, waits for the gap, full batches, and rounds that name
    no rows (new reading versions). Returns the rounds in which a third batcher, told the rows less a
    row that changed, sent another payload."""
    rng = np.random.default_rng(seed)
    lo, hi = 0, 59
    every, gap = int(rng.integers(2, 12)), float(rng.choice([0.0, 0.01]))
    told, plain, wrong = (
        ReportBatcher(lo, hi, report_every=2, full_every=every, change_gap=gap) for _ in range(3)
    )
    ids = np.sort(rng.choice(hi + 1, int(rng.integers(1, 40)), replace=False)).astype(np.int64)
    k = len(ids)
    cols = _rows_of(rng, k)
    deg = rng.integers(0, 4, k)
    lists = {"nbr_offsets": np.concatenate(([0], np.cumsum(deg))).astype(np.int64),
             "nbr_ids": rng.integers(0, 80, int(deg.sum())).astype(np.int64),
             "sense_version": np.zeros(k, np.int64)}  # fmt: skip
    rnd, now, differed = 0, 1.0, 0
    for step in range(80):
        rnd += 1 if rng.random() < 0.95 else 2
        now += float(rng.choice([0.001, 0.004, 0.02]))
        fresh = _rows_of(rng, k)
        moved = np.flatnonzero(rng.random(k) < float(rng.choice([0.0, 0.05, 0.3])))
        for name, col in cols.items():
            pick = moved[rng.random(len(moved)) < 0.5]
            col[pick] = fresh[name][pick]
        touched: np.ndarray | None = np.union1d(moved, rng.choice(k, 2)) if step else None
        if rng.random() < 0.05:  # new readings: versions changed, no rows named
            lists["sense_version"] = lists["sense_version"] + (rng.random(k) < 0.3)
            touched = None
        late = rng.random(k) < 0.05 if rng.random() < 0.2 else None
        args = {**cols, **lists, "stats": STATS, "now": now, "late": late}
        want = plain.encode(
            rnd, ids, **{n: c.copy() if isinstance(c, np.ndarray) else c for n, c in args.items()}
        )
        assert told.encode(rnd, ids, **args, touched=touched) == want, step
        short = None if touched is None else np.setdiff1d(touched, moved[:1])  # a changed row left out
        differed += wrong.encode(rnd, ids, **args, touched=short) != want
    return differed


@pytest.mark.parametrize("seed", range(40))
def test_a_batcher_told_the_touched_rows_sends_what_one_comparing_every_row_sends(seed):
    _told_and_plain(seed)


def test_a_changed_row_left_out_of_the_touched_rows_shows_in_the_payloads():
    assert sum(_told_and_plain(seed) > 0 for seed in range(10)) >= 5
