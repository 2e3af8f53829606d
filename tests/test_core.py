"""The sans-IO core on its own: thresholds, Table 1, angles, the node, the wire format."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import msgpack
import pytest
from hypothesis import given
from hypothesis import strategies as st

from agent.core.classify import classify, gamma, theta_d
from agent.core.geometry import delta, mod_pi, wrap_angle
from agent.core.paper.cost import edge_cost
from agent.core.paper.node import BellmanFordNode
from agent.core.paper.wire import MAX_PAYLOAD, decode, encode
from agent.core.routes import Route, Rule, best_route
from agent.core.types import (
    CostParams,
    Metric,
    Mission,
    NeighborObs,
    ObjectSpec,
    SafetyClass,
    SensorReading,
    StateMessage,
)
from agent.core.wire import ROUND_BITS, SEQ_BITS, WireError, unwrap

OBJ = ObjectSpec(length=0.8, width=0.3)
S, SM, U = SafetyClass.S, SafetyClass.SM, SafetyClass.U


def test_core_imports_no_io():
    core = Path(__file__).resolve().parents[1] / "agent" / "core"
    banned = {"asyncio", "zenoh", "time", "socket", "subprocess", "threading", "os", "io", "select"}
    for f in core.glob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name.split(".")[0] for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module.split(".")[0]]
            assert not banned & set(names), f"{f.name} imports {banned & set(names)}"


class TestClassification:
    def test_s_at_exactly_half_maxdim(self):
        assert classify(OBJ.max_dim / 2, OBJ) is S

    def test_sm_just_below_half_maxdim(self):
        assert classify(math.nextafter(OBJ.max_dim / 2, 0), OBJ) is SM

    def test_sm_at_exactly_half_mindim(self):
        assert classify(OBJ.min_dim / 2, OBJ) is SM

    def test_u_just_below_half_mindim(self):
        assert classify(math.nextafter(OBJ.min_dim / 2, 0), OBJ) is U

    def test_maxdim_is_the_diagonal(self):
        assert OBJ.max_dim == pytest.approx(math.hypot(0.8, 0.3))
        assert OBJ.min_dim == 0.3

    def test_gamma_is_one_at_the_sm_u_boundary(self):
        assert gamma(OBJ.min_dim / 2, OBJ) == 1.0
        assert gamma(0.3, OBJ) == 2.0

    @given(st.floats(-10, 10))
    def test_theta_d_parallel_to_wall(self, bearing):
        t = theta_d(bearing)
        assert 0 <= t < math.pi
        # orthogonal to the normal, which points along the bearing
        assert abs(math.cos(t - bearing)) < 1e-9


class TestDelta:
    def test_opposite_orientations_are_the_same_footprint(self):
        assert delta(0.3, 0.3 + math.pi) == pytest.approx(0.0, abs=1e-12)

    def test_quarter_turn_is_the_largest(self):
        assert delta(0.0, math.pi / 2) == pytest.approx(math.pi / 2)
        assert delta(0.0, 3 * math.pi / 4) == pytest.approx(math.pi / 4)

    @given(st.floats(-20, 20), st.floats(-20, 20))
    def test_symmetric_and_bounded(self, a, b):
        assert delta(a, b) == pytest.approx(delta(b, a), abs=1e-9)
        assert -1e-12 <= delta(a, b) <= math.pi / 2 + 1e-12

    def test_wrap_and_mod(self):
        assert wrap_angle(math.pi) == pytest.approx(-math.pi)
        assert mod_pi(-0.1) == pytest.approx(math.pi - 0.1)
        assert 0 <= mod_pi(-1e-18) < math.pi


class TestTable1:
    P = CostParams(alpha=3.0, force=2.0, torque=0.5)

    def test_s_to_s(self):
        assert edge_cost(S, None, S, None, 0.7, self.P) == pytest.approx(2.0 * 0.7)

    def test_sm_to_s(self):
        assert edge_cost(SM, 0.4, S, None, 0.7, self.P) == pytest.approx(2.0 * 0.7)

    def test_s_to_sm_worst_case_rotation(self):
        assert edge_cost(S, None, SM, 1.0, 0.7, self.P) == pytest.approx(3.0 * 2.0 * 0.7 + 0.5 * math.pi / 2)

    def test_sm_to_sm_rotation_modulo_pi(self):
        w = edge_cost(SM, 0.1, SM, 0.1 + math.pi - 0.2, 0.7, self.P)
        assert w == pytest.approx(3.0 * 2.0 * 0.7 + 0.5 * 0.2)

    def test_u_is_not_traversable(self):
        assert edge_cost(U, None, S, None, 0.7, self.P) is None
        assert edge_cost(S, None, U, None, 0.7, self.P) is None

    def test_hops_metric(self):
        p = CostParams(alpha=2.0, metric=Metric.HOPS)
        assert edge_cost(S, None, S, None, 0.3, p) == 1.0
        assert edge_cost(S, None, SM, 0.0, 0.3, p) == 2.0

    def test_directed(self):
        assert edge_cost(S, None, SM, 0.0, 1.0, self.P) != edge_cost(SM, 0.0, S, None, 1.0, self.P)


def reading(neighbors, d_min=10.0, bearing=0.0):
    return SensorReading(tuple(NeighborObs(*n) for n in neighbors), d_min, bearing)


class TestNode:
    mission = Mission(OBJ, CostParams(alpha=2.0, torque=1.0), goal=0)

    def test_goal_has_zero_cost_at_round_zero(self):
        rep, msg = BellmanFordNode(0, self.mission).step(0, reading([]), {})
        assert rep.cost == 0.0 and rep.next_hop is None and msg.cost == 0.0

    def test_picks_the_cheaper_neighbour(self):
        node = BellmanFordNode(5, self.mission)
        inbox = {1: StateMessage(3, S, 4.0), 2: StateMessage(3, S, 3.5)}
        rep, _ = node.step(4, reading([(1, 0.5, 0.0, 0.0), (2, 1.5, 1.0, 0.3)]), inbox)
        assert rep.next_hop == 1 and rep.cost == pytest.approx(4.5)

    def test_ties_break_on_lower_id(self):
        node = BellmanFordNode(5, self.mission)
        inbox = {7: StateMessage(3, S, 1.0), 3: StateMessage(3, S, 1.0)}
        rep, _ = node.step(4, reading([(7, 0.5, 0.0, 0.0), (3, 0.5, 2.0, 0.0)]), inbox)
        assert rep.next_hop == 3

    def test_neighbour_theta_is_rotated_into_own_frame(self):
        # Both robots SM along the same wall, but headings differ by 0.5 rad: no rotation cost.
        node = BellmanFordNode(5, self.mission)
        own_bearing = 0.0  # wall straight ahead: own theta_d = pi/2
        nb_theta = math.pi / 2 - 0.5  # the same wall direction seen from a frame rotated by +0.5
        inbox = {1: StateMessage(3, SM, 1.0, theta_d=nb_theta)}
        # the neighbour beside us along the wall (ahead, it would be behind the wall: witness.py)
        rep, _ = node.step(4, reading([(1, 0.4, math.pi / 2, 0.5)], d_min=0.3, bearing=own_bearing), inbox)
        assert rep.cls is SM
        assert rep.cost == pytest.approx(1.0 + 2.0 * 0.4, abs=1e-12)

    def test_u_robot_has_no_route_even_with_neighbours(self):
        node = BellmanFordNode(5, self.mission)
        rep, msg = node.step(4, reading([(1, 0.4, 0.0, 0.0)], d_min=0.01), {1: StateMessage(3, S, 1.0)})
        assert rep.cls is U and rep.cost is None and msg.cost is None

    def test_plain_rule_recomputes_rather_than_keeping_a_minimum(self):
        node = BellmanFordNode(5, self.mission, rule=Rule.PLAIN)
        r = reading([(1, 0.5, 0.0, 0.0)])
        rep1, _ = node.step(1, r, {1: StateMessage(0, S, 1.0)})
        rep2, _ = node.step(2, r, {1: StateMessage(1, S, 9.0)})
        assert rep1.cost == pytest.approx(1.5) and rep2.cost == pytest.approx(9.5)


class TestFeasibility:
    mission = Mission(OBJ, CostParams(), goal=0)
    two = reading([(1, 0.5, 0.0, 0.0), (2, 0.5, 1.0, 0.0)])

    def test_a_worse_route_under_the_same_seq_is_refused_and_a_newer_seq_asked_for(self):
        node = BellmanFordNode(5, self.mission)
        node.step(1, self.two, {1: StateMessage(0, S, 1.0, hops=2, seq=4)})
        rep, msg = node.step(2, self.two, {1: StateMessage(1, S, 9.0, hops=2, seq=4)})
        assert rep.cost is None and msg.request and msg.seq == 4

    def test_a_newer_seq_is_feasible_whatever_its_cost(self):
        node = BellmanFordNode(5, self.mission)
        node.step(1, self.two, {1: StateMessage(0, S, 1.0, hops=2, seq=4)})
        rep, msg = node.step(2, self.two, {1: StateMessage(1, S, 9.0, hops=2, seq=5)})
        assert rep.cost == pytest.approx(9.5) and not msg.request and msg.seq == 5

    def test_a_cheaper_route_under_the_same_seq_is_taken_at_once(self):
        node = BellmanFordNode(5, self.mission)
        node.step(1, self.two, {1: StateMessage(0, S, 3.0, hops=2, seq=4)})
        rep, _ = node.step(
            2, self.two, {1: StateMessage(1, S, 3.0, hops=2, seq=4), 2: StateMessage(1, S, 1.0, seq=4)}
        )
        assert rep.next_hop == 2 and rep.cost == pytest.approx(1.5)

    def test_own_stale_route_echoed_back_is_not_feasible(self):
        # 5 routed via 1 at cost 1.5; 1 loses its route and now offers 5's old cost plus a hop: a loop.
        node = BellmanFordNode(5, self.mission)
        node.step(1, self.two, {1: StateMessage(0, S, 1.0, hops=1, seq=4)})
        rep, msg = node.step(2, self.two, {1: StateMessage(1, S, 2.0, hops=3, seq=4)})
        assert rep.cost is None and msg.request

    def test_the_goal_answers_a_request_with_a_newer_seq_once(self):
        goal = BellmanFordNode(0, self.mission)
        one = reading([(1, 0.5, 0.0, 0.0)])
        _, m0 = goal.step(1, one, {})
        _, m1 = goal.step(2, one, {1: StateMessage(1, S, None, seq=m0.seq, request=True)})
        _, m2 = goal.step(3, one, {1: StateMessage(2, S, None, seq=m0.seq, request=True)})
        assert m1.seq == m0.seq + 1 and m2.seq == m1.seq and m1.cost == 0.0

    def test_the_goal_jumps_past_a_corrupted_future_seq(self):
        goal = BellmanFordNode(0, self.mission)
        _, m = goal.step(
            1, reading([(1, 0.5, 0.0, 0.0)]), {1: StateMessage(0, S, None, seq=90, request=True)}
        )
        assert m.seq == 91

    def test_requests_travel_through_routed_nodes_that_cannot_answer_them(self):
        node = BellmanFordNode(5, self.mission)
        inbox = {1: StateMessage(0, S, 1.0, seq=4), 2: StateMessage(0, S, None, seq=4, request=True)}
        _, msg = node.step(1, self.two, inbox)
        assert msg.request and msg.cost is not None and msg.seq == 4
        inbox[1] = StateMessage(1, S, 1.0, seq=5)
        _, msg = node.step(2, self.two, inbox)
        assert not msg.request and msg.seq == 5

    def test_messages_from_non_neighbours_are_ignored(self):
        node = BellmanFordNode(5, self.mission)
        rep, _ = node.step(1, reading([]), {1: StateMessage(0, S, 0.0)})
        assert rep.cost is None

    def test_best_route_tolerates_float_noise(self):
        r = best_route([Route(1.0 + 1e-15, 3, 2), Route(1.0, 3, 9)])
        assert r is not None and r.next_hop == 2

    def test_equal_costs_prefer_fewer_hops(self):
        r = best_route([Route(1.0, 4, 2), Route(1.0, 3, 9)])
        assert r is not None and r.next_hop == 9

    def test_zero_cost_edges_do_not_loop(self):
        # alpha = 0, tau = 0: moving into an SM robot costs nothing. Two SM robots 1 and 2 side by side,
        # 1 next to the goal 0. Robot 2 must route via 1 (fewer hops), and 1 must not route via 2.
        m = Mission(OBJ, CostParams(alpha=0.0), goal=0)
        sm = {"d_min": 0.2, "bearing": math.pi / 2}
        r1 = BellmanFordNode(1, m).step(
            5,
            reading([(0, 0.5, 0.0, 0.0), (2, 0.5, math.pi, 0.0)], **sm),
            {
                0: StateMessage(4, SM, 0.0, theta_d=0.0, hops=0),
                2: StateMessage(4, SM, 0.0, theta_d=0.0, hops=2),
            },
        )[0]
        assert r1.next_hop == 0 and r1.hops == 1


def control(cls=0, request=0, rnd=0, seq=0, hops=0, version=1):
    return version << 30 | cls << 28 | request << 27 | rnd << 20 | seq << 12 | hops


class TestWire:
    @given(
        st.integers(0, 10**6),
        st.sampled_from([S, SM, U]),
        st.one_of(st.none(), st.floats(0, 1e6)),
        st.floats(0, math.pi, exclude_max=True),  # theta_d is mod_pi of a bearing
        st.integers(0, 10**6),
        st.integers(0, 4095),
        st.booleans(),
    )
    def test_round_trip_and_size(self, rnd, cls, cost, theta, seq, hops, request):
        cost = None if cls is U else cost
        msg = StateMessage(rnd, cls, cost, theta if cls is SM else None, hops, seq, request)
        payload = encode(msg)
        assert len(payload) <= MAX_PAYLOAD
        # the receiver is a round behind or ahead at most, and within a few sequence numbers
        back = decode(payload, near_round=rnd + 1, near_seq=seq - 3)
        assert back == msg  # floats travel exactly

    @given(
        st.integers(0, 10**6),
        st.integers(0, 10**6),
        st.lists(st.tuples(st.integers(-500, 10**6), st.integers(-500, 10**6)), min_size=1, max_size=4),
    )
    def test_decode_unwraps_as_unwrap_does(self, rnd, seq, receivers):
        """decode() unwraps both counters by hand, and reuses one decode for receivers near the same
        counters: every receiver must read what unwrap(), the specification, gives it."""
        payload = encode(StateMessage(rnd, S, 1.0, None, 3, seq))
        for near_round, near_seq in receivers:  # the first decodes afresh, later ones may hit the cache
            back = decode(payload, near_round, near_seq)
            assert back.round == unwrap(rnd % 2**ROUND_BITS, near_round, ROUND_BITS)
            assert back.seq == unwrap(seq % 2**SEQ_BITS, near_seq, SEQ_BITS)

    def test_unwrap_across_the_boundary(self):
        assert unwrap(2, 126, 7) == 130
        assert unwrap(127, 129, 7) == 127
        assert unwrap(0, 1000, 8) == 1024

    def test_hops_saturate(self):
        assert decode(encode(StateMessage(0, S, 1.0, hops=10**5))).hops == 4095

    @pytest.mark.parametrize(
        "payload,reason",
        [
            (b"\xc1", "undecodable"),
            (b"garbage that is far too long for a state message", "oversize"),
            (msgpack.packb([control(version=2), 1.0, None]), "version"),
            (msgpack.packb([control(), float("nan"), None]), "nan"),
            (msgpack.packb([control(), -1.0, None]), "negative_cost"),
            (msgpack.packb([control(), "x", None]), "types"),
            (msgpack.packb([control(), 1, None]), "types"),
            (msgpack.packb([control(cls=1), 1.0, None]), "types"),  # SM without theta_d
            (msgpack.packb([control(cls=0), 1.0, 0.5]), "types"),  # S with theta_d
            (msgpack.packb([control(cls=2), 1.0, None]), "types"),  # U with a cost
            (msgpack.packb([control(cls=3), 1.0, None]), "types"),
            (msgpack.packb([-1, 1.0, None]), "types"),
            (msgpack.packb([True, 1.0, None]), "types"),
            (msgpack.packb([control(), 1.0]), "shape"),
            (msgpack.packb({"a": 1}), "shape"),
        ],
    )
    def test_bad_payloads_are_named_rejections(self, payload, reason):
        with pytest.raises(WireError) as e:
            decode(payload)
        assert e.value.reason == reason

    @given(st.binary(max_size=40))
    def test_garbage_never_raises_anything_else(self, payload):
        try:
            decode(payload)
        except WireError:
            pass
