"""A packed process's sensing in bulk (agent/zenoh/world_sensors.py BulkWorldSensors, sim_world/service.py):
one query per run of its robots' ids, the world's pushes of a run's changed readings in one sample,
and the rules of docs/protocol.md "Readings and restarts" for every robot of it.

The decoder tests are pure; the others run a router, the world service and the sensors in this
process, each on its own session, over loopback.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Awaitable, Callable, Iterator
from pathlib import Path
from typing import Any

import msgpack
import pytest
import zenoh

from agent.core.types import NeighborObs, SensorReading
from agent.protocol.keys import Keys, batch_range, id_span, id_spans
from agent.protocol.messages import (
    MessageError,
    ReadingUpdate,
    decode_readings,
    decode_sense_versions,
    encode_reading,
    encode_readings,
    encode_sense_versions,
)
from agent.zenoh.config import make_config
from agent.zenoh.hub import Hub
from agent.zenoh.world_sensors import MAX_AHEAD, BulkWorldSensors, ReadingBook, WorldServiceSensors
from deploy.launch.supervisor import free_port
from sim_world.scenario import load_scenario
from sim_world.service import Journal, WorldService

SCENARIO = "fig8_doors"  # 89 robots, doors upper and lower


def _reading(*nbrs: int) -> SensorReading:
    return SensorReading(tuple(NeighborObs(j, 1.0, 0.0, 0.0) for j in nbrs), 2.0, 0.0)


# --- the payload and the key ------------------------------------------------------------------------------


def test_a_bulk_payload_decodes_to_its_entries():
    flat: list[int | bytes] = [3, encode_reading(_reading(4), 2, 9), 5, encode_reading(None, 7, 9)]
    r = decode_readings(encode_readings(9, 7, 2, 6, flat))
    assert (r.epoch, r.version, r.lo, r.hi) == (9, 7, 2, 6)
    assert [(rid, u.reading, u.version, u.epoch) for rid, u in r.entries] == [
        (3, _reading(4), 2, 9),
        (5, None, 7, 9),
    ]
    assert decode_readings(encode_readings(9, 7, 4, 4, [])).entries == []


def _packed(**fields: Any) -> bytes:
    m = {"v": 1, "ep": 9, "wv": 7, "lo": 2, "hi": 6, "rd": [3, encode_reading(_reading(4), 2, 9)]}
    m.update(fields)
    return msgpack.packb({k: v for k, v in m.items() if v is not ...})


@pytest.mark.parametrize(
    "payload",
    [
        b"",
        b"\xc1",
        msgpack.packb([1, 2]),
        _packed(v=2),
        _packed(v=True),
        _packed(ep=...),
        _packed(ep=-1),
        _packed(wv=1.5),
        _packed(lo=7),  # hi < lo
        _packed(hi=True),
        _packed(rd={3: b""}),
        _packed(rd=[3]),  # not id/reading pairs
        _packed(rd=[1, encode_reading(_reading(), 0, 9)]),  # outside lo..hi
        _packed(rd=[7, encode_reading(_reading(), 0, 9)]),
        _packed(rd=[4, encode_reading(_reading(), 0, 9), 3, encode_reading(_reading(), 0, 9)]),  # order
        _packed(rd=[3, encode_reading(_reading(), 0, 9), 3, encode_reading(_reading(), 0, 9)]),  # twice
        _packed(rd=[3, "a reading"]),
        _packed(rd=[3, b"\x93\x01"]),  # an entry that is not a reading
        _packed(rd=[3.0, encode_reading(_reading(), 0, 9)]),
        _packed(rd=[3, encode_reading(_reading(), 0, 8)]),  # of another epoch than the payload
        _packed(rd=[3, encode_reading(_reading(), 8, 9)]),  # newer than the payload's world version
    ],
)
def test_a_malformed_bulk_payload_is_refused_as_a_whole(payload):
    with pytest.raises(MessageError):
        decode_readings(payload)


def test_the_versions_of_a_run_decode_and_a_malformed_answer_is_refused():
    sv = decode_sense_versions(encode_sense_versions(9, 2, 6, [3, 4, 5, 0]))
    assert (sv.epoch, sv.lo, sv.hi, sv.versions) == (9, 2, 6, {3: 4, 5: 0})
    for bad in ([1, 4], [7, 4], [3, -1], [3, 1.0], [3], [True, 1]):
        with pytest.raises(MessageError):
            decode_sense_versions(encode_sense_versions(9, 2, 6, bad))  # type: ignore[arg-type]
    with pytest.raises(MessageError):
        decode_sense_versions(encode_sense_versions(9, 6, 2, []))


def _upd(version: int, epoch: int = 7, reading: SensorReading | None = None) -> ReadingUpdate:
    return ReadingUpdate(_reading(version) if reading is None else reading, version, epoch)


def test_a_check_of_versions_finds_the_robots_whose_last_push_was_lost_whatever_the_order():
    """ReadingBook.behind: the world's versions of a run against what each robot holds, with the
    answer and the pushes racing each other (docs/transport.md, "A robot that missed a push")."""
    book = ReadingBook()
    for rid in range(5):  # robot 5's first reading is not known yet
        book.answer(rid, _upd(5))
    book.answer(4, ReadingUpdate(None, 5, 7))  # removed
    assert book.behind(7, {r: 5 for r in range(4)}, range(6)) == set()  # all as the world has them
    # robot 0's push of version 6 was lost, and it was its last change: only a check finds it
    assert book.behind(7, {0: 6, 1: 5, 2: 5, 3: 5}, range(6)) == {0}
    # the answer was made before a push that came first: the robot is ahead of it, not behind
    assert book.push(1, _upd(8)).name == "CHANGED"
    assert book.behind(7, {0: 6, 1: 7, 2: 5, 3: 5}, range(6)) == {0}
    # another epoch (the world restarted, its versions begin again lower), or removed by the world
    assert book.behind(8, {0: 1, 1: 1, 2: 1, 3: 1}, [1, 2]) == {1, 2}
    assert book.behind(7, {0: 5, 1: 8, 3: 5}, range(6)) == {2}  # 4 is removed already; 5 not held yet
    book.answer(5, _upd(5))
    assert book.behind(7, {0: 5, 1: 8, 2: 5, 3: 5}, range(6)) == {5}
    # a robot being asked about already is settled by that question: a check does not ask again
    book.asking.add(0)
    assert book.behind(7, {0: 9, 1: 8, 2: 5, 3: 5, 5: 5}, range(6)) == set()
    # what the question brings: the world's answer, and a push held while asking only if newer
    assert book.push(0, _upd(9)).name == "NOTHING"
    assert book.answer(0, _upd(9), checking=True).name == "CHANGED"
    assert book.settle(0).name == "NOTHING" and book.version[0] == 9
    assert book.behind(7, {0: 9, 1: 8, 2: 5, 3: 5, 5: 5}, range(6)) == set()


def test_a_lost_last_push_is_asked_for_at_the_next_check_of_versions():
    async def main() -> None:
        hub = _FakeHub()
        keys = Keys("t")
        sensors = BulkWorldSensors(hub, keys, [0, 1, 2], timeout=5.0)  # type: ignore[arg-type]
        sensors.check_every = 0.01
        changes: list[set[int]] = []
        sensors.bind(changes.append)
        first = {0: _reading(1), 1: _reading(0, 2), 2: _reading(1)}
        hub.answers = [[_answer(7, 5, 0, 2, first)]]
        await sensors.wait_ready()
        # the world changed robot 1 at version 6 and its push never came; the check says so
        hub.answers = [[encode_sense_versions(7, 0, 2, [0, 5, 1, 6, 2, 5])]]
        hub.answers.append([_answer(7, 6, 0, 2, {**first, 1: _reading(0)})])
        await _until(lambda: changes == [{1}])
        assert hub.queries[1:3] == [keys.sense_versions(0, 2), keys.sense_bulk(0, 2)]
        assert sensors.readings()[1] == _reading(0) and sensors.versions[1] == 6
        assert sensors.found_behind == 1
        sensors.close()

        one = WorldServiceSensors(hub, keys, 4, timeout=5.0)  # type: ignore[arg-type]
        one.check_every = 0.01
        hub.queries.clear()
        hub.answers = [[encode_reading(_reading(3), 5, 7)], [encode_sense_versions(7, 4, 4, [4, 8])]]
        hub.answers.append([encode_reading(_reading(3, 5), 8, 7)])
        await one.wait_ready()
        await _until(lambda: one.version == 8)
        assert hub.queries == [keys.sense(4), keys.sense_versions(4, 4), keys.sense(4)]
        assert one.reading(0) == _reading(3, 5)
        one.close()

    asyncio.run(main())


def test_the_world_puts_what_it_pushes_with_blocking_congestion_control():
    """Zenoh's default, DROP, lost the same pushes to every process under load (docs/transport.md)."""

    class Puts:
        def __init__(self) -> None:
            self.session = self
            self.puts: list[tuple[str, object]] = []

        def put(self, key: str, payload: bytes, **kw: object) -> None:
            self.puts.append((key, kw.get("congestion_control")))

    hub = Puts()
    service = WorldService(load_scenario(SCENARIO), hub, Keys("t"))  # type: ignore[arg-type]
    service._spans.add((0, 88))
    service.admin("door", {"name": "upper", "closed": True})
    service.push_all()
    keys = Keys("t")
    put = {k for k, _cc in hub.puts}
    assert {keys.sense(0), keys.sense_bulk(0, 88), keys.events, keys.mission} <= put
    assert all(cc == zenoh.CongestionControl.BLOCK for _k, cc in hub.puts)


