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
from agent.keys import Keys, batch_range, batch_runs, robot_id
from agent.messages import MessageError, decode_batch, decode_reading, encode_batch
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

    # --- the hand-off (runs on Zenoh threads) -----------------------------------------------------------

    def handoff(self, fn: Callable, arg: object) -> None:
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
        threads, with stalls of up to a second measured).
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
                lambda s: self.handoff(handler, (str(s.key_expr), s.payload.to_bytes())), indirect=False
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
                    lambda s, fan=fan: self.handoff(fan, (str(s.key_expr), s.kind == _PUT)), indirect=False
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
            key, zenoh.handlers.Callback(lambda query: self.handoff(handler, query), indirect=False)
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
            self.handoff(replies.append, item)

        def on_done() -> None:
            self.handoff(lambda _: fut.done() or fut.set_result(replies), None)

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


class StateBus:
    """How the states of one session's robots travel, both ways (docs/protocol.md, "Batches").

    A robot alone publishes on its own key state/<id>. A process hosting a run of consecutive ids
    lo..hi (packed agents) instead puts all their states of one event-loop pass into one sample on
    batch/<lo>-<hi>, and declares a liveliness token on that key. Per-sample work (a put, a router
    hop, a callback into Python) dominated packed runs, and a batch pays it once for a few hundred
    robots. A receiver listens, for every neighbour j, to the announced batch whose range holds j, or
    else to state/<j>. Entries outside the batch's range are dropped and counted, so a batch publisher
    speaks only for its own robots (the routers' access control grants it just its own batch keys).

    Neighbours' liveliness tokens come through here too: a robot alone watches alive/<j> of each
    neighbour; a packed process watches alive/* once and hands each token to the robots that watch it.
    Declarations are what a packed process spends its start-up on (each one travels to the router
    and on to every other session): 3,000 robots with per-neighbour declarations took 28 s to start.
    """

    def __init__(self, hub: Hub, keys: Keys, own: Iterable[int]) -> None:
        self.hub = hub
        self.keys = keys
        self._own_runs = batch_runs(own)
        self._run_of = {rid: run for run in self._own_runs for rid in range(run[0], run[1] + 1)}
        # (kind, run) -> this loop pass's payloads by robot; kind "state" or "report"
        self._outbox: dict[tuple[str, tuple[int, int]], dict[int, bytes]] = {}
        self._local: list[tuple[int, bytes]] = []  # this pass's states that robots of this process watch
        self._flush_due = False
        self._publishers: dict[object, zenoh.Publisher] = {}
        self._tokens = []
        s = hub.session
        for run in self._own_runs:
            for kind, key in (("state", keys.batch(*run)), ("report", keys.report_batch(*run))):
                self._outbox[(kind, run)] = {}
                self._publishers[(kind, run)] = self._declare(key, kind)
            self._tokens.append(s.liveliness().declare_token(keys.batch(*run)))
        # watched robot -> the burst handlers (StateHandler) of the local robots that watch it
        self._handlers: dict[int, list[StateHandler]] = {}
        self._robot_subs: dict[int, Callable[[bytes], None]] = {}  # watched robot -> its state/<j> handler
        self._ranges: set[tuple[int, int]] = set()  # announced by other processes
        self._batch_subs: dict[tuple[int, int], Callable[[bytes], None]] = {}
        self._alive_handlers: dict[int, list[Callable[[tuple[str, bool]], None]]] = {}
        self._alive: set[int] = set()  # tokens present (packed: all robots; else unused)
        hub.subscribe_alive(keys.batch_all, self._on_batch_token)
        if self._own_runs:
            hub.subscribe_alive(keys.alive_all, self._on_any_token)

    # --- out ----------------------------------------------------------------------------------------

    def publish(self, rid: int, payload: bytes) -> None:
        """Robot rid's state message, to its neighbours."""
        self._send("state", rid, payload, self.keys.state)
        if rid in self._handlers:  # robots of this process hear each other directly, at the flush
            self._local.append((rid, payload))
            self._flush_soon()

    def publish_report(self, rid: int, payload: bytes) -> None:
        """Robot rid's report, to observers."""
        self._send("report", rid, payload, self.keys.report)

    def _send(self, kind: str, rid: int, payload: bytes, key_of: Callable[[int], str]) -> None:
        """On the robot's own key if it is alone, else into this pass's batch of its run."""
        run = self._run_of.get(rid)
        if run is None:
            self._publisher((kind, rid), key_of(rid)).put(payload)
        else:
            self._queue(kind, run, rid, payload)

    def _publisher(self, name: tuple[str, int], key: str) -> zenoh.Publisher:
        pub = self._publishers.get(name)
        if pub is None:
            pub = self._publishers[name] = self._declare(key, name[0])
        return pub

    def _declare(self, key: str, kind: str) -> zenoh.Publisher:
        if kind == "state":  # this process's own robots get their neighbours' states directly
            return self.hub.session.declare_publisher(key, allowed_destination=zenoh.Locality.REMOTE)
        return self.hub.session.declare_publisher(key, priority=zenoh.Priority.DATA_LOW)

    def _queue(self, kind: str, run: tuple[int, int], rid: int, payload: bytes) -> None:
        self._outbox[(kind, run)][rid] = payload
        self._flush_soon()

    def _flush_soon(self) -> None:
        if not self._flush_due:
            self._flush_due = True
            self.hub.loop.call_soon(self._flush)  # after every robot that runs in this loop pass

    def _flush(self) -> None:
        self._flush_due = False
        for name, box in self._outbox.items():
            if box:
                self._publishers[name].put(encode_batch(box))
                box.clear()
        if self._local:
            local, self._local = self._local, []
            self._dispatch(local)

    def _dispatch(self, entries: Iterable[tuple[int, bytes]]) -> None:
        """Hand (robot, payload) entries to the local robots watching them, one burst per robot."""
        handlers = self._handlers
        bursts: dict[StateHandler, list[tuple[int, bytes]]] = {}
        for entry in entries:
            for h in handlers.get(entry[0], ()):
                burst = bursts.get(h)
                if burst is None:
                    bursts[h] = [entry]
                else:
                    burst.append(entry)
        for h, burst in bursts.items():
            h(burst)

    # --- in -----------------------------------------------------------------------------------------

    def watch(self, rid: int, handler: StateHandler) -> None:
        """Hand robot rid's states to handler, in bursts (a robot watching several neighbours passes the
        same handler for each and gets one call per burst)."""
        hs = self._handlers.setdefault(rid, [])
        hs.append(handler)
        if len(hs) > 1 or rid in self._run_of:
            return
        run = self._announced_run(rid)
        if run is None:
            self._subscribe_robot(rid)
        elif run not in self._batch_subs:
            self._subscribe_batch(run)

    def unwatch(self, rid: int, handler: StateHandler) -> None:
        hs = self._handlers.get(rid)
        if hs is None or handler not in hs:
            return
        hs.remove(handler)
        if hs:
            return
        del self._handlers[rid]
        self._unsubscribe_robot(rid)
        run = self._announced_run(rid)
        if run in self._batch_subs and not self._watched_in(run):
            self.hub.unsubscribe(self.keys.batch(*run), self._batch_subs.pop(run))

    def watch_alive(self, rid: int, handler: Callable[[tuple[str, bool]], None]) -> None:
        """handler((key, present)) for rid's liveliness token, a present one included."""
        if not self._own_runs:
            self.hub.subscribe_alive(self.keys.alive(rid), handler)
            return
        self._alive_handlers.setdefault(rid, []).append(handler)
        if rid in self._alive:  # seen already: say so, from the loop like any token event
            self.hub.handoff(handler, (self.keys.alive(rid), True))

    def unwatch_alive(self, rid: int, handler: Callable[[tuple[str, bool]], None]) -> None:
        if not self._own_runs:
            self.hub.unsubscribe_alive(self.keys.alive(rid), handler)
            return
        hs = self._alive_handlers.get(rid)
        if hs is not None and handler in hs:
            hs.remove(handler)
            if not hs:
                del self._alive_handlers[rid]

    def _on_any_token(self, ev: tuple[str, bool]) -> None:
        try:
            rid = robot_id(ev[0])
        except ValueError:
            return
        if ev[1]:
            self._alive.add(rid)
        else:
            self._alive.discard(rid)
        for h in list(self._alive_handlers.get(rid, ())):
            h(ev)

    def _subscribe_robot(self, rid: int) -> None:
        sub = self._robot_subs[rid] = lambda p: self._deliver(rid, p)
        self.hub.subscribe(self.keys.state(rid), sub, urgent=False, remote=True)

    def _unsubscribe_robot(self, rid: int) -> None:
        sub = self._robot_subs.pop(rid, None)
        if sub is not None:
            self.hub.unsubscribe(self.keys.state(rid), sub)

    @property
    def robot_keys_watched(self) -> bool:
        """Does any neighbour speak on its own state key (rather than in a batch)?"""
        return bool(self._robot_subs)

    def set_urgent(self, rid: int, delta: int) -> None:
        self.hub.set_urgent(self.keys.state(rid), delta)

    def _deliver(self, rid: int, payload: bytes) -> None:
        burst = [(rid, payload)]
        for h in self._handlers.get(rid, ()):
            h(burst)

    def _on_batch_token(self, ev: tuple[str, bool]) -> None:
        key, present = ev
        try:
            run = batch_range(key)
        except ValueError:
            self.hub.counters["bad_batch_token"] += 1
            return
        if run in self._own_runs:
            return
        if present:
            self._ranges.add(run)
            watched = self._watched_in(run)
            if watched and run not in self._batch_subs:
                self._subscribe_batch(run)
            for j in watched:  # their states travel in the batch from now on
                self._unsubscribe_robot(j)
        else:
            self._ranges.discard(run)
            h = self._batch_subs.pop(run, None)
            if h is not None:
                self.hub.unsubscribe(self.keys.batch(*run), h)
            for j in self._watched_in(run):
                self._subscribe_robot(j)

    def _announced_run(self, rid: int) -> tuple[int, int] | None:
        for run in self._ranges:
            if run[0] <= rid <= run[1]:
                return run
        return None

    def _watched_in(self, run: tuple[int, int]) -> list[int]:
        lo, hi = run
        return [j for j in self._handlers if lo <= j <= hi]

    def _subscribe_batch(self, run: tuple[int, int]) -> None:
        h = self._batch_subs[run] = lambda p: self._on_batch(p, run)
        self.hub.subscribe(self.keys.batch(*run), h, remote=True)

    def _on_batch(self, payload: bytes, run: tuple[int, int]) -> None:
        try:
            entries, refused = decode_batch(payload, *run)
        except MessageError:
            self.hub.counters["bad_batch"] += 1
            return
        if refused:
            self.hub.counters["bad_batch_entry"] += refused
        self._dispatch(entries)

    def close(self) -> None:
        for d in [*self._tokens, *self._publishers.values()]:
            try:
                d.undeclare()
            except zenoh.ZError:
                pass
        self._tokens.clear()
        self._publishers.clear()


