"""StateBus and the packed process's ZenohBatchTransport: which keys a process listens to and declares,
and what a batch may carry (no Zenoh session needed)."""

from __future__ import annotations

from collections import Counter

import msgpack

from agent.protocol.keys import Keys, batch_range, batch_runs
from agent.zenoh.statebus import StateBus

K = Keys("t")


class FakeDeclared:
    def __init__(self, log: list, key: str) -> None:
        self.log, self.key = log, key

    def put(self, payload: bytes) -> None:
        self.log.append((self.key, payload))

    def undeclare(self) -> None:
        self.log.append((self.key, None))  # (None: withdrawn)


class FakeSession:
    def __init__(self) -> None:
        self.puts: list[tuple[str, bytes]] = []
        self.tokens: list[str] = []
        self.withdrawn: list[tuple[str, None]] = []
        self.publishers: list[str] = []

    def declare_publisher(self, key: str, **_kw) -> FakeDeclared:
        self.publishers.append(key)
        return FakeDeclared(self.puts, key)

    def liveliness(self) -> FakeSession:
        return self

    def declare_token(self, key: str) -> FakeDeclared:
        self.tokens.append(key)
        return FakeDeclared(self.withdrawn, key)


class FakeLoop:
    def __init__(self) -> None:
        self.soon: list = []

    def call_soon(self, fn) -> None:
        self.soon.append(fn)

    def run_once(self) -> None:
        todo, self.soon = self.soon, []
        for fn in todo:
            fn()


class FakeHub:
    """What StateBus uses of agent.zenoh.hub.Hub, with deliveries made by hand."""

    def __init__(self) -> None:
        self.session = FakeSession()
        self.loop = FakeLoop()
        self.subs: dict[str, list] = {}
        self.alive_subs: dict[str, list] = {}
        self.counters: Counter[str] = Counter()

    def subscribe(self, key, handler, *, urgent=True, remote=False) -> None:
        self.subs.setdefault(key, []).append(handler)

    def unsubscribe(self, key, handler) -> None:
        self.subs[key].remove(handler)
        if not self.subs[key]:
            del self.subs[key]

    def subscribe_alive(self, key, handler) -> None:
        self.alive_subs.setdefault(key, []).append(handler)

    def unsubscribe_alive(self, key, handler) -> None:
        self.alive_subs[key].remove(handler)

    def set_urgent(self, key, delta) -> None:
        pass

    def handoff(self, fn, arg) -> None:
        fn(arg)

    def put(self, key: str, payload: bytes) -> None:
        for h in list(self.subs.get(key, ())):
            h(payload)

    def token(self, key: str, present: bool) -> None:
        for pattern, hs in self.alive_subs.items():
            if pattern == key or (pattern.endswith("/*") and key.rsplit("/", 1)[0] == pattern[:-2]):
                for h in list(hs):
                    h((key, present))


def test_batch_runs_and_ranges():
    assert batch_runs([3, 0, 1, 2, 7, 9, 10]) == [(0, 3), (9, 10)]
    assert batch_runs([5]) == []
    assert batch_range(K.batch(10, 19)) == (10, 19)


def test_a_neighbour_is_heard_on_its_own_key_until_its_batch_is_announced():
    hub = FakeHub()
    bus = StateBus(hub, K, [100])  # a robot alone: no batch of its own
    got: list[list[tuple[int, bytes]]] = []
    bus.watch(5, got.append)
    assert K.state(5) in hub.subs and K.batch(0, 7) not in hub.subs
    hub.token(K.batch(0, 7), True)
    assert K.batch(0, 7) in hub.subs and K.state(5) not in hub.subs  # one declaration for the batch
    hub.put(K.batch(0, 7), msgpack.packb([5, b"s5", 6, b"s6"]))
    assert got == [[(5, b"s5")]]  # robot 6 is nobody's neighbour here
    hub.token(K.batch(0, 7), False)  # that process is gone
    assert K.state(5) in hub.subs and K.batch(0, 7) not in hub.subs
    bus.unwatch(5, got.append)
    assert not hub.subs