def test_runs_of_ids_and_their_keys():
    assert id_spans([5, 0, 1, 2, 9, 7, 8, 2]) == [(0, 2), (5, 5), (7, 9)]
    k = Keys("t")
    assert id_span(k.sense_bulk(7, 7)) == (7, 7) and id_span(k.sense_bulk(0, 99)) == (0, 99)
    for bad in (k.sense_bulk_all, k.sense_bulk(5, 4), k.sense(3), "x/1-", "x/-1"):
        with pytest.raises(ValueError):
            id_span(bad)
    with pytest.raises(ValueError):
        batch_range(k.batch(7, 7))  # a batch still needs two robots


# --- the rules, on a fake hub ----------------------------------------------------------------------------


class _FakeHub:
    """What the sensors use of a Hub; each query takes the next of `answers` (a list of payloads)."""

    def __init__(self) -> None:
        self.handlers: dict[str, Callable[[bytes], None]] = {}
        self.answers: list[list[bytes]] = []
        self.queries: list[str] = []
        self.gate: asyncio.Event | None = None  # set: queries wait for it

    def subscribe(self, key: str, handler: Callable[[bytes], None]) -> None:
        self.handlers[key] = handler

    def unsubscribe(self, key: str, handler: Callable[[bytes], None]) -> None:
        del self.handlers[key]

    def subscribe_alive(self, key: str, handler: Callable[[tuple[str, bool]], None]) -> None:
        self.token = handler

    def unsubscribe_alive(self, key: str, handler: Callable[[tuple[str, bool]], None]) -> None:
        pass

    async def get(self, key: str, payload: bytes | None = None, *, timeout: float) -> list:
        self.queries.append(key)
        if self.gate is not None:
            await self.gate.wait()
        await asyncio.sleep(0)
        return [(key, True, p) for p in (self.answers.pop(0) if self.answers else [])]

    async def wait_token(self, key: str) -> None:
        return None


