"""Reports (agent/protocol/messages.py, docs/protocol.md "report"): the two forms on the wire, what the agent
sends when, and what the monitor's SwarmView takes or counts as bad."""

from __future__ import annotations

import math

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.core.types import NodeReport, SafetyClass
from agent.protocol.keys import Keys
from agent.protocol.messages import MessageError
from agent.protocol.reports import NODE_PART, REPORT_VERSION, Stats, decode_report, encode_report
from agent.run.agent import Agent, AgentConfig
from agent.run.memnet import MemoryBus
from deploy.observe.view import SwarmView
from sim_world.local_sensors import WorldSensors
from sim_world.scenario import load_scenario
from sim_world.world import World

NODE = NodeReport(7, 40, SafetyClass.SM, 0.73, 1.25, 12.5, 3, 9, (3, 8, 11))
STATS = Stats(41, 2, 0, 480, 9000, 1, 3, 1, 0, 2, 0, 1, 12.5, {"undecodable": 1})


def full(node: NodeReport = NODE, changed: int = 30, stats: Stats = STATS) -> bytes:
    return encode_report(node, changed=changed, sense_version=2, stats=stats)


def short(rnd: int, base: int, changed: int = 30, stats: Stats = STATS, rid: int = 7) -> bytes:
    node = NODE._replace(id=rid, round=rnd)
    return encode_report(node, changed=changed, sense_version=2, stats=stats, base=base)


def raw(*items) -> bytes:
    return msgpack.packb(list(items), use_bin_type=True)


class FakeHub:
    """What deploy.observe.view.watch asks of a Hub: its callbacks, for a test to call."""

    def __init__(self) -> None:
        self.samples: dict[str, object] = {}

    def subscribe_samples(self, key: str, cb: object) -> None:
        self.samples[key] = cb

    def subscribe_alive(self, key: str, cb: object) -> None:
        pass


def view() -> SwarmView:
    scn = load_scenario("fig11a_rotation_penalty")
    truth = {"v": 1, "scenario": scn.to_json(), "ops": [], "version": 0, "sv": {}, "started": True}
    return SwarmView(truth)


# --- the wire ----------------------------------------------------------------------------------------


def test_node_part_is_what_a_full_report_carries():
    # NodeReport is the core's; if its fields move, NODE_PART and the decoder must follow
    part = ("cls", "gamma", "theta_d", "cost", "next_hop", "hops", "neighbors")
    assert NodeReport._fields[NODE_PART] == part


def test_a_full_report_round_trips():
    node = NODE._replace(seq=5, request=True)  # not reported: the decoded node has the defaults
    rep = decode_report(full(node), 7)
    assert rep.node == node._replace(seq=0, request=False)
    assert type(rep.node) is NodeReport and rep.node.cls is SafetyClass.SM
    assert (rep.id, rep.round, rep.changed, rep.sense_version, rep.stats) == (7, 40, 30, 2, STATS)
    assert rep.stats.bad_reasons == {"undecodable": 1} and rep.stats.dropped_liveliness == 2


def test_a_full_report_without_theta_cost_or_route_round_trips():
    node = NODE._replace(cls=SafetyClass.U, theta_d=None, cost=None, next_hop=None, hops=None, neighbors=())
    stats = STATS._replace(round_ms=None, bad_reasons=None)
    rep = decode_report(encode_report(node, changed=0, sense_version=None, stats=stats), 7)
    assert rep.node == node and rep.stats == stats and rep.sense_version is None


def test_the_short_form_leaves_out_the_node_and_takes_the_known_one():
    known = decode_report(full(), 7)
    stats = STATS._replace(sent=99)
    payload = short(44, base=40, changed=41, stats=stats)
    assert len(payload) <= len(full()) - 30  # three floats, the class, the route and the neighbours fewer
    rep = decode_report(payload, 7, known)
    assert (rep.round, rep.changed, rep.stats) == (44, 41, stats)
    assert rep.node is known.node  # node.round: the full report's round


def test_a_short_report_without_its_full_one_is_unresolved():
    known = decode_report(full(), 7)
    assert decode_report(short(44, base=40), 7) is None  # joined late
    assert decode_report(short(44, base=42), 7, known) is None  # the full report of round 42 was lost


