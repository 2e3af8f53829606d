"""Zenoh at the edge: the hand-off from Zenoh's threads to one asyncio event loop.

Hub: one per session (normally one per process, shared by the agents the process hosts). Every
callback it declares is `indirect=False` and only copies the payload into a deque, waking the event
loop once per burst; handlers then run on the loop thread, where calling Zenoh is allowed. Keys that
several local agents watch are subscribed once and fanned out here.
"""

from __future__ import annotations

import asyncio
import logging
import threading
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import zenoh

log = logging.getLogger(__name__)

_PUT = zenoh.SampleKind.PUT

Declared = (
    zenoh.Subscriber[None]
    | zenoh.Subscriber[zenoh.handlers.Handler[zenoh.Sample]]
    | zenoh.Queryable[None]
    | zenoh.LivelinessToken
    | zenoh.Publisher
)


async def open_unless_stopped(conf: zenoh.Config, stop: asyncio.Event) -> zenoh.Session | None:
    """zenoh.open(conf), or None if `stop` is set first. The open runs on a thread of its own: a
    session that dials a router not listening yet (agent/zenoh/config.py dialling_flags) blocks in it,
    and a service must still hear its stop meanwhile (its launcher gone, the router with it). A session
    opened after the stop is closed at once; the thread is a daemon, which a process ending does not
    wait for."""
    loop = asyncio.get_running_loop()
    opened: asyncio.Future[Any] = loop.create_future()

    def settle(session: zenoh.Session | None, error: Exception | None) -> None:
        if opened.cancelled():  # the stop came first
            if session is not None:
                session.close()
        elif error is not None:
            opened.set_exception(error)
        else:
            opened.set_result(session)

    def open_it() -> None:
        session, error = None, None
        try:
            session = zenoh.open(conf)
        except Exception as exc:  # noqa: BLE001 - handed to the waiting loop as it is
            error = exc
        try:
            loop.call_soon_threadsafe(settle, session, error)
        except RuntimeError:  # the loop has ended: nobody takes it
            if session is not None:
                session.close()

    threading.Thread(target=open_it, name="zenoh-open", daemon=True).start()
    stopping: asyncio.Future[Any] = asyncio.ensure_future(stop.wait())
    try:
        await asyncio.wait([opened, stopping], return_when=asyncio.FIRST_COMPLETED)
    finally:
        stopping.cancel()
    if opened.done():
        session: zenoh.Session = opened.result()
        return session
    opened.cancel()
    return None


def undeclare(entity: Declared) -> None:
    """entity.undeclare(), typed (zenoh's stubs declare it without annotations)."""
    entity.undeclare()


@dataclass
class _Fanout:
    """One Zenoh subscriber and the local handlers it feeds."""

    sub: zenoh.Subscriber[None] | None = None
    handlers: list[Callable[[Any], None]] = field(default_factory=list)
    urgent: int = 1  # > 0: a sample wakes the loop at once; 0: it waits for the next wake-up

    def __call__(self, arg: Any) -> None:
        for h in self.handlers:
            h(arg)