def _answer(epoch: int, version: int, lo: int, hi: int, entries: dict[int, SensorReading | None]) -> bytes:
    flat: list[int | bytes] = []
    for rid, reading in sorted(entries.items()):
        flat += (rid, encode_reading(reading, version, epoch))
    return encode_readings(epoch, version, lo, hi, flat)


def test_robots_in_doubt_are_asked_about_together_until_the_world_answers():
    async def main() -> None:
        hub = _FakeHub()
        keys = Keys("t")
        sensors = BulkWorldSensors(hub, keys, [0, 1, 2, 3, 9], timeout=5.0)  # type: ignore[arg-type]
        changes: list[set[int]] = []
        sensors.bind(changes.append)
        first = {0: _reading(1), 1: _reading(0, 2), 2: _reading(1)}
        hub.answers = [[_answer(7, 5, 0, 1, {0: first[0], 1: first[1]}), _answer(7, 5, 2, 3, {2: first[2]})]]
        hub.answers.append([_answer(7, 5, 9, 9, {})])  # two chunks for 0-3, one for 9-9
        await sensors.wait_ready()
        assert sorted(hub.queries) == [keys.sense_bulk(0, 3), keys.sense_bulk(9, 9)]
        assert dict(sensors.readings()) == {**first, 3: None, 9: None} and sensors.versions[3] == 5

        push = hub.handlers[keys.sense_bulk(0, 3)]
        hub.gate = asyncio.Event()
        push(_answer(8, 5, 0, 3, {0: None, 1: None}))  # another epoch: not trusted, both asked about
        push(_answer(7, 6, 0, 3, {1: _reading(0), 2: _reading()}))  # 1 waits for the answer; 2 is taken
        assert sensors.readings()[2] == _reading() and changes == [{2}]
        hub.answers = [[], [_answer(7, 5, 0, 3, first)]]  # no answer at first: asked again
        hub.gate.set()
        await _until(lambda: sensors._asking is None)
        assert hub.queries[2:] == [keys.sense_bulk(0, 3)] * 2
        assert sensors.readings()[0] == first[0] and sensors.versions[0] == 5
        assert sensors.readings()[1] == _reading(0) and sensors.versions[1] == 6  # the push that waited
        assert changes == [{2}, {1}]

        hub.answers = [[_answer(11, 0, 0, 3, first)], [_answer(11, 0, 9, 9, {})]]  # a restarted world
        hub.token(("w", False))
        hub.token(("w", True))
        await _until(lambda: sensors._asking is None)
        assert {sensors.book.epoch[r] for r in [0, 1, 2, 3, 9]} == {11} and len(hub.queries) == 6
        assert dict(sensors.readings()) == {**first, 3: None, 9: None}
        sensors.close()
        assert hub.handlers == {}

    asyncio.run(main())


