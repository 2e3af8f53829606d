"""Zenoh at the edge: the hand-off from Zenoh's threads to asyncio, and the agent's two bindings.

Hub: one per session (normally one per process, shared by the agents the process hosts). Every
callback it declares is `indirect=False` and only copies the payload into a deque, waking the event
loop once per burst; handlers then run on the loop thread, where calling Zenoh is allowed. Keys that
several local agents watch are subscribed once and fanned out here.

ZenohTransport and WorldServiceSensors implement agent.runtime.Transport and Sensors.
"""

from __future__ import annotations

import asyncio
import logging
from collections import Counter, deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import zenoh

from agent.core.types import SensorReading
from agent.keys import Keys
from agent.messages import MessageError, decode_reading
from agent.runtime import AliveHandler, ControlHandler, StateHandler

log = logging.getLogger(__name__)

_PUT = zenoh.SampleKind.PUT


@dataclass
class _Fanout:
    """One Zenoh subscriber and the local handlers it feeds."""

    sub: object = None
    handlers: list[Callable] = field(default_factory=list)
    urgent: int = 1  # > 0: a sample wakes the loop at once; 0: it waits for the next wake-up

    def __call__(self, arg) -> None:
        for h in self.handlers:
            h(arg)


class Hub:
    """Hands Zenoh samples, replies and queries to one asyncio loop."""

    def __init__(self, session: zenoh.Session, loop: asyncio.AbstractEventLoop | None = None) -> None:
        self.session = session
        self.loop = loop or asyncio.get_running_loop()
        self._queue: deque[tuple[Callable, object]] = deque()
        self._scheduled = False
        self._subs: dict[str, _Fanout] = {}
        self._alive_subs: dict[str, _Fanout] = {}
        self._declared: list = []
        self.counters: Counter[str] = Counter()

    # --- the hand-off (runs on Zenoh threads, or inside put() for local subscribers) --------------------

    def _handoff(self, fn: Callable, arg: object) -> None:
        self._queue.append((fn, arg))
        if not self._scheduled:
            self._scheduled = True
            try:
                self.loop.call_soon_threadsafe(self._drain)
            except RuntimeError:  # the loop is closed: the process is shutting down
                pass

    def _handoff_sample(self, fan: _Fanout, payload: bytes) -> None:
        self._queue.append((fan, payload))
        if fan.urgent and not self._scheduled:
            self._scheduled = True
            try:
                self.loop.call_soon_threadsafe(self._drain)
            except RuntimeError:
                pass

    def poll(self) -> bool:
        """Run the handlers of everything queued so far (on the loop thread); True if there was any."""
        if not self._queue:
            return False
        self._drain()
        return True

    def _drain(self) -> None:
        self._scheduled = False
        q = self._queue
        while q:
            fn, arg = q.popleft()
            try:
                fn(arg)
            except Exception:  # a handler bug must not stop delivery to every other agent
                self.counters["handler_errors"] += 1
                log.exception("handler failed")

    # --- subscriptions -----------------------------------------------------------------------------------

    def subscribe(
        self, key: str, handler: Callable[[bytes], None], *, urgent: bool = True, remote: bool = False
    ) -> None:
        """Deliver every payload put on key (a concrete key or a key expression) to handler.

        With urgent=False the samples of this key do not wake the event loop by themselves: they are
        handled at the next wake-up or poll(), until set_urgent(key, +1) says somebody waits for them.
        With remote=True Zenoh delivers only other sessions' samples; this session's own go through
        put_looped() (see there).
        """
        fan = self._subs.get(key)
        if fan is None:
            fan = self._subs[key] = _Fanout(urgent=0)
            fan.sub = self.session.declare_subscriber(
                key,
                zenoh.handlers.Callback(
                    lambda s, fan=fan: self._handoff_sample(fan, s.payload.to_bytes()), indirect=False
                ),
                allowed_origin=zenoh.Locality.REMOTE if remote else zenoh.Locality.ANY,
            )
        fan.handlers.append(handler)
        if urgent:
            fan.urgent += 1

    def put_looped(self, publisher: zenoh.Publisher, key: str, payload: bytes) -> None:
        """Publish to other sessions (publisher declared with allowed_destination REMOTE) and hand the
        payload to this session's own subscribers of key directly. Zenoh's own local delivery would run
        their callbacks inside put(), which in a process hosting hundreds of agents made put() wait on
        the GIL behind Zenoh's receive threads (stalls of up to a second were measured)."""
        publisher.put(payload)
        fan = self._subs.get(key)
        if fan is not None:
            self._handoff_sample(fan, payload)

    def set_urgent(self, key: str, delta: int) -> None:
        """One more (+1) or one fewer (-1) local waiter for the samples of a subscribed key."""
        fan = self._subs.get(key)
        if fan is not None:
            fan.urgent = max(0, fan.urgent + delta)

    def subscribe_samples(self, key: str, handler: Callable[[tuple[str, bytes]], None]) -> None:
        """Like subscribe, for key expressions: the handler gets (key, payload)."""
        sub = self.session.declare_subscriber(
            key,
            zenoh.handlers.Callback(
                lambda s: self._handoff(handler, (str(s.key_expr), s.payload.to_bytes())), indirect=False
            ),
        )
        self._declared.append(sub)

    def unsubscribe(self, key: str, handler: Callable) -> None:
        self._remove(self._subs, key, handler)

    def subscribe_alive(self, key: str, handler: Callable[[tuple[str, bool]], None]) -> None:
        """Liveliness tokens matching key, those already declared included: handler((key, present))."""
        fan = self._alive_subs.get(key)
        if fan is None:
            fan = self._alive_subs[key] = _Fanout()
            fan.sub = self.session.liveliness().declare_subscriber(
                key,
                zenoh.handlers.Callback(
                    lambda s, fan=fan: self._handoff(fan, (str(s.key_expr), s.kind == _PUT)), indirect=False
                ),
                history=True,
            )
        fan.handlers.append(handler)

    def unsubscribe_alive(self, key: str, handler: Callable) -> None:
        self._remove(self._alive_subs, key, handler)

    @staticmethod
    def _remove(table: dict[str, _Fanout], key: str, handler: Callable) -> None:
        fan = table.get(key)
        if fan is None:
            return
        try:
            fan.handlers.remove(handler)
        except ValueError:
            return
        if not fan.handlers:
            del table[key]
            fan.sub.undeclare()

    # --- queries -----------------------------------------------------------------------------------------

    def declare_queryable(self, key: str, handler: Callable[[zenoh.Query], None]) -> None:
        """handler(query) runs on the loop thread; it must reply and then query.drop()."""
        q = self.session.declare_queryable(
            key, zenoh.handlers.Callback(lambda query: self._handoff(handler, query), indirect=False)
        )
        self._declared.append(q)

    async def get(
        self, selector: str, payload: bytes | None = None, *, timeout: float = 5.0
    ) -> list[tuple[str, bool, bytes]]:
        """All replies to one query as (key, ok, payload); empty when nobody answers."""
        fut = self.loop.create_future()
        replies: list[tuple[str, bool, bytes]] = []

        def on_reply(reply: zenoh.Reply) -> None:
            ok = reply.ok
            if ok is not None:
                item = (str(ok.key_expr), True, ok.payload.to_bytes())
            else:
                item = ("", False, reply.err.payload.to_bytes())
            self._handoff(replies.append, item)

        def on_done() -> None:
            self._handoff(lambda _: fut.done() or fut.set_result(replies), None)

        self.session.get(
            selector,
            zenoh.handlers.Callback(on_reply, on_done, indirect=False),
            payload=payload,
            timeout=timeout,
            consolidation=zenoh.ConsolidationMode.NONE,
        )
        return await fut

    # --- declarations owned by the hub -------------------------------------------------------------------

    def close(self) -> None:
        for table in (self._subs, self._alive_subs):
            for fan in table.values():
                fan.sub.undeclare()
            table.clear()
        for d in reversed(self._declared):
            try:
                d.undeclare()
            except zenoh.ZError:
                pass
        self._declared.clear()


