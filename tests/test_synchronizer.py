"""The alpha-synchronizer on its own: messages, liveliness and time in; rounds and inboxes out."""

from __future__ import annotations

import heapq
import random

import pytest

from agent.core.paper.node import BellmanFordNode
from agent.core.paper.wire import decode, encode
from agent.core.synchronizer import AlphaSynchronizer, SyncConfig
from agent.core.types import SafetyClass, StateMessage
from agent.core.wire import ROUND_BITS
from deploy.launch.memory.paper import MemorySwarm
from sim_world.scenario import load_scenario
from sim_world.world import World


def msg(r: int, cost: float | None = 1.0) -> StateMessage:
    return StateMessage(round=r, cls=SafetyClass.S, cost=cost)


def started(nbrs=(1, 2), *, now=0.0, alive=True, **cfg) -> AlphaSynchronizer:
    s = AlphaSynchronizer(SyncConfig(**cfg))
    s.sensed(nbrs, now)
    for j in nbrs:
        if alive:
            s.on_liveliness(j, True, now)
    s.start(now)
    return s


def test_round_zero_needs_nobody_and_round_one_needs_every_neighbour():
    s = started()
    assert s.ready(0.0)
    assert s.advance(0.0, [1, 2]) == (0, {})
    assert not s.ready(0.1)
    assert s.blocking(0.1) == {1, 2}
    s.on_message(1, msg(0), 0.1)
    assert not s.ready(0.1) and s.blocking(0.1) == {2}
    s.on_message(2, msg(0), 0.2)
    assert s.ready(0.2)
    rnd, inbox = s.advance(0.2, [1, 2])
    assert rnd == 1 and set(inbox) == {1, 2} and inbox[1].round == 0


def test_not_ready_before_the_start():
    s = AlphaSynchronizer()
    s.sensed([1], 0.0)
    assert not s.ready(0.0)
    s.start(1.0)
    assert s.ready(1.0)


def test_later_rounds_are_buffered_and_used_in_their_own_round():
    s = started([1])
    s.advance(0.0, [1])
    s.on_message(1, msg(0, cost=5.0), 0.1)
    s.on_message(1, msg(1, cost=3.0), 0.1)  # the neighbour is one round ahead
    _, inbox = s.advance(0.1, [1])
    assert inbox[1].cost == 5.0  # round 1 steps on round-0 messages
    assert s.ready(0.1)  # and the round-1 message is already held for round 2
    _, inbox = s.advance(0.1, [1])
    assert inbox[1].cost == 3.0


def test_duplicates_and_stale_messages_are_ignored():
    s = started([1])
    s.advance(0.0, [1])
    assert s.on_message(1, msg(0), 0.1) == "accepted"
    assert s.on_message(1, msg(0), 0.2) == "duplicate"
    s.advance(0.2, [1])
    s.on_message(1, msg(1), 0.3)
    s.advance(0.3, [1])
    assert s.on_message(1, msg(0), 0.4) == "stale"
    assert s.counters["duplicate"] == 1 and s.counters["stale"] == 1


def test_a_lost_round_is_covered_by_a_later_message():
    s = started([1])
    s.advance(0.0, [1])
    s.on_message(1, msg(1, cost=2.0), 0.1)  # its round-0 message was lost
    assert s.ready(0.1)
    _, inbox = s.advance(0.1, [1])
    assert inbox[1].cost == 2.0  # the oldest later one stands in


def test_lost_liveliness_drops_a_neighbour_until_it_speaks_again():
    s = started()
    s.advance(0.0, [1, 2])
    s.on_message(1, msg(0), 0.1)
    s.on_liveliness(2, False, 0.1)
    assert s.ready(0.1)
    _, inbox = s.advance(0.1, [1, 2])
    assert set(inbox) == {1}  # not used by the node either
    assert s.counters["dropped_liveliness"] == 1
    s.on_message(1, msg(1), 0.2)
    assert s.ready(0.2)  # 2 stays dropped while silent
    s.on_message(2, msg(1), 0.3)  # speaks again: back in the wait set and the inbox
    _, inbox = s.advance(0.3, [1, 2])
    assert set(inbox) == {1, 2} and s.counters["rejoined"] == 1
    assert s.blocking(0.3) == {1, 2}