class ZenohTransport:
    """An agent's network over Zenoh: its state out and its neighbours' states and alive keys in,
    through the process's StateBus."""

    def __init__(self, bus: StateBus, rid: int) -> None:
        self.bus = bus
        self.hub = bus.hub
        self.keys = bus.keys
        self.id = rid
        self._token = None  # declared once the neighbours are watched: "alive" means ready to take part
        self._closed = False
        self._watched: dict[int, Callable] = {}  # neighbour -> its liveliness handler
        self._expected: set[int] = set()
        self._control: Callable | None = None
        self._on_states: StateHandler | None = None
        self._on_alive: AliveHandler | None = None

    def bind(self, on_states: StateHandler, on_alive: AliveHandler, on_control: ControlHandler) -> None:
        self._on_states, self._on_alive = on_states, on_alive
        self._control = on_control
        self.hub.subscribe(self.keys.control(self.id), on_control)

    def set_neighbors(self, ids: Iterable[int]) -> None:
        want = set(ids)
        for j in [j for j in self._watched if j not in want]:
            if j in self._expected:
                self._expected.discard(j)
                self.bus.set_urgent(j, -1)
            self.bus.unwatch(j, self._on_states)
            self.bus.unwatch_alive(j, self._watched.pop(j))
        on_states, on_alive = self._on_states, self._on_alive
        assert on_states is not None and on_alive is not None, "bind() first"
        for j in want - self._watched.keys():
            alive_h = self._watched[j] = lambda ev, j=j: on_alive(j, ev[1])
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

    def close(self) -> None:
        self._closed = True
        self.set_neighbors(())
        if self._control is not None:
            self.hub.unsubscribe(self.keys.control(self.id), self._control)
        if self._token is not None:
            try:
                self._token.undeclare()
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