def test_a_packed_process_announces_its_runs_and_a_robot_between_gaps_by_its_own_token():
    """A robot between the gaps of a packed process's ids speaks on its own key, alone: it has an alive
    token as a robot alone in its process has (the access control grants it). Without one the
    monitor never counted it alive, and a swarm with such a robot never started; killed, the token
    goes and a gone token says so."""
    from agent.protocol.keys import id_spans
    from agent.zenoh.batches import ZenohBatchTransport

    hub = FakeHub()
    net = ZenohBatchTransport(hub, K, id_spans([0, 1, 2, 4, 6, 7]))  # type: ignore[arg-type]
    net.announce()
    assert hub.session.tokens == [K.batch(0, 2), K.alive(4), K.batch(6, 7)]
    net.gone(4)
    assert hub.session.withdrawn == [(K.alive(4), None)] and hub.session.tokens[-1] == K.gone(4)
    net.close()  # every token goes, each once
    assert sorted(k for k, _ in hub.session.withdrawn) == sorted(hub.session.tokens)


def test_a_robot_alone_has_its_publishers_before_its_first_round():
    """Declared at attach, not at the first put: on a busy host the first puts of a publisher declared
    just before them were lost for seconds, and the robot's neighbours dropped it in round 0."""
    hub = FakeHub()
    bus = StateBus(hub, K, [100])
    bus.attach(100)
    assert sorted(hub.session.publishers) == sorted([K.state(100), K.report(100)])
    bus.publish(100, b"s")
    bus.publish_report(100, b"r")
    assert hub.session.puts == [(K.state(100), b"s"), (K.report(100), b"r")]
    assert len(hub.session.publishers) == 2  # the same publishers, not new ones
    packed = StateBus(FakeHub(), K, range(10, 20))
    packed.attach(10)  # a packed process's robots speak in their batch: no publisher of their own
    assert K.state(10) not in packed.hub.session.publishers


def test_a_batch_speaks_only_for_its_own_range_and_garbage_is_counted():
    hub = FakeHub()
    bus = StateBus(hub, K, [100])
    got: list[list[tuple[int, bytes]]] = []
    for j in (5, 12):
        bus.watch(j, got.append)
    hub.token(K.batch(0, 7), True)
    hub.put(K.batch(0, 7), msgpack.packb([12, b"forged", 5, 17, 5, b"ok"]))
    hub.put(K.batch(0, 7), b"\xc1 garbage")
    hub.put(K.batch(0, 7), msgpack.packb([5]))  # odd length
    assert got == [[(5, b"ok")]]
    hub.token(K.batch_all[:-1] + "not-a-range", True)
    assert bus.refused == Counter(batch_entry=2, batch=2, batch_token=1)


def test_a_process_reports_its_bad_batches_by_reason_through_one_robot():
    from agent.core.types import NodeReport, SafetyClass
    from agent.protocol.reports import encode_report
    from agent.run.agent import Agent
    from agent.zenoh.transport import ZenohTransport
    from deploy.observe.view import SwarmView
    from sim_world.local_sensors import WorldSensors
    from sim_world.scenario import load_scenario
    from sim_world.world import World

    world = World(load_scenario("fig11a_rotation_penalty"))
    hub = FakeHub()
    bus = StateBus(hub, K, range(2, 5))
    agents = {
        rid: Agent(rid, world.scenario.mission, ZenohTransport(bus, rid), WorldSensors(world, rid))
        for rid in range(2, 5)
    }
    for a in agents.values():
        a.transport.bind(lambda burst: None, lambda j, present: None, lambda p: None)
    agents[3].bad["undecodable"] += 1  # a robot's own refusal
    bus.watch(12, lambda burst: None)
    hub.token(K.batch(10, 19), True)
    hub.put(K.batch(10, 19), msgpack.packb([12, b"ok", 3, b"forged"]))
    hub.put(K.batch(10, 19), b"\xc1")
    truth = {"v": 1, "scenario": world.scenario.to_json(), "ops": [], "version": 0, "sv": {}, "started": True}
    v = SwarmView(truth)

    def report_all() -> None:
        for rid, a in agents.items():
            node = NodeReport(rid, 5, SafetyClass.S, 1.0, None, 2.0, 0, 1, ())
            v.on_report(rid, encode_report(node, changed=1, sense_version=0, stats=a.statistics()), 0.0)
            v.on_alive(K.alive(rid), True)

    report_all()
    assert v.totals()["bad_reasons"] == {"batch": 1, "batch_entry": 1, "undecodable": 1}
    assert v.totals()["bad"] == 3 and v.status()["bad_messages"] == 3
    assert agents[2].statistics().bad_reasons == {"batch": 1, "batch_entry": 1}  # the lowest id carries them
    agents[2].transport.close()  # robot 2 leaves the world: robot 3 carries them now, once
    v.set_truth({**truth, "ops": [{"op": "remove", "id": 2}], "version": 1})
    del agents[2]
    report_all()
    assert v.totals()["bad_reasons"] == {"batch": 1, "batch_entry": 1, "undecodable": 1}


