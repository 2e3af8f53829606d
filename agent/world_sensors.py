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
        self.key = keys.sense(rid)
        self.timeout = timeout  # [s] how long wait_ready keeps asking a world that does not answer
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
        loop = asyncio.get_running_loop()
        give_up = loop.time() + self.timeout
        while not self._known.is_set():
            replies = await self.hub.get(self.key, timeout=min(15.0, self.timeout))
            for _key, ok, payload in replies:
                if ok:
                    self._on_payload(payload)
            if self._known.is_set():
                break
            if loop.time() > give_up:
                raise TimeoutError(f"no reading on {self.key} from the world service")
            await asyncio.sleep(0.2)  # the world service is not up yet: ask again

    def reading(self, round_no: int) -> SensorReading | None:
        return None if self._removed else self._reading

    def close(self) -> None:
        self.hub.unsubscribe(self.key, self._on_payload)
