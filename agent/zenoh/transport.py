"""agent.interfaces.Transport over Zenoh: one robot's view of its process's StateBus."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable

import zenoh

from agent.interfaces import AliveHandler, ControlHandler, StateHandler
from agent.zenoh.hub import undeclare
from agent.zenoh.statebus import StateBus


class ZenohTransport:
    """An agent's network over Zenoh: its state out and its neighbours' states and alive keys in,
    through the process's StateBus."""

    def __init__(self, bus: StateBus, rid: int) -> None:
        self.bus = bus
        self.hub = bus.hub
        self.keys = bus.keys
        self.id = rid
        # declared once the neighbours are watched: "alive" means ready to take part
        self._token: zenoh.LivelinessToken | None = None
        self._closed = False
        self._watched: dict[int, Callable[[tuple[str, bool]], None]] = {}  # neighbour -> liveliness handler
        self._expected: set[int] = set()
        self._control: ControlHandler | None = None
        self._on_states: StateHandler | None = None
        self._on_alive: AliveHandler | None = None
        bus.attach(rid)

    def bind(self, on_states: StateHandler, on_alive: AliveHandler, on_control: ControlHandler) -> None:
        self._on_states, self._on_alive = on_states, on_alive
        self._control = on_control
        self.hub.subscribe(self.keys.control(self.id), on_control)

    def set_neighbors(self, ids: Iterable[int]) -> None:
        want = set(ids)
        on_states, on_alive = self._on_states, self._on_alive
        assert on_states is not None and on_alive is not None, "bind() first"
        for j in [j for j in self._watched if j not in want]:
            if j in self._expected:
                self._expected.discard(j)
                self.bus.set_urgent(j, -1)
            self.bus.unwatch(j, on_states)
            self.bus.unwatch_alive(j, self._watched.pop(j))
        for j in want - self._watched.keys():

            def alive_h(ev: tuple[str, bool], j: int = j) -> None:
                on_alive(j, ev[1])

            self._watched[j] = alive_h
            self.bus.watch(j, on_states)
            self.bus.watch_alive(j, alive_h)
        if self._token is None and not self._closed:
            self._token = self.hub.session.liveliness().declare_token(self.keys.alive(self.id))

    def expect(self, ids: Iterable[int]) -> None:
        """Only these neighbours' next messages need to wake the loop (others are handled later)."""
        if not self.bus.robot_keys_watched:  # batches always wake the loop: nothing to choose
            self._expected = set()
            return
        want = {j for j in ids if j in self._watched}
        for j in self._expected - want:
            self.bus.set_urgent(j, -1)
        for j in want - self._expected:
            self.bus.set_urgent(j, +1)
        self._expected = want

    def poll(self) -> bool:
        return self.hub.poll()

    def publish_state(self, payload: bytes) -> None:
        self.bus.publish(self.id, payload)

    def publish_report(self, payload: bytes) -> None:
        self.bus.publish_report(self.id, payload)

    def refused(self) -> Counter[str] | None:
        return self.bus.refused_for(self.id)

    def close(self) -> None:
        if not self._closed:
            self.bus.detach(self.id)
        self._closed = True
        self.set_neighbors(())
        if self._control is not None:
            self.hub.unsubscribe(self.keys.control(self.id), self._control)
        if self._token is not None:
            try:
                undeclare(self._token)
            except zenoh.ZError:
                pass