def test_a_packed_process_sends_one_sample_per_loop_pass_and_hears_itself_directly():
    hub = FakeHub()
    bus = StateBus(hub, K, range(10, 20))
    assert hub.session.tokens == [K.batch(10, 19)]
    near: list[list[tuple[int, bytes]]] = []  # robot 11 and 12's neighbour in the same process
    far: list[list[tuple[int, bytes]]] = []  # robot 12's other neighbour
    for j in (11, 12):
        bus.watch(j, near.append)
    bus.watch(12, far.append)
    assert K.state(11) not in hub.subs  # never listened to on the network
    for rid in (10, 11, 12):
        bus.publish(rid, f"m{rid}".encode())
    bus.publish(11, b"m11 again")  # a repeat in the same pass replaces the first on the network
    assert near == [] and hub.session.puts == []
    hub.loop.run_once()
    # one burst per local robot per pass, every message in the order sent
    assert near == [[(11, b"m11"), (12, b"m12"), (11, b"m11 again")]] and far == [[(12, b"m12")]]
    ((key, payload),) = hub.session.puts
    assert key == K.batch(10, 19)
    assert msgpack.unpackb(payload) == [10, b"m10", 11, b"m11 again", 12, b"m12"]


def test_a_packed_process_watches_liveliness_once_for_all_its_robots():
    hub = FakeHub()
    bus = StateBus(hub, K, range(10, 20))
    seen: list[tuple[int, bool]] = []
    hub.token(K.alive(3), True)  # before anybody watches robot 3
    bus.watch_alive(3, lambda ev: seen.append((3, ev[1])))
    bus.watch_alive(4, lambda ev: seen.append((4, ev[1])))
    hub.token(K.alive(4), True)
    hub.token(K.alive(3), False)
    assert seen == [(3, True), (4, True), (3, False)]
    assert list(hub.alive_subs) == [K.batch_all, K.alive_all]


def _signed_bus(tmp_path):
    from agent.signing.material import write_signing_material
    from agent.signing.signers import Signing

    roster = write_signing_material(tmp_path, [("agents-0", list(range(8))), ("robot-100", [100])], "t")
    packed = Signing.load(roster, tmp_path / "agents-0.sign", range(8))
    alone = Signing.load(roster, tmp_path / "robot-100.sign", [100])
    return packed, alone


def _signed_batch(packed, sign=None, version=2) -> bytes:
    import numpy as np

    from agent.core.paper.batch_wire import Evidence, encode_batch
    from agent.core.paper.columns import Messages
    from agent.core.paper.wire import encode
    from agent.core.types import SafetyClass, StateMessage
    from agent.signing.batches import batch_signer
    from agent.signing.envelope import encode_core

    ids = np.arange(8)
    msgs = [StateMessage(3, SafetyClass.S, 0.0 if i == 0 else float(i), hops=min(i, 1)) for i in range(8)]
    cols, sent = Messages.of(msgs)
    if version == 1:
        return encode_batch(3, ids, sent, cols)
    signer = batch_signer(packed, goal=0)
    next_hop = np.array([-1, *([0] * 7)])
    cert = signer.sign_core(encode_core(5, encode(msgs[5]), 0, [0, 4, 100]))
    ev = Evidence(next_hop, [], {}, [(cert.core, cert.sig)])
    return encode_batch(3, ids, sent, cols, ev, sign or signer.sign_batch)


def test_a_signed_bus_hands_a_robot_alone_its_packed_neighbours_rows_as_checked_envelopes(tmp_path):
    from agent.signing.envelope import Envelope
    from agent.signing.material import SigningKey

    packed, alone = _signed_bus(tmp_path)
    hub = FakeHub()
    bus = StateBus(hub, K, [100], alone, goal=0)
    got: list = []
    bus.watch(5, got.extend)
    hub.token(K.batch(0, 7), True)
    hub.put(K.batch(0, 7), _signed_batch(packed))
    [(rid, env)] = got
    assert rid == 5 and isinstance(env, Envelope)
    assert env.vouched and env.advert.next_hop == 0 and env.advert.heard == {0, 4, 100}  # its cert
    assert env.advert.msg.cost == 5.0
    hub.put(K.batch(0, 7), _signed_batch(packed, version=1))
    hub.put(K.batch(0, 7), _signed_batch(packed, sign=SigningKey.generate().sign))
    hub.put(K.batch(0, 7), msgpack.packb([5, b"s5"]))  # the older form of batch: unsigned too
    assert len(got) == 1
    assert bus.refused == Counter(batch_unsigned=2, batch_signature=1)