def test_a_world_whose_token_is_up_before_its_queryables_is_asked_until_it_answers():
    """Its first queries end empty at once, more of them than one question's attempts: the robot
    keeps asking (after a pause each time) and does not wait for a push that a still world never
    sends. Seen in CI: the binding gave up after its timeout."""

    async def main() -> None:
        hub = _FakeHub()
        keys = Keys("t")
        sensors = BulkWorldSensors(hub, keys, [0, 1], timeout=5.0)  # type: ignore[arg-type]
        first = {0: _reading(1), 1: _reading(0)}
        hub.answers = [[]] * 7 + [[_answer(7, 5, 0, 1, first)]]
        await sensors.wait_ready()
        assert dict(sensors.readings()) == first and len(hub.queries) == 8
        sensors.close()

    asyncio.run(main())


# --- over Zenoh -------------------------------------------------------------------------------------------


@contextlib.contextmanager
def _world(
    ep: str, keys: Keys, loop: asyncio.AbstractEventLoop, state: Path | None = None
) -> Iterator[WorldService]:
    """The world service as `swarmpath world` runs it (sim_world/service.py serve), on a session here."""
    scenario = load_scenario(SCENARIO)
    journal = Journal(state / "world.journal", scenario.name) if state is not None else None
    with zenoh.open(make_config("client", connect=[ep])) as session:
        hub = Hub(session, loop)
        service = WorldService(scenario, hub, keys, journal)
        service.declare()
        token = session.liveliness().declare_token(keys.world_alive)
        if service.ops or service.started:
            service.push_all()
        try:
            yield service
        finally:
            token.undeclare()  # type: ignore[no-untyped-call]  # zenoh's stubs leave it untyped
            hub.close()
            if journal is not None:
                journal.close()


