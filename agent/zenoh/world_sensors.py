"""Sensing from the world service over Zenoh: one query at start, then its pushes.

WorldServiceSensors (agent.interfaces.Sensors) serves one robot on world/sense/<id>; BulkWorldSensors
serves every robot of a packed process on world/sense_bulk/<lo>-<hi>, one query per run of
consecutive ids and the world's pushes of the changed readings of that run in one sample. Both take
what comes by the same rules, one robot at a time (ReadingBook):

Every reading carries (epoch, version): the epoch names one start of the world service, the version
counts that world's changes. A push is taken as it comes only when it is of the epoch this robot
holds and a little ahead of its version; any other push (another epoch: the world restarted, or a
stale or forged one; a version that went back, or one further ahead than a world changes between two
readings) is not trusted, and the robot asks the world instead and takes its answer, whatever its
epoch and version. So a restarted world is followed at once, and a forged push holds a robot only
until the world's next push to it (docs/protocol.md, "Readings and restarts").

A push can also be lost on the way (the world puts them with CongestionControl.BLOCK, but a link closed
and opened again loses what was in flight), and a lost push is not followed by another if it was the
robot's last change. So every CHECK_EVERY seconds the agent asks world/sense_versions/<lo>-<hi> the
version of each of its robots' readings, a few bytes a robot, and asks the world for those it holds
older than that (ReadingBook.behind).
"""

from __future__ import annotations

import asyncio
import bisect
import contextlib
import random
from collections.abc import Callable, Collection, Iterable, Mapping, Sequence
from enum import Enum

import zenoh

from agent.core.types import SensorReading
from agent.protocol.keys import Keys, id_spans
from agent.protocol.messages import (
    MessageError,
    ReadingUpdate,
    decode_reading,
    decode_readings,
    decode_sense_versions,
)
from agent.zenoh.hub import Hub

MAX_AHEAD = 1 << 16  # versions a push may be ahead of the held one and still be taken without asking
ASK_TIMEOUT = 5.0  # [s] one question about a push that was not trusted
FIRST_TIMEOUT = 15.0  # [s] at most, one query for the first readings
RETRY_PAUSE = 0.2  # [s] before asking again for first readings the world has not given yet
CHECK_EVERY = 3.0  # [s] between two checks of the held readings' versions against the world's


class Verdict(Enum):
    NOTHING = 0  # nothing new (a repeat, an answer that says what is held, a push held while asking)
    FIRST = 1  # the robot's first reading
    CHANGED = 2  # a newer reading
    ASK = 3  # not trusted: ask the world


class ReadingBook:
    """Per robot, the reading held and its (epoch, version), and what a push or an answer does to it
    (docs/protocol.md, "Readings and restarts"). Pure: the caller does the asking."""

    def __init__(self) -> None:
        self.epoch: dict[int, int] = {}
        self.version: dict[int, int] = {}  # only robots whose first reading is known
        self.reading: dict[int, SensorReading | None] = {}  # None: removed from the world
        self.asking: set[int] = set()  # robots the world is being asked about: their pushes wait
        self._held: dict[int, ReadingUpdate] = {}  # the latest push that came while asking

    def push(self, rid: int, upd: ReadingUpdate) -> Verdict:
        if rid in self.asking:
            self._held[rid] = upd
            return Verdict.NOTHING
        if rid not in self.version or self._expected(rid, upd):
            return self._take(rid, upd)
        if upd.epoch == self.epoch[rid] and upd.version == self.version[rid]:
            return Verdict.NOTHING  # a repeat
        return Verdict.ASK

    def answer(self, rid: int, upd: ReadingUpdate, *, checking: bool = False) -> Verdict:
        """The world's own answer. At start it is taken unless a push of its epoch, not older,
        overtook it; when `checking` a push it did not trust, it is taken whatever it says."""
        version = self.version.get(rid)
        if version is not None and upd.epoch == self.epoch[rid]:
            if upd.version < version and not checking:
                return Verdict.NOTHING
            if upd.version == version and upd.reading == self.reading[rid]:
                return Verdict.NOTHING  # what it holds already
        return self._take(rid, upd)

    def settle(self, rid: int) -> Verdict:
        """The question about rid is answered (or went unanswered): a push that came meanwhile is
        taken if it is newer than the answer; anything else the answer settled."""
        self.asking.discard(rid)
        held = self._held.pop(rid, None)
        if held is not None and rid in self.version and self._expected(rid, held):
            return self._take(rid, held)
        return Verdict.NOTHING

    def behind(self, epoch: int, versions: Mapping[int, int], ids: Iterable[int]) -> set[int]:
        """The robots of `ids` (all of a run the world told the versions of) whose held reading is
        older than the world's: of another epoch, of a lower version, or held while the world has
        none (it removed the robot). A robot held newer than the world said is not: the answer was
        made before a push that came first. Robots being asked about, or without a first reading, are
        not either: their question settles them."""
        out = set()
        for rid in ids:
            held = self.version.get(rid)
            if held is None or rid in self.asking:
                continue
            world = versions.get(rid)
            if world is None:
                stale = self.reading[rid] is not None
            else:
                stale = epoch != self.epoch[rid] or world > held
            if stale:
                out.add(rid)
        return out

    def _expected(self, rid: int, upd: ReadingUpdate) -> bool:
        """A push of the held epoch, ahead of the held version by at most MAX_AHEAD."""
        version = self.version[rid]
        return upd.epoch == self.epoch[rid] and version < upd.version <= version + MAX_AHEAD

    def _take(self, rid: int, upd: ReadingUpdate) -> Verdict:
        first = rid not in self.version
        self.epoch[rid], self.version[rid], self.reading[rid] = upd.epoch, upd.version, upd.reading
        return Verdict.FIRST if first else Verdict.CHANGED