# --- the monitor ---------------------------------------------------------------------------------------

MALFORMED = {
    "not msgpack": b"\xc1",
    "truncated": full()[:-3],
    "empty": b"",
    "a map (the old format)": msgpack.packb({"v": 1, "id": 7, "round": 41}),
    "unknown version": raw(1, *msgpack.unpackb(full())[1:]),
    "version as a float": raw(2.0, *msgpack.unpackb(full())[1:]),
    "wrong length": raw(*msgpack.unpackb(full())[:-1]),
    "another robot's id": full(NODE._replace(id=8)),
    "id as a string": raw(REPORT_VERSION, "7", *msgpack.unpackb(full())[2:]),
    "negative round": full(NODE._replace(round=-1)),
    "round as a bool": raw(REPORT_VERSION, 7, True, *msgpack.unpackb(full())[3:]),
    "negative cost": full(NODE._replace(cost=-1.0)),
    "NaN cost": full(NODE._replace(cost=math.nan)),
    "infinite gamma": full(NODE._replace(gamma=math.inf)),
    "cost as a string": full(NODE._replace(cost="1")),
    "unknown class": full(NODE._replace(cls="X")),
    "class as a number": full(NODE._replace(cls=1)),
    "nbrs not an array": full(NODE._replace(neighbors=5)),
    "a float neighbour": full(NODE._replace(neighbors=(3, 8.0))),
    "a negative next hop": full(NODE._replace(next_hop=-3)),
    "stats too short": full(stats=STATS[:-1]),
    "stats a map": full(stats={"bad": 0}),
    "a negative counter": full(stats=STATS._replace(received=-1)),
    "a float counter": full(stats=STATS._replace(received=1.5)),
    "NaN round_ms": full(stats=STATS._replace(round_ms=math.nan)),
    "empty bad_reasons": full(stats=STATS._replace(bad_reasons={})),
    "bad_reasons counts a string": full(stats=STATS._replace(bad_reasons={"x": "1"})),
    "short: base after its round": short(41, base=42),
    "short: another robot": short(44, base=40, rid=8),
}


@pytest.mark.parametrize("what", list(MALFORMED))
def test_a_malformed_report_is_counted_and_ignored(what):
    v = view()
    v.on_report(7, full(), 1.0)
    before = v.reports[7]
    v.on_report(7, MALFORMED[what], 2.0)
    assert v.bad_reports == 1, what
    assert v.reports[7] is before and v.last_report_at == 1.0


@pytest.mark.parametrize("what", list(MALFORMED))
def test_decode_raises_only_message_error(what):
    with pytest.raises(MessageError):
        decode_report(MALFORMED[what], 7, decode_report(full(), 7))


_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats() | st.text(max_size=3),
    lambda inner: st.lists(inner, max_size=14) | st.dictionaries(st.text(max_size=3), inner, max_size=3),
    max_leaves=30,
)


@pytest.mark.slow
@settings(max_examples=300, deadline=None)
@given(st.lists(_VALUES, min_size=6, max_size=13))
def test_the_monitor_never_raises_on_an_arbitrary_array(items):
    v = view()
    v.on_report(7, full(), 1.0)
    v.on_report(7, raw(REPORT_VERSION, 7, *items[2:]), 2.0)  # past the version and id checks
    v.on_report(7, raw(*items), 2.0)
    rep = v.reports[7]  # whatever was taken is well-formed
    assert type(rep.stats) is Stats and type(rep.node) is NodeReport and rep.round >= 0


def test_the_monitor_keeps_the_node_a_short_report_repeats():
    v = view()
    v.on_report(7, full(), 1.0)
    stats = STATS._replace(received=600)
    v.on_report(7, short(44, base=40, changed=42, stats=stats), 2.0)
    rep = v.reports[7]
    assert (rep.round, rep.changed, rep.stats.received) == (44, 42, 600)
    assert rep.node == decode_report(full(), 7).node
    assert v.last_change_at == 2.0 and v.bad_reports == 0
    v.on_report(7, short(46, base=42), 3.0)  # refers to a full report this view never got
    assert v.reports[7].round == 44 and v.unresolved_reports == 1 and v.bad_reports == 0
    v.on_report(7, full(NODE._replace(round=48, cost=11.0)), 4.0)
    assert v.reports[7].node.cost == 11.0 and v.reports[7].round == 48