class _Counted(Hub):
    """A Hub that counts the queries it makes."""

    queries = 0

    async def get(self, selector: str, payload: bytes | None = None, *, timeout: float = 5.0) -> list:
        self.queries += 1
        return await super().get(selector, payload, timeout=timeout)


async def _until(cond: Callable[[], bool], timeout: float = 10.0) -> None:
    async with asyncio.timeout(timeout):
        while not cond():
            await asyncio.sleep(0.01)


def _run(main: Callable[[str, asyncio.AbstractEventLoop], Awaitable[None]]) -> None:
    """main(endpoint, loop) beside a router on a free loopback port."""
    ep = f"tcp/127.0.0.1:{free_port()}"

    async def with_router() -> None:
        with zenoh.open(make_config("router", listen=[ep])):
            await main(ep, asyncio.get_running_loop())

    asyncio.run(with_router())


def _expected(service: WorldService, ids: list[int]) -> dict[int, SensorReading | None]:
    readings = service.world.sense_all()
    return {rid: readings.get(rid) for rid in ids}


IDS = [*range(41), *range(42, 89), 200]  # two runs and a robot the world does not have: three runs


@pytest.mark.zenoh
def test_a_packed_process_learns_every_first_reading_in_one_query_per_run_and_follows_changes():
    keys = Keys("bulk1")

    async def main(ep: str, loop: asyncio.AbstractEventLoop) -> None:
        with _world(ep, keys, loop) as service, zenoh.open(make_config("client", connect=[ep])) as session:
            hub = _Counted(session, loop)
            # The world declares its token after its queryables: once this session sees the token,
            # the router routes queries to them. A query before that goes unanswered and is asked
            # again (ask_world), which is right, but not the one query per run this test counts.
            async with asyncio.timeout(10.0):
                await hub.wait_token(keys.world_alive)
            sensors = BulkWorldSensors(hub, keys, IDS, timeout=60.0)
            sensors.check_every = None  # this test counts the queries of pushes alone
            changes: list[set[int]] = []
            sensors.bind(changes.append)
            await sensors.wait_ready()
            assert hub.queries == 3 and sensors.bad == 0
            assert dict(sensors.readings()) == _expected(service, IDS)
            assert sensors.readings()[200] is None  # not in the world
            assert all(sensors.versions[r] == service.sense_version[r] for r in IDS if r != 200)

            before = dict(service.sense_version)
            service.admin("door", {"name": "upper", "closed": True})
            moved = {r for r in IDS if r in before and service.sense_version[r] != before[r]}
            assert moved  # the door changed some readings
            await _until(lambda: set().union(*changes) >= moved)
            assert set().union(*changes) == moved and len(changes) <= 2  # one push per run with changes
            assert dict(sensors.readings()) == _expected(service, IDS)

            service.admin("remove", {"id": 5})
            await _until(lambda: sensors.readings()[5] is None)
            assert 5 in changes[-1] and dict(sensors.readings()) == _expected(service, IDS)
            assert hub.queries == 3  # pushes alone: nothing needed asking
            sensors.close()
            hub.close()

    _run(main)