def test_a_silent_neighbour_is_dropped_after_the_timeout():
    s = started(timeout=1.0)
    s.advance(0.0, [1, 2])
    s.on_message(1, msg(0), 0.1)
    assert not s.ready(0.5)
    assert s.deadline(0.5) == pytest.approx(1.0)  # 2 has been waited for since the start
    assert not s.ready(0.99)
    assert s.ready(1.0)
    assert s.counters["dropped_timeout"] == 1
    _, inbox = s.advance(1.0, [1, 2])
    assert set(inbox) == {1}


def test_silence_before_the_start_does_not_count():
    s = AlphaSynchronizer(SyncConfig(timeout=1.0))
    s.sensed([1], 0.0)
    s.on_liveliness(1, True, 0.0)
    s.start(10.0)
    s.advance(10.0, [1])
    assert not s.ready(10.5) and s.blocking(10.5) == {1}


def test_unseen_neighbours_are_not_waited_for_with_liveliness():
    s = started([1, 2], alive=False)
    s.on_liveliness(1, True, 0.0)
    s.advance(0.0, [1, 2])
    assert s.blocking(0.1) == {1}  # 2 has no token and never spoke


def test_without_liveliness_every_sensed_neighbour_is_waited_for():
    s = started([1, 2], alive=False, liveliness=False, timeout=1.0)
    s.advance(0.0, [1, 2])
    assert s.blocking(0.1) == {1, 2}
    s.on_message(1, msg(0), 0.2)
    assert s.ready(1.0) and s.counters["dropped_timeout"] == 1


def test_isolated_robot_idles_instead_of_spinning():
    s = started([], repeat=0.5)
    s.advance(0.0, [])
    assert not s.ready(0.1)
    assert s.deadline(0.1) == pytest.approx(0.5)
    assert s.ready(0.5)


def test_minimum_round_period():
    s = started([1], period=2.0)
    s.advance(0.0, [1])
    s.on_message(1, msg(0), 0.1)
    assert not s.ready(1.9) and s.deadline(1.9) == pytest.approx(2.0)
    assert s.ready(2.0)


def test_repeat_interval_stretches_with_slow_rounds():
    s = started([1], repeat=0.05, timeout=2.0)
    s.advance(0.0, [1])
    s.sent(0.0)
    assert not s.repeat_due(0.04) and s.repeat_due(0.05)
    s.on_message(1, msg(0), 1.0)
    s.advance(1.0, [1])  # that round took 1 s
    s.sent(1.0)
    assert s.timeout == pytest.approx(24.0)  # 24 slow rounds, not the configured 2 s
    assert s.repeat_interval == pytest.approx(3.0)  # three slow rounds: never faster than rounds go
    assert not s.repeat_due(3.9) and s.repeat_due(4.0)


def test_repeat_interval_stays_under_an_eighth_of_the_timeout():
    s = started([1], repeat=0.5, timeout=2.0)
    s.advance(0.0, [1])
    s.on_message(1, msg(0), 0.05)
    s.advance(0.05, [1])  # a fast round: the configured timeout holds
    assert s.timeout == pytest.approx(2.0)
    assert s.repeat_interval == pytest.approx(2.0 / 8.0)  # not the configured 0.5 s


def test_a_round_slowed_by_one_loss_does_not_stretch_repeats():
    s = started([1], repeat=0.5, timeout=2.0)
    s.advance(0.0, [1])
    s.sent(0.0)
    s.sent(0.25, repeat=True)  # our message was lost: the repeat brought the neighbour's
    s.on_message(1, msg(0), 0.3)
    s.advance(0.3, [1])
    assert s.repeat_interval == pytest.approx(2.0 / 8.0)  # as if no round had been measured


def test_a_round_that_needed_repeat_after_repeat_stretches_them_up_to_three_intervals():
    """On an overloaded host every round outlasted several repeats: counting none of them kept the
    interval at its shortest, and repeats then made up most of what the swarm sent."""
    s = started([1], repeat=0.5, timeout=2.0)
    s.advance(0.0, [1])
    s.sent(0.0)
    for t in (0.25, 0.5, 0.75, 1.0):
        s.sent(t, repeat=True)
    s.on_message(1, msg(0), 3.0)
    s.advance(3.0, [1])  # a 3 s round, counted as the configured 0.5 s
    assert s.timeout == pytest.approx(24 * 0.5)
    assert s.repeat_interval == pytest.approx(3 * 0.5)
    s.sent(3.0)
    s.sent(4.5, repeat=True)
    s.on_message(1, msg(1), 4.6)
    s.advance(4.6, [1])  # one repeat: not counted, the stretch stays
    assert s.repeat_interval == pytest.approx(1.5)
    s.sent(4.6)
    s.on_message(1, msg(2), 4.65)
    s.advance(4.65, [1])  # a clean round measures the pace again
    assert s.repeat_interval == pytest.approx(2.0 / 8.0)