class _WorldSensing:
    """What both bindings do: the book, the questions to the world, the world's token, readiness.
    A subclass says how the world is asked (_query) and what it tells of changes (_taken)."""

    def __init__(self, hub: Hub, keys: Keys, ids: Iterable[int], timeout: float) -> None:
        self.hub = hub
        self.keys = keys
        self.timeout = timeout  # [s] how long wait_ready waits for a world that does not answer
        self.bad = 0  # payloads that did not decode
        self.book = ReadingBook()
        self._unknown = set(ids)  # robots whose first reading is not known yet
        self._known = asyncio.Event()
        self._doubt: set[int] = set()  # robots to ask the world about, at the next question
        self._asking: asyncio.Task[None] | None = None  # the questions about pushes not trusted
        self._world_gone = False  # its token vanished: pushes may have been lost until it is back
        self._checking: asyncio.Task[None] | None = None  # the checks of versions, once ready
        self.check_every: float | None = CHECK_EVERY  # [s]; None: no checks (a test counting queries)
        self.found_behind = 0  # robots a check found holding a reading older than the world's
        hub.subscribe_alive(keys.world_alive, self._on_world_token)

    async def _query(
        self, ids: Collection[int], query_timeout: float, attempts: int
    ) -> list[tuple[int, ReadingUpdate]]:
        """The world's answers about (at least) these robots; empty if it did not answer."""
        raise NotImplementedError

    def _taken(self, changed: set[int]) -> None:
        """Readings were taken; `changed` are those of robots whose first reading was known before."""

    def _runs(self) -> list[tuple[int, int]]:
        """The runs lo..hi of ids whose versions a check asks for, each all of this sensing's."""
        raise NotImplementedError

    async def _check_versions(self, every: float) -> None:
        """Every `every` seconds (the first after a random part more, so that processes started
        together ask apart): the versions of every run, and a question about the robots behind."""
        await asyncio.sleep(every * random.uniform(1.0, 2.0))
        while True:
            runs = self._runs()
            try:
                answers = await asyncio.gather(
                    *(
                        ask_world(self.hub, self.keys, self.keys.sense_versions(lo, hi), ASK_TIMEOUT, 1)
                        for lo, hi in runs
                    )
                )
            except zenoh.ZError:  # the session is closing: the task is cancelled next
                answers = [[] for _run in runs]
            for (lo, hi), payloads in zip(runs, answers, strict=True):
                for payload in payloads:
                    try:
                        sv = decode_sense_versions(payload)
                    except MessageError:
                        self.bad += 1
                        continue
                    if (sv.lo, sv.hi) != (lo, hi):
                        self.bad += 1
                        continue
                    behind = self.book.behind(sv.epoch, sv.versions, range(lo, hi + 1))
                    self.found_behind += len(behind)
                    self._ask(behind)
            await asyncio.sleep(every)

    def _apply(self, verdicts: Iterable[tuple[int, Verdict]]) -> None:
        changed: set[int] = set()
        doubt: set[int] = set()
        taken = False
        for rid, verdict in verdicts:
            if verdict is Verdict.CHANGED:
                changed.add(rid)
            elif verdict is Verdict.FIRST:
                self._unknown.discard(rid)
            elif verdict is Verdict.ASK:
                doubt.add(rid)
            taken = taken or verdict is Verdict.CHANGED or verdict is Verdict.FIRST
        if not self._unknown:
            self._known.set()
        if doubt:
            self._ask(doubt)
        if taken:
            self._taken(changed)

    def _pushed(self, entries: Iterable[tuple[int, ReadingUpdate]]) -> None:
        book = self.book
        self._apply((rid, book.push(rid, upd)) for rid, upd in entries)

    def _on_world_token(self, ev: tuple[str, bool]) -> None:
        """The world's token came back (the world or the router restarted): a push sent while this
        process's subscriptions were not yet routed again is lost, so ask."""
        present = ev[1]
        if not present:
            self._world_gone = True
        elif self._world_gone:
            self._world_gone = False
            self._ask(self.book.version.keys())

    def _ask(self, ids: Iterable[int]) -> None:
        """Ask the world about these robots (those with a first reading), one question at a time."""
        fresh = {rid for rid in ids if rid in self.book.version} - self.book.asking
        if not fresh:
            return
        self.book.asking |= fresh
        self._doubt |= fresh
        if self._asking is None:
            self._asking = asyncio.get_running_loop().create_task(self._ask_while_in_doubt())

    async def _ask_while_in_doubt(self) -> None:
        """Ask until every robot in doubt is answered. One the world left unanswered while its token
        is up is asked again after a pause: a world whose token came back before its queryables'
        routes answers nothing at first, and a process in bulk hears its pushes only once asked."""
        book = self.book
        try:
            again: set[int] = set()
            while self._doubt or again:
                if again:
                    await asyncio.sleep(RETRY_PAUSE)
                doubt, self._doubt = self._doubt | again, set()
                try:
                    answers = await self._query(doubt, ASK_TIMEOUT, attempts=1)
                except BaseException:  # closed, or a failure: no push may wait for this question
                    book.asking.clear()
                    self._doubt.clear()
                    raise
                answered = {rid for rid, _upd in answers if rid in doubt}
                self._apply(
                    (rid, book.answer(rid, upd, checking=True)) for rid, upd in answers if rid in doubt
                )
                again = set() if self._world_gone else doubt - answered
                self._apply((rid, book.settle(rid)) for rid in doubt - again)
        finally:
            self._asking = None

    async def wait_ready(self) -> None:
        """Until every robot's first reading is known (answered, or pushed meanwhile); TimeoutError
        after `timeout` seconds. While any is unknown (nobody answered, or the answers left some out)
        the world is asked again after a pause."""
        book = self.book
        try:
            async with asyncio.timeout(self.timeout):
                while self._unknown:
                    unknown = set(self._unknown)
                    answers = await self._query(unknown, min(FIRST_TIMEOUT, self.timeout), attempts=3)
                    self._apply((rid, book.answer(rid, upd)) for rid, upd in answers if rid in unknown)
                    if self._unknown:
                        # Nobody answered (a world whose token is routed before its queryables
                        # answers nothing at first) or some were left out: ask again after a
                        # pause, taking a push that comes meanwhile.
                        with contextlib.suppress(TimeoutError):
                            async with asyncio.timeout(RETRY_PAUSE):
                                await self._known.wait()
        except TimeoutError:
            pass
        if self._unknown:
            raise TimeoutError(f"no reading of {len(self._unknown)} robots from the world service")
        if self._checking is None and self.check_every is not None:
            self._checking = asyncio.get_running_loop().create_task(self._check_versions(self.check_every))

    def close(self) -> None:
        self.hub.unsubscribe_alive(self.keys.world_alive, self._on_world_token)
        for task in (self._asking, self._checking):
            if task is not None:
                task.cancel()