@pytest.mark.zenoh
def test_a_forged_bulk_push_is_not_trusted():
    keys = Keys("bulk2")

    async def main(ep: str, loop: asyncio.AbstractEventLoop) -> None:
        with (
            _world(ep, keys, loop) as service,
            zenoh.open(make_config("client", connect=[ep])) as session,
            zenoh.open(make_config("client", connect=[ep])) as forger,
        ):
            hub = _Counted(session, loop)
            ids = list(range(10, 30))
            sensors = BulkWorldSensors(hub, keys, ids, timeout=60.0)
            sensors.check_every = None  # this test counts the questions that forged pushes make
            changes: list[set[int]] = []
            sensors.bind(changes.append)
            await sensors.wait_ready()
            truth = _expected(service, ids)
            v = sensors.versions[12]
            epoch = service.epoch
            asked = hub.queries
            for forged_epoch, forged_version in (
                (epoch + 1, v),
                (epoch + 1, v + 1),
                (epoch, v + MAX_AHEAD + 1),
            ):
                flat: list[int | bytes] = [12, encode_reading(None, forged_version, forged_epoch)]
                forger.put(
                    keys.sense_bulk(10, 29), encode_readings(forged_epoch, forged_version, 10, 29, flat)
                )
                asked += 1
                await _until(lambda n=asked: hub.queries == n and sensors._asking is None)
                assert dict(sensors.readings()) == truth and sensors.versions[12] == v and changes == []
            forger.put(keys.sense_bulk(10, 29), b"garbage")  # counted, not taken, nothing asked
            forger.put(keys.sense_bulk(12, 12), encode_readings(epoch, v, 12, 12, []))  # not a key it watches
            flat = [12, encode_reading(None, v + 1, epoch)]
            forger.put(
                keys.sense_bulk(10, 29), encode_readings(epoch, v + 1, 10, 20, flat)
            )  # not the key's run
            await _until(lambda: sensors.bad == 2)
            assert dict(sensors.readings()) == truth and hub.queries == asked
            sensors.close()
            hub.close()

    _run(main)


@pytest.mark.zenoh
def test_a_push_that_never_reaches_a_packed_process_is_repaired_by_the_check_of_versions():
    keys = Keys("bulk4")

    async def main(ep: str, loop: asyncio.AbstractEventLoop) -> None:
        with _world(ep, keys, loop) as service, zenoh.open(make_config("client", connect=[ep])) as session:
            hub = Hub(session, loop)
            sensors = BulkWorldSensors(hub, keys, IDS, timeout=60.0)
            sensors.check_every = 0.1
            await sensors.wait_ready()
            spans = set(service._spans)
            service._spans.clear()  # its pushes go nowhere now, as a lost one did
            service.admin("door", {"name": "upper", "closed": True})
            await _until(lambda: dict(sensors.readings()) == _expected(service, IDS))
            assert sensors.found_behind > 0
            assert service._spans and service._spans <= spans  # the runs behind were asked about again
            sensors.close()
            hub.close()

    _run(main)


@pytest.mark.zenoh
def test_a_packed_process_follows_a_restarted_world(tmp_path):
    keys = Keys("bulk3")

    async def main(ep: str, loop: asyncio.AbstractEventLoop) -> None:
        with zenoh.open(make_config("client", connect=[ep])) as session:
            hub = Hub(session, loop)
            sensors = BulkWorldSensors(hub, keys, IDS, timeout=60.0)
            with _world(ep, keys, loop, state=tmp_path) as first:
                await sensors.wait_ready()
                first.admin("door", {"name": "upper", "closed": True})
                await _until(lambda: dict(sensors.readings()) == _expected(first, IDS))
                old_epoch = first.epoch
            with _world(ep, keys, loop, state=tmp_path) as second:  # the same world, a new epoch
                assert second.epoch != old_epoch
                # each run of robots hears the new world on its own: wait for all of them
                await _until(
                    lambda: (
                        all(sensors.book.epoch[r] == second.epoch for r in IDS)
                        and dict(sensors.readings()) == _expected(second, IDS)
                    )
                )
                second.admin("remove", {"id": 7})  # the new world pushes to this process too
                # robot 7's neighbours change with it, and some are in another run
                await _until(lambda: dict(sensors.readings()) == _expected(second, IDS))
                assert sensors.readings()[7] is None
                assert sensors.versions[7] == second.world.version
            sensors.close()
            hub.close()

    _run(main)