def test_a_robot_whose_full_report_was_lost_is_unresolved_until_the_next_one():
    from agent.protocol.keys import Keys

    alive = Keys().alive(7)
    v = view()
    v.on_alive(alive, True)
    v.on_report(7, full(), 1.0)
    assert v.status()["unresolved"] == 0
    v.on_report(7, short(46, base=42), 2.0)  # the full report of round 42 was lost
    assert v.unresolved_live() == [7]
    assert v.status()["unresolved"] == 1 and v.totals()["unresolved"] == 1
    v.on_alive(alive, False)  # a robot gone is nobody's concern
    assert v.status()["unresolved"] == 0
    v.on_alive(alive, True)
    v.on_report(7, full(NODE._replace(round=48)), 3.0)
    assert v.unresolved_live() == [] and v.status()["unresolved"] == 0


def test_the_monitor_counts_what_it_refuses_by_reason_and_sums_the_agents_reasons():
    import asyncio

    from agent.protocol.keys import Keys
    from deploy.observe.view import watch

    keys = Keys()

    v = view()
    hub = FakeHub()

    async def feed() -> None:
        watch(hub, keys, v, asyncio.Event())  # type: ignore[arg-type]
        on_report, on_batch = hub.samples[keys.report_all], hub.samples[keys.report_batch_all]
        on_report((keys.report(7), b"not a report"))
        on_report((keys.report(7).replace("/7", "/x"), full()))
        on_batch((keys.report_batch(0, 7), b"\xc1"))
        on_batch((keys.report_batch(0, 7), msgpack.packb([7, full(), 9, full()])))

    asyncio.run(feed())
    assert v.status()["refused_reports"] == {"report": 1, "report_key": 1, "batch": 1, "batch_entry": 1}
    assert v.bad_reports == 4 and v.status()["bad_messages"] == 4  # robot 7 is not alive: its own count aside
    v.on_alive(keys.alive(7), True)
    totals = v.totals()
    assert totals["refused_reports"] == {"batch": 1, "batch_entry": 1, "report": 1, "report_key": 1}
    assert totals["bad_reasons"] == {"undecodable": 1} and totals["bad"] == 1


def test_the_monitor_ignores_an_older_report():
    v = view()
    v.on_report(7, full(NODE._replace(round=44)), 1.0)
    v.on_report(7, full(), 2.0)  # round 40, delivered late
    assert v.reports[7].round == 44 and v.bad_reports == 0


async def test_a_rogues_liar_is_judged_by_its_own_reports_not_its_victims_last(monkeypatch):
    """The robot's honest agent may run a few rounds past the event before its kill lands: its last
    report is then quiet for good, and must not count. The liar's neighbours stopped waiting for the
    robot when its agent went, so its first message may reach them rounds after the round it names:
    the swarm is settled only quiet rounds past the swarm's round when the liar's first report came."""
    from deploy.observe import faults
    from sim_world.events import Rogue

    async def nothing(*args: object, **kwargs: object) -> list[int]:
        return []

    monkeypatch.setattr(faults, "admin", nothing)
    monkeypatch.setattr(faults, "fire_event", nothing)
    v = view()
    ids = v.world.robot_ids()
    others = [i for i in ids if i != 3]

    def at(rnd: int, changed: int, only: list[int]) -> None:
        for i in only:
            node = NODE._replace(id=i, round=rnd)
            v.on_report(i, encode_report(node, changed=changed, sense_version=None, stats=STATS), 0.0)

    v.alive = set(ids)
    at(20, 5, ids)
    runner = faults.EventRunner([Rogue(3, 0.0)])
    assert v.converged(runner.floor) and runner.due(v)
    await runner.fire_next(None, Keys("t"), v, 0.0)  # type: ignore[arg-type]
    assert runner.floor == 21
    at(25, 5, ids)  # the victim too: its kill took a few rounds
    v.alive.discard(3)
    runner.follow(v)
    v.alive.add(3)  # the liar's token
    runner.follow(v)
    assert not runner.settled_ok(v, 1.0) and not v.converged(runner.floor)  # nothing of the liar yet
    at(30, 5, others)
    at(26, 26, [3])  # its first report, of a round the swarm is past
    runner.follow(v)
    assert runner.floor == 30 and runner.settled_ok(v, 1.0)
    at(32, 5, others)
    at(29, 26, [3])
    assert not v.converged(runner.floor)  # its neighbours may not have stepped on its word yet
    at(33, 5, ids)
    assert v.converged(runner.floor)