class Hub:
    """Hands Zenoh samples, replies and queries to one asyncio loop."""

    def __init__(self, session: zenoh.Session, loop: asyncio.AbstractEventLoop | None = None) -> None:
        self.session = session
        self.loop = loop or asyncio.get_running_loop()
        self._queue: deque[tuple[Callable[[Any], object], Any]] = deque()
        self._scheduled = False
        self._subs: dict[str, _Fanout] = {}
        self._alive_subs: dict[str, _Fanout] = {}
        self._declared: list[Declared] = []
        self.counters: Counter[str] = Counter()

    # --- the hand-off (runs on Zenoh threads) -----------------------------------------------------------

    def handoff(self, fn: Callable[[Any], object], arg: Any) -> None:
        """Run fn(arg) on the loop thread, at the next drain (safe from any thread)."""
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
        With remote=True Zenoh delivers only other sessions' samples (StateBus hands this session's own
        to their local handlers directly: Zenoh's local delivery would run their callbacks inside put(),
        which in a process hosting hundreds of agents made put() wait on the GIL behind Zenoh's receive
        threads, with long stalls).
        """
        fan = self._subs.get(key)
        if fan is None:
            fan = self._subs[key] = _Fanout(urgent=0)

            def on_sample(s: zenoh.Sample, fan: _Fanout = fan) -> None:
                self._handoff_sample(fan, s.payload.to_bytes())

            fan.sub = self.session.declare_subscriber(
                key,
                zenoh.handlers.Callback(on_sample, indirect=False),
                allowed_origin=zenoh.Locality.REMOTE if remote else zenoh.Locality.ANY,
            )
        fan.handlers.append(handler)
        if urgent:
            fan.urgent += 1

    def set_urgent(self, key: str, delta: int) -> None:
        """One more (+1) or one fewer (-1) local waiter for the samples of a subscribed key."""
        fan = self._subs.get(key)
        if fan is not None:
            fan.urgent = max(0, fan.urgent + delta)

    def subscribe_ring(self, key: str, capacity: int) -> Any:
        """A subscriber whose samples Zenoh keeps in a ring of `capacity` (the oldest dropped when it is
        full) for the loop to drain with try_recv(): no Python runs on Zenoh's thread per sample, for
        many samples a second that an observer may miss some of (ZENOH_NOTES: RingChannel)."""
        sub = self.session.declare_subscriber(key, zenoh.handlers.RingChannel(capacity))
        self._declared.append(sub)
        return sub

    def subscribe_samples(self, key: str, handler: Callable[[tuple[str, bytes]], None]) -> None:
        """Like subscribe, for key expressions: the handler gets (key, payload)."""

        def on_sample(s: zenoh.Sample) -> None:
            self.handoff(handler, (str(s.key_expr), s.payload.to_bytes()))

        self._declared.append(
            self.session.declare_subscriber(key, zenoh.handlers.Callback(on_sample, indirect=False))
        )

    def unsubscribe(self, key: str, handler: Callable[[bytes], None]) -> None:
        self._remove(self._subs, key, handler)

    def subscribe_alive(self, key: str, handler: Callable[[tuple[str, bool]], None]) -> None:
        """Liveliness tokens matching key, those already declared included: handler((key, present))."""
        fan = self._alive_subs.get(key)
        if fan is None:
            fan = self._alive_subs[key] = _Fanout()

            def on_token(s: zenoh.Sample, fan: _Fanout = fan) -> None:
                self.handoff(fan, (str(s.key_expr), s.kind == _PUT))

            fan.sub = self.session.liveliness().declare_subscriber(
                key, zenoh.handlers.Callback(on_token, indirect=False), history=True
            )
        fan.handlers.append(handler)

    def unsubscribe_alive(self, key: str, handler: Callable[[tuple[str, bool]], None]) -> None:
        self._remove(self._alive_subs, key, handler)

    async def wait_token(self, key: str) -> None:
        """Until a liveliness token matching key is present (at once if it already is). Callers bound
        the wait with asyncio.timeout where giving up is right."""
        present = asyncio.Event()

        def on_token(ev: tuple[str, bool]) -> None:
            if ev[1]:
                present.set()

        self.subscribe_alive(key, on_token)
        try:
            await present.wait()
        finally:
            self.unsubscribe_alive(key, on_token)

    @staticmethod
    def _remove(table: dict[str, _Fanout], key: str, handler: Callable[[Any], None]) -> None:
        fan = table.get(key)
        if fan is None:
            return
        try:
            fan.handlers.remove(handler)
        except ValueError:
            return
        if not fan.handlers:
            del table[key]
            if fan.sub is not None:
                undeclare(fan.sub)

    # --- queries -----------------------------------------------------------------------------------------

    def declare_queryable(self, key: str, handler: Callable[[zenoh.Query], None]) -> None:
        """handler(query) runs on the loop thread; it must reply and then query.drop()."""

        def on_query(query: zenoh.Query) -> None:
            self.handoff(handler, query)

        self._declared.append(
            self.session.declare_queryable(key, zenoh.handlers.Callback(on_query, indirect=False))
        )

    async def get(
        self, selector: str, payload: bytes | None = None, *, timeout: float = 5.0
    ) -> list[tuple[str, bool, bytes]]:
        """All replies to one query as (key, ok, payload); empty when nobody answers."""
        fut: asyncio.Future[list[tuple[str, bool, bytes]]] = self.loop.create_future()
        replies: list[tuple[str, bool, bytes]] = []

        def on_reply(reply: zenoh.Reply) -> None:
            ok, err = reply.ok, reply.err
            if ok is not None:
                item = (str(ok.key_expr), True, ok.payload.to_bytes())
            else:
                item = ("", False, b"" if err is None else err.payload.to_bytes())
            self.handoff(replies.append, item)

        def done(_: None) -> None:
            if not fut.done():
                fut.set_result(replies)

        def on_done() -> None:
            self.handoff(done, None)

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
                if fan.sub is not None:
                    undeclare(fan.sub)
            table.clear()
        for d in reversed(self._declared):
            try:
                undeclare(d)
            except zenoh.ZError:
                pass
        self._declared.clear()
