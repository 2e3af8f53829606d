"""agent.interfaces.Sensors from the world service over Zenoh: one query at start, then its pushes.

Every reading carries (epoch, version): the epoch names one start of the world service, the version
counts that world's changes. A push is taken as it comes only when it is of the epoch this robot
holds and a little ahead of its version; any other push (another epoch: the world restarted, or a
stale or forged one; a version that went back, or one further ahead than a world changes between two
readings) is not trusted, and the robot asks the world instead and takes its answer, whatever its
epoch and version. So a restarted world is followed at once, and a forged push holds a robot only
until the world's next push to it (docs/protocol.md, "Readings and restarts").
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable

from agent.core.types import SensorReading
from agent.hub import Hub
from agent.keys import Keys
from agent.messages import MessageError, ReadingUpdate, decode_reading

MAX_AHEAD = 1 << 16  # versions a push may be ahead of the held one and still be taken without asking


class WorldServiceSensors:
    """Sensing from the world service: one query at start, then the readings it pushes on change."""

    def __init__(self, hub: Hub, keys: Keys, rid: int, *, timeout: float = 120.0) -> None:
        self.hub = hub
        self.keys = keys
        self.key = keys.sense(rid)
        self.timeout = timeout  # [s] how long wait_ready waits for a world that does not answer
        self.version: int | None = None
        self.epoch: int | None = None
        self.bad = 0
        self._reading: SensorReading | None = None
        self._removed = False
        self._on_change: Callable[[], None] | None = None
        self._known = asyncio.Event()
        self._asking: asyncio.Task[None] | None = None  # a query that checks a push it did not trust
        self._held: ReadingUpdate | None = None  # the latest push that came while asking
        self._world_gone = False  # its token vanished: pushes may have been lost until it is back
        hub.subscribe(self.key, self._on_push)
        hub.subscribe_alive(keys.world_alive, self._on_world_token)

    def bind(self, on_change: Callable[[], None]) -> None:
        self._on_change = on_change

    def _on_push(self, payload: bytes) -> None:
        try:
            upd = decode_reading(payload)
        except MessageError:
            self.bad += 1
            return
        if self._asking is not None:
            self._held = upd
            return
        if self.version is None or self._expected(upd):
            self._take(upd)
        elif not (upd.epoch == self.epoch and upd.version == self.version):  # a repeat: nothing new
            self._ask()

    def _on_world_token(self, ev: tuple[str, bool]) -> None:
        """The world's token came back (the world or the router restarted): a push sent while this
        robot's subscription was not yet routed again is lost, so ask."""
        present = ev[1]
        if not present:
            self._world_gone = True
        elif self._world_gone:
            self._world_gone = False
            self._ask()

    def _ask(self) -> None:
        if self._asking is None and self.version is not None:
            self._asking = asyncio.get_running_loop().create_task(self._ask_again())

    def _expected(self, upd: ReadingUpdate) -> bool:
        """A push of the held epoch, ahead of the held version by at most MAX_AHEAD."""
        assert self.version is not None
        return upd.epoch == self.epoch and self.version < upd.version <= self.version + MAX_AHEAD

    def _take(self, upd: ReadingUpdate) -> None:
        first = self.version is None
        self.epoch, self.version = upd.epoch, upd.version
        self._reading = upd.reading
        self._removed = upd.reading is None
        self._known.set()
        if not first and self._on_change is not None:
            self._on_change()

    def _on_answer(self, payload: bytes, *, checking: bool = False) -> None:
        """The world's own answer. At start it is taken unless a push of its epoch, not older,
        overtook it; when `checking` a push it did not trust, it is taken whatever it says."""
        try:
            upd = decode_reading(payload)
        except MessageError:
            self.bad += 1
            return
        if upd.epoch == self.epoch and self.version is not None:
            if upd.version < self.version and not checking:
                return
            if upd.version == self.version and upd.reading == self._held_reading():
                return  # what it holds already
        self._take(upd)

    def _held_reading(self) -> SensorReading | None:
        return None if self._removed else self._reading

    async def _ask_again(self) -> None:
        try:
            answers = await ask_world(self.hub, self.keys, self.key, 5.0, attempts=1)
        finally:
            self._asking = None
        for payload in answers:
            self._on_answer(payload, checking=True)
        held, self._held = self._held, None
        if held is not None and self.version is not None and self._expected(held):
            self._take(held)  # a push newer than the answer; anything else the answer settled

    async def wait_ready(self) -> None:
        """Until the first reading is known (answered, or pushed meanwhile); TimeoutError after
        `timeout` seconds."""
        try:
            async with asyncio.timeout(self.timeout):
                for payload in await ask_world(self.hub, self.keys, self.key, min(15.0, self.timeout)):
                    self._on_answer(payload)
                await self._known.wait()  # every reply lost: a push may still come
        except TimeoutError:
            pass
        if not self._known.is_set():
            raise TimeoutError(f"no reading on {self.key} from the world service")

    def reading(self, round_no: int) -> SensorReading | None:
        return self._held_reading()

    def close(self) -> None:
        self.hub.unsubscribe(self.key, self._on_push)
        self.hub.unsubscribe_alive(self.keys.world_alive, self._on_world_token)
        if self._asking is not None:
            self._asking.cancel()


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