def test_unblocked_once_every_awaited_message_is_in():
    s = started([1, 2])
    s.advance(0.0, [1, 2])
    assert not s.unblocked
    s.on_message(1, msg(0), 0.1)
    assert not s.unblocked
    s.on_message(2, msg(0), 0.2)
    assert s.unblocked and s.ready(0.2)


def test_a_neighbour_far_ahead_makes_us_jump():
    s = started([1, 2])
    s.advance(0.0, [1, 2])
    s.on_message(1, msg(40), 0.1)
    assert s.ready(0.1)  # no need to wait for 2
    rnd, inbox = s.advance(0.1, [1, 2])
    assert rnd == 40 and inbox[1].round == 40
    assert s.counters["jumps"] == 1


def test_a_fresh_robot_reads_wire_rounds_forward():
    s = started([1])
    far = 70_000 + 123  # a swarm that has run through many wraps of the wire's round counter
    payload = encode(msg(far))
    m = decode(payload, near_round=s.near_round)
    assert m.round % (1 << ROUND_BITS) == far % (1 << ROUND_BITS) and m.round >= 0
    s.on_message(1, m, 0.1)
    rnd, _ = s.advance(0.1, [1])
    assert rnd == m.round
    assert s.near_round == rnd  # after hearing someone, unwrap around our own round
    nxt = decode(encode(msg(far + 1)), near_round=s.near_round)
    assert nxt.round == rnd + 1


def test_a_robot_that_ran_alone_reads_older_rounds_as_older():
    s = started([1])
    for _ in range(20):  # alone for a while (less than a quarter of the wire cycle): ran ahead
        s.advance(0.0, [1])
    m = decode(encode(msg(2)), near_round=s.near_round)
    assert m.round == 2
    assert s.on_message(1, m, 0.1) == "accepted" and s.next_round == s.round + 1  # no jump


def test_neighbourhood_changes_enter_at_round_boundaries():
    s = started([1])
    s.advance(0.0, [1])
    s.sensed([1, 3], 0.1)  # 3 appears: not waited for before the boundary
    s.on_liveliness(3, True, 0.1)
    assert s.blocking(0.1) == {1}
    s.sensed([3], 0.2)  # 1 leaves: no longer waited for at once
    assert s.blocking(0.2) == set() and s.ready(0.5)  # (alone now: at the idle pace)
    s.advance(0.2, [3])
    assert s.blocking(0.3) == {3}


# --- a whole swarm through the synchronizer, with random delays: the same as the lock-step model -----


ROUNDS = 30


