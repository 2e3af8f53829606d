"""agent.interfaces.Sensors from the world service over Zenoh: one query at start, then its pushes."""

from __future__ import annotations

import asyncio
from collections.abc import Callable

from agent.core.types import SensorReading
from agent.hub import Hub
from agent.keys import Keys
from agent.messages import MessageError, decode_reading


class WorldServiceSensors:
    """Sensing from the world service: one query at start, then the readings it pushes on change."""

    def __init__(self, hub: Hub, keys: Keys, rid: int, *, timeout: float = 120.0) -> None:
        self.hub = hub
        self.keys = keys
        self.key = keys.sense(rid)
        self.timeout = timeout  # [s] how long wait_ready waits for a world that does not answer
        self.version: int | None = None
        self.bad = 0
        self._reading: SensorReading | None = None
        self._removed = False
        self._on_change: Callable[[], None] | None = None
        self._known = asyncio.Event()
        hub.subscribe(self.key, self._on_payload)

    def bind(self, on_change: Callable[[], None]) -> None:
        self._on_change = on_change

    def _on_payload(self, payload: bytes) -> None:
        try:
            upd = decode_reading(payload)
        except MessageError:
            self.bad += 1
            return
        if self.version is not None and upd.version < self.version:
            return  # an answer older than a push we already have
        first = self.version is None
        self.version = upd.version
        self._reading = upd.reading
        self._removed = upd.reading is None
        self._known.set()
        if not first and self._on_change is not None:
            self._on_change()

    async def wait_ready(self) -> None:
        """Until the first reading is known (answered, or pushed meanwhile); TimeoutError after
        `timeout` seconds."""
        try:
            async with asyncio.timeout(self.timeout):
                for payload in await ask_world(self.hub, self.keys, self.key, min(15.0, self.timeout)):
                    self._on_payload(payload)
                await self._known.wait()  # every reply lost: a push may still come
        except TimeoutError:
            pass
        if not self._known.is_set():
            raise TimeoutError(f"no reading on {self.key} from the world service")

    def reading(self, round_no: int) -> SensorReading | None:
        return None if self._removed else self._reading

    def close(self) -> None:
        self.hub.unsubscribe(self.key, self._on_payload)


async def ask_world(hub: Hub, keys: Keys, key: str, query_timeout: float, attempts: int = 3) -> list[bytes]:
    """The payloads the world service answers on `key` (empty if it never did). A world that is up
    answers the first query, as most do at start-up; while nobody answers, the next query waits for
    the world's liveliness token, declared once all its queryables are. The caller bounds the wait."""
    for _ in range(attempts):
        answers = [payload for _key, ok, payload in await hub.get(key, timeout=query_timeout) if ok]
        if answers:
            return answers
        await hub.wait_token(keys.world_alive)  # at once if the world is up: then a reply was lost
    return []
