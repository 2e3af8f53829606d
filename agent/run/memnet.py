"""An in-memory network for the asyncio agents: the same Agent code as over Zenoh, without sockets.

MemoryBus delivers published states to the robots watching the sender, through the event loop
(call_soon, or call_later with a delay), with optional loss; liveliness is a robot's transport being
open. Used by the tests to exercise agent + synchronizer + node quickly and deterministically.
"""

from __future__ import annotations

import asyncio
from collections import defaultdict
from collections.abc import Callable, Iterable

from agent.interfaces import AliveHandler, ControlHandler, StateHandler
from agent.run.loss import MessageLoss


class MemoryBus:
    def __init__(self, *, delay: float = 0.0, loss: float = 0.0, seed: int = 0) -> None:
        self.delay = delay  # [s] per delivery
        self.loss = MessageLoss(loss, seed)  # each delivery is lost independently
        self.reports: dict[int, bytes] = {}  # latest report payload per robot
        self.on_report: Callable[[int, bytes], None] | None = None
        self._open: dict[int, MemoryTransport] = {}
        self._watchers: dict[int, set[MemoryTransport]] = defaultdict(set)
        self.delivered = 0

    def transport(self, rid: int) -> MemoryTransport:
        t = MemoryTransport(self, rid)
        self._open[rid] = t
        for w in list(self._watchers[rid]):
            w._alive(rid, True)
        return t

    def alive(self) -> set[int]:
        """Robots whose transport is open (their 'liveliness token')."""
        return set(self._open)

    def inject(self, rid: int, payload: bytes) -> None:
        """Publish a payload on robot rid's state key as if rid had sent it (garbage tests)."""
        self._deliver(rid, payload)

    def control(self, rid: int, payload: bytes) -> None:
        t = self._open.get(rid)
        if t is not None and t._on_control is not None:
            t._on_control(payload)

    def _deliver(self, sender: int, payload: bytes) -> None:
        loop = asyncio.get_running_loop()
        for w in list(self._watchers[sender]):
            if self.loss.lost():
                continue
            self.delivered += 1
            if self.delay:
                loop.call_later(self.delay, w._state, sender, payload)
            else:
                loop.call_soon(w._state, sender, payload)

    def _close(self, t: MemoryTransport) -> None:
        if self._open.get(t.id) is t:
            del self._open[t.id]
            for w in list(self._watchers[t.id]):
                w._alive(t.id, False)


class MemoryTransport:
    def __init__(self, bus: MemoryBus, rid: int) -> None:
        self.bus = bus
        self.id = rid
        self._watched: set[int] = set()
        self._on_states: StateHandler | None = None
        self._on_alive: AliveHandler | None = None
        self._on_control: ControlHandler | None = None
        self.closed = False

    def bind(self, on_states: StateHandler, on_alive: AliveHandler, on_control: ControlHandler) -> None:
        self._on_states, self._on_alive, self._on_control = on_states, on_alive, on_control

    def set_neighbors(self, ids: Iterable[int]) -> None:
        want = set(ids)
        for j in self._watched - want:
            self.bus._watchers[j].discard(self)
        loop = asyncio.get_running_loop()
        for j in want - self._watched:
            self.bus._watchers[j].add(self)
            if j in self.bus._open:  # like a liveliness subscriber with history
                loop.call_soon(self._alive, j, True)
        self._watched = want

    def publish_state(self, payload: bytes) -> None:
        if not self.closed:
            self.bus._deliver(self.id, payload)

    def publish_report(self, payload: bytes) -> None:
        self.bus.reports[self.id] = payload
        if self.bus.on_report is not None:
            self.bus.on_report(self.id, payload)

    def expect(self, ids: Iterable[int]) -> None:
        pass

    def poll(self) -> bool:
        return False

    def refused(self) -> None:
        return None  # nothing travels but the robots' own messages

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.set_neighbors(())
            self.bus._close(self)

    def _state(self, sender: int, payload: bytes) -> None:
        if not self.closed and sender in self._watched and self._on_states is not None:
            self._on_states([(sender, payload)])

    def _alive(self, rid: int, alive: bool) -> None:
        if not self.closed and rid in self._watched and self._on_alive is not None:
            self._on_alive(rid, alive)