def _async_swarm(world: World, seed: int, max_delay: float, loss: float = 0.0) -> dict:
    """Discrete-event simulation: every message delivered after a random delay (out of order)."""
    rng = random.Random(seed)
    mission = world.scenario.mission
    readings = world.sense_all()
    ids = world.robot_ids()
    cfg = SyncConfig(timeout=1e9, repeat=0.05)
    nodes = {i: BellmanFordNode(i, mission) for i in ids}
    syncs = {i: AlphaSynchronizer(cfg) for i in ids}
    reports: dict = {}
    changed = {i: 0 for i in ids}
    out: dict[int, bytes] = {}
    events: list = []
    seq = 0
    for i in ids:
        nbrs = [nb.id for nb in readings[i].neighbors]
        syncs[i].sensed(nbrs, 0.0)
        for j in nbrs:
            syncs[i].on_liveliness(j, True, 0.0)
        syncs[i].start(0.0)

    def publish(i: int, now: float, repeat: bool = False) -> None:
        nonlocal seq
        syncs[i].sent(now, repeat=repeat)
        for nb in readings[i].neighbors:
            if rng.random() < loss:
                continue
            seq += 1
            heapq.heappush(events, (now + rng.uniform(0, max_delay), seq, "msg", nb.id, i, out[i]))
        seq += 1
        heapq.heappush(events, (now + syncs[i].repeat_interval, seq, "tick", i, i, b""))

    def try_step(i: int, now: float) -> None:
        s = syncs[i]
        while s.ready(now) and s.round < ROUNDS:
            rnd, inbox = s.advance(now, [nb.id for nb in readings[i].neighbors])
            rep, m = nodes[i].step(rnd, readings[i], inbox)
            prev = reports.get(i)
            if prev is None or (prev.cost, prev.next_hop) != (rep.cost, rep.next_hop):
                changed[i] = rnd
            reports[i] = rep
            out[i] = encode(m)
            publish(i, now)

    for i in ids:
        try_step(i, 0.0)
    while events:
        now, _, kind, dst, src, payload = heapq.heappop(events)
        if now > 3.0 or all(s.round >= ROUNDS for s in syncs.values()):  # [s] simulated
            break
        if kind == "msg":
            syncs[dst].on_message(src, decode(payload, near_round=syncs[dst].near_round), now)
        else:
            if syncs[dst].repeat_due(now):
                publish(dst, now, repeat=True)  # schedules the next tick
            else:
                seq += 1
                heapq.heappush(events, (syncs[dst].deadline(now) or now + 0.05, seq, "tick", dst, dst, b""))
        try_step(dst, now)
    return {"reports": reports, "last_change": max(changed.values())}


@pytest.mark.parametrize("seed", [1])
def test_random_delays_give_exactly_the_lock_step_rounds(seed):
    world = World(load_scenario("fig8_doors"))
    swarm = MemorySwarm(world, world.scenario.mission)
    _, last, _ = swarm.run_until_settled(max_rounds=ROUNDS)
    got = _async_swarm(world, seed, max_delay=0.01)
    assert got["last_change"] == last
    for i, rep in swarm.reports.items():
        g = got["reports"][i]
        assert (g.cost, g.next_hop) == (rep.cost, rep.next_hop)


def test_losses_are_recovered_by_repeats():
    world = World(load_scenario("fig8_doors"))
    swarm = MemorySwarm(world, world.scenario.mission)
    swarm.run_until_settled(max_rounds=ROUNDS)
    got = _async_swarm(world, 3, max_delay=0.01, loss=0.1)
    for i, rep in swarm.reports.items():
        assert got["reports"][i].round >= 20  # well past convergence (round 9)
        assert (got["reports"][i].cost, got["reports"][i].next_hop) == (rep.cost, rep.next_hop)


@pytest.mark.parametrize("seed", range(20))
def test_the_kept_wait_set_is_what_member_says(seed):
    """The synchronizer keeps the set it waits for up to date by hand on every input (on_message and
    advance write out _member() and _Peer.last() for speed). After any inputs it must hold exactly
    the members, by _member(), that have not yet sent our round, and the silence timeouts count from
    must be the earliest last() among them. (At most one sensing a round here: a second one never
    restores a neighbour that the first took out, which _member() alone does not know.)"""
    rng = random.Random(seed)
    peers = range(1, 7)
    s = AlphaSynchronizer(SyncConfig(timeout=1e9, liveliness=rng.random() < 0.7))
    now = 0.0
    s.sensed(rng.sample(peers, 3), now)
    s.start(now)
    s.advance(now, rng.sample(peers, 3))
    sensed_this_round = False
    for _ in range(300):
        now += rng.random() * 0.1
        op = rng.random()
        j = rng.choice(peers)
        if op < 0.5:
            s.on_message(j, msg(max(0, s.round + rng.randint(-2, 3))), now)
        elif op < 0.65:
            s.on_liveliness(j, rng.random() < 0.7, now)
        elif op < 0.8 and not sensed_this_round:
            s.sensed(rng.sample(peers, rng.randint(0, 5)), now)
            sensed_this_round = True
        else:
            s.advance(now, rng.sample(peers, rng.randint(0, 5)))
            sensed_this_round = False
        p = s._peers
        expected = {k for k in s._nbrs if s._member(k, p[k]) and p[k].top < s.round}
        assert s.blocking(now) == expected
        if expected:
            assert s._silence_start() == min(p[k].last() for k in expected)