class WorldServiceSensors(_WorldSensing):
    """One robot's sensing from the world service: one query at start, then the readings it pushes
    on world/sense/<id> on change."""

    def __init__(self, hub: Hub, keys: Keys, rid: int, *, timeout: float = 120.0) -> None:
        super().__init__(hub, keys, (rid,), timeout)
        self.rid = rid
        self.key = keys.sense(rid)
        self.version: int | None = None
        self.epoch: int | None = None
        self._on_change: Callable[[], None] | None = None
        hub.subscribe(self.key, self._on_push)

    def bind(self, on_change: Callable[[], None]) -> None:
        self._on_change = on_change

    def _decode(self, payloads: Iterable[bytes]) -> list[tuple[int, ReadingUpdate]]:
        out = []
        for payload in payloads:
            try:
                out.append((self.rid, decode_reading(payload)))
            except MessageError:
                self.bad += 1
        return out

    def _on_push(self, payload: bytes) -> None:
        self._pushed(self._decode((payload,)))

    async def _query(
        self, ids: Collection[int], query_timeout: float, attempts: int
    ) -> list[tuple[int, ReadingUpdate]]:
        return self._decode(await ask_world(self.hub, self.keys, self.key, query_timeout, attempts))

    def _runs(self) -> list[tuple[int, int]]:
        return [(self.rid, self.rid)]

    def _taken(self, changed: set[int]) -> None:
        self.epoch, self.version = self.book.epoch[self.rid], self.book.version[self.rid]
        if changed and self._on_change is not None:
            self._on_change()

    async def wait_ready(self) -> None:
        try:
            await super().wait_ready()
        except TimeoutError:
            raise TimeoutError(f"no reading on {self.key} from the world service") from None

    def reading(self, round_no: int) -> SensorReading | None:
        return self.book.reading.get(self.rid)

    def close(self) -> None:
        self.hub.unsubscribe(self.key, self._on_push)
        super().close()