def test_the_view_parses_the_scenario_once_and_applies_only_new_changes(monkeypatch):
    import deploy.observe.view
    from sim_world.service import world_from_truth

    scn = load_scenario("fig8_doors")
    ops = [{"op": "door", "name": "upper", "closed": True}, {"op": "remove", "id": 3}]
    ops.append({"op": "add", "x": 0.5, "y": 0.5, "heading": 0.0, "id": len(scn.robots)})

    def truth(n: int) -> dict:
        return {"v": 1, "scenario": scn.to_json(), "ops": ops[:n], "version": n, "sv": {}, "started": True}

    built = []
    monkeypatch.setattr(
        deploy.observe.view, "world_from_truth", lambda t: built.append(1) or world_from_truth(t)
    )
    v = SwarmView(truth(0))
    for n in (1, 1, 3):
        v.set_truth(truth(n))
        want = world_from_truth(truth(n))
        assert (v.world.version, v.world.poses()) == (want.version, want.poses())
        assert [v.world.door_closed(d) for d in ("upper", "lower")] == [True, False]
    assert len(built) == 1  # the scenario parsed once
    mine = v.world_now()
    assert mine is not v.world and mine.poses() == v.world.poses() and mine.version == v.world.version


# --- the agent -----------------------------------------------------------------------------------------


def test_the_agent_sends_the_short_form_while_its_node_stands():
    world = World(load_scenario("fig11a_rotation_penalty"))
    bus = MemoryBus()
    agent = Agent(7, world.scenario.mission, bus.transport(7), WorldSensors(world, 7), AgentConfig())
    sent: list[tuple[int, bool]] = []  # (round, full)
    bus.on_report = lambda rid, payload: sent.append(
        (msgpack.unpackb(payload)[2], len(msgpack.unpackb(payload)) == 13)
    )
    node = NODE
    for r in range(20):
        if r == 4:
            node = node._replace(gamma=0.5)  # not a change that triggers a report, but part of the node
        agent._report(node._replace(round=r))
    # every 2 rounds and QUIET_ROUNDS after the last change (round 0); the node in full at the
    # start, once gamma moved, and again after full_every = 8 rounds
    assert sent == [(0, True), (2, False), (3, False), (5, True), (7, False), (9, False), (11, False),
                    (13, True), (15, False), (17, False), (19, False)]  # fmt: skip
    v = view()
    for payload in bus.reports.values():  # the latest, a short one, needs the full one before it
        v.on_report(7, payload, 1.0)
    assert v.unresolved_reports == 1


def test_an_agent_that_jumped_rounds_counts_its_quiet_rounds_from_the_jump():
    # A late joiner runs round 0 alone (no route), then jumps to its neighbours' round 90, where it may
    # not have heard everyone yet: the rounds it skipped are not quiet ones, or a judge would take the
    # state from before the jump as settled.
    world = World(load_scenario("fig11a_rotation_penalty"))
    bus = MemoryBus()
    agent = Agent(7, world.scenario.mission, bus.transport(7), WorldSensors(world, 7), AgentConfig())
    sent: list[tuple[int, int]] = []  # (round, changed)
    bus.on_report = lambda rid, payload: sent.append(tuple(msgpack.unpackb(payload)[2:4]))
    alone = NODE._replace(cost=None, next_hop=None, hops=None)
    for r in (0, 1, 2, 90, 91, 92, 93):
        agent._report(alone._replace(round=r))
    # reported at the start, every 2 rounds, and QUIET_ROUNDS past the change: past the jump, not round 0
    assert sent == [(0, 0), (2, 0), (90, 90), (92, 90), (93, 90)]