class ZenohTransport:
    """An agent's network over Zenoh: state/<id> out, its neighbours' state and alive keys in."""

    def __init__(self, hub: Hub, keys: Keys, rid: int) -> None:
        self.hub = hub
        self.keys = keys
        self.id = rid
        s = hub.session
        self._state_key = keys.state(rid)
        self._state_pub = s.declare_publisher(self._state_key, allowed_destination=zenoh.Locality.REMOTE)
        self._report_pub = s.declare_publisher(keys.report(rid), priority=zenoh.Priority.DATA_LOW)
        self._token = None  # declared once the neighbours are watched: "alive" means ready to take part
        self._closed = False
        self._watched: dict[int, tuple[Callable, Callable]] = {}
        self._expected: set[int] = set()
        self._control: Callable | None = None
        self._on_state: StateHandler | None = None
        self._on_alive: AliveHandler | None = None

    def bind(self, on_state: StateHandler, on_alive: AliveHandler, on_control: ControlHandler) -> None:
        self._on_state, self._on_alive = on_state, on_alive
        self._control = on_control
        self.hub.subscribe(self.keys.control(self.id), on_control)

    def set_neighbors(self, ids: Iterable[int]) -> None:
        want = set(ids)
        for j in [j for j in self._watched if j not in want]:
            if j in self._expected:
                self._expected.discard(j)
                self.hub.set_urgent(self.keys.state(j), -1)
            state_h, alive_h = self._watched.pop(j)
            self.hub.unsubscribe(self.keys.state(j), state_h)
            self.hub.unsubscribe_alive(self.keys.alive(j), alive_h)
        on_state, on_alive = self._on_state, self._on_alive
        assert on_state is not None and on_alive is not None, "bind() first"
        for j in want - self._watched.keys():
            state_h = lambda payload, j=j: on_state(j, payload)
            alive_h = lambda ev, j=j: on_alive(j, ev[1])
            self._watched[j] = (state_h, alive_h)
            self.hub.subscribe(self.keys.state(j), state_h, urgent=False, remote=True)
            self.hub.subscribe_alive(self.keys.alive(j), alive_h)
        if self._token is None and not self._closed:
            self._token = self.hub.session.liveliness().declare_token(self.keys.alive(self.id))

    def expect(self, ids: Iterable[int]) -> None:
        """Only these neighbours' next messages need to wake the loop (others are handled later)."""
        want = {j for j in ids if j in self._watched}
        for j in self._expected - want:
            self.hub.set_urgent(self.keys.state(j), -1)
        for j in want - self._expected:
            self.hub.set_urgent(self.keys.state(j), +1)
        self._expected = want

    def poll(self) -> bool:
        return self.hub.poll()

    def publish_state(self, payload: bytes) -> None:
        self.hub.put_looped(self._state_pub, self._state_key, payload)

    def publish_report(self, payload: bytes) -> None:
        self._report_pub.put(payload)

    def close(self) -> None:
        self._closed = True
        self.set_neighbors(())
        if self._control is not None:
            self.hub.unsubscribe(self.keys.control(self.id), self._control)
        for d in (self._token, self._state_pub, self._report_pub):
            if d is None:
                continue
            try:
                d.undeclare()
            except zenoh.ZError:
                pass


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