class BulkWorldSensors(_WorldSensing):
    """The sensing of every robot of a packed process: per run of consecutive ids lo..hi, one query
    on world/sense_bulk/<lo>-<hi> at start and the world's pushes there of that run's changed
    readings, one sample per change."""

    def __init__(self, hub: Hub, keys: Keys, ids: Sequence[int], *, timeout: float = 120.0) -> None:
        super().__init__(hub, keys, ids, timeout)
        self.spans = id_spans(ids)
        self.versions: Mapping[int, int] = self.book.version  # per robot, the world version of its reading
        self._on_change: Callable[[set[int]], None] | None = None
        self._handlers = [(keys.sense_bulk(lo, hi), self._push_handler(lo, hi)) for lo, hi in self.spans]
        for key, handler in self._handlers:
            hub.subscribe(key, handler)

    def bind(self, on_change: Callable[[set[int]], None]) -> None:
        self._on_change = on_change

    def readings(self) -> Mapping[int, SensorReading | None]:
        """The current reading of every robot known (all of them once wait_ready returned); None:
        removed from the world."""
        return self.book.reading

    def _push_handler(self, lo: int, hi: int) -> Callable[[bytes], None]:
        def on_push(payload: bytes) -> None:
            try:
                r = decode_readings(payload)
            except MessageError:
                self.bad += 1
                return
            if (r.lo, r.hi) != (lo, hi):  # it speaks of other robots than the key it came on
                self.bad += 1
                return
            self._pushed(r.entries)

        return on_push

    async def _query(
        self, ids: Collection[int], query_timeout: float, attempts: int
    ) -> list[tuple[int, ReadingUpdate]]:
        """One query per run holding any of `ids`, at once. In an answer covering lo..hi, a robot of
        lo..hi without an entry is not in the world: removed, as of the answer's version."""
        los = [lo for lo, _hi in self.spans]
        spans = [self.spans[k] for k in sorted({bisect.bisect_right(los, rid) - 1 for rid in ids})]
        replies = await asyncio.gather(
            *(
                ask_world(self.hub, self.keys, self.keys.sense_bulk(lo, hi), query_timeout, attempts)
                for lo, hi in spans
            )
        )
        out: list[tuple[int, ReadingUpdate]] = []
        for (lo, hi), payloads in zip(spans, replies, strict=True):
            for payload in payloads:
                try:
                    r = decode_readings(payload)
                except MessageError:
                    self.bad += 1
                    continue
                if not lo <= r.lo <= r.hi <= hi:
                    self.bad += 1
                    continue
                out += r.entries
                present = {rid for rid, _ in r.entries}
                gone = ReadingUpdate(None, r.version, r.epoch)
                out += [(rid, gone) for rid in range(r.lo, r.hi + 1) if rid not in present]
        return out

    def _runs(self) -> list[tuple[int, int]]:
        return list(self.spans)

    def _taken(self, changed: set[int]) -> None:
        if changed and self._on_change is not None:
            self._on_change(changed)

    def close(self) -> None:
        for key, handler in self._handlers:
            self.hub.unsubscribe(key, handler)
        super().close()


async def ask_world(hub: Hub, keys: Keys, key: str, query_timeout: float, attempts: int = 3) -> list[bytes]:
    """The payloads the world service answers on `key` (empty if it never did). A world that is up
    answers the first query, as most do at start-up; while nobody answers, the next query waits for
    the world's liveliness token, declared once all its queryables are. The caller bounds the wait."""
    for k in range(attempts):
        answers = [payload for _key, ok, payload in await hub.get(key, timeout=query_timeout) if ok]
        if answers or k == attempts - 1:
            return answers
        await hub.wait_token(keys.world_alive)  # at once if the world is up: then a reply was lost
    return []
