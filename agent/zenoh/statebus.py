"""How the states and reports of one Zenoh session's robots travel: own keys or batches (docs/protocol.md)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any

import zenoh

from agent.core.models import model_part, plan_model
from agent.core.types import CostParams
from agent.core.wire import is_state_batch
from agent.interfaces import Checked, StateHandler
from agent.protocol.keys import Keys, batch_range, batch_runs, robot_id
from agent.protocol.messages import MessageError, decode_batch, encode_batch
from agent.zenoh.hub import Declared, Hub, undeclare

if TYPE_CHECKING:
    from agent.signing.batches import BatchReader
    from agent.signing.signers import Signing

_Entry = tuple[int, "bytes | Checked"]


_BATCH_REASONS = frozenset({"unsigned", "signer", "signature"})  # a signed batch refused whole, counted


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
    and on to every other session), so there are as few as can be.
    """

    def __init__(
        self,
        hub: Hub,
        keys: Keys,
        own: Iterable[int],
        signing: Signing | None = None,
        goal: int = 0,
        model: str = CostParams.model,
    ) -> None:
        self.hub = hub
        self.keys = keys
        self._model = plan_model(model)  # the swarm's cost model: how its batches' rows read
        # Signed mode: a packed neighbour's row reaches a robot here as the Envelope it stands for,
        # checked against its batch's evidence (agent/signing/batches.py); unsigned batches are refused.
        self._signing = signing
        self._goal = goal
        self._reader: BatchReader | None = None
        self._batch_rows: Any = None  # with the reader: the model's reading of a signed batch's rows
        self._own_runs = batch_runs(own)
        self._run_of = {rid: run for run in self._own_runs for rid in range(run[0], run[1] + 1)}
        # (kind, run) -> this loop pass's payloads by robot; kind "state" or "report"
        self._outbox: dict[tuple[str, tuple[int, int]], dict[int, bytes]] = {}
        self._local: list[_Entry] = []  # this pass's states that robots of this process watch
        self._flush_due = False
        self._publishers: dict[object, zenoh.Publisher] = {}
        self._tokens: list[zenoh.LivelinessToken] = []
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
        # watched robot -> liveliness handlers, told of the batch token of the run that holds it
        self._run_handlers: dict[int, list[Callable[[tuple[str, bool]], None]]] = {}
        # What this bus refused before any robot saw it, by reason ("batch": a state batch that does not
        # decode, "batch_entry": an entry outside its batch's range, "batch_token": a batch token on a
        # key that names no range). No robot's own counters hold them, so the lowest id among this
        # bus's robots carries them in its reports (docs/protocol.md, "Reports").
        self.refused: Counter[str] = Counter()
        self._robots: set[int] = set()  # of the transports open on this bus
        self._carrier: int | None = None
        hub.subscribe_alive(keys.batch_all, self._on_batch_token)
        if self._own_runs:
            hub.subscribe_alive(keys.alive_all, self._on_any_token)

    # --- this bus's robots ---------------------------------------------------------------------------

    def attach(self, rid: int) -> None:
        """Robot rid's transport is open on this bus. A robot alone gets its publishers now, long before
        its first round: on a busy host the first puts of a publisher declared just before them went
        nowhere for about two seconds (docs/performance.md), and every neighbour dropped the robot by
        the silence timeout in round 0."""
        self._robots.add(rid)
        self._carrier = min(self._robots)
        if rid not in self._run_of:
            self._publisher(("state", rid), self.keys.state(rid))
            self._publisher(("report", rid), self.keys.report(rid))

    def detach(self, rid: int) -> None:
        self._robots.discard(rid)
        self._carrier = min(self._robots, default=None)

    def refused_for(self, rid: int) -> Counter[str] | None:
        """The bus's refusals if robot rid is the one that reports them (and there are any)."""
        return self.refused if rid == self._carrier and self.refused else None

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

    def _dispatch(self, entries: Iterable[_Entry]) -> None:
        """Hand (robot, payload) entries to the local robots watching them, one burst per robot."""
        handlers = self._handlers
        bursts: dict[StateHandler, list[_Entry]] = {}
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
        """handler((key, present)) for rid's liveliness token, a present one included. A robot of a
        packed process has none of its own: it lives by its process's batch token."""
        self._run_handlers.setdefault(rid, []).append(handler)
        if self._announced_run(rid) is not None:
            self.hub.handoff(handler, (self.keys.alive(rid), True))
        if not self._own_runs:
            self.hub.subscribe_alive(self.keys.alive(rid), handler)
            return
        self._alive_handlers.setdefault(rid, []).append(handler)
        if rid in self._alive:  # seen already: say so, from the loop like any token event
            self.hub.handoff(handler, (self.keys.alive(rid), True))

    def unwatch_alive(self, rid: int, handler: Callable[[tuple[str, bool]], None]) -> None:
        hs = self._run_handlers.get(rid)
        if hs is not None and handler in hs:
            hs.remove(handler)
            if not hs:
                del self._run_handlers[rid]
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
        burst: list[_Entry] = [(rid, payload)]
        for h in self._handlers.get(rid, ()):
            h(burst)

    def _on_batch_token(self, ev: tuple[str, bool]) -> None:
        key, present = ev
        try:
            run = batch_range(key)
        except ValueError:
            self.refused["batch_token"] += 1
            return
        if run in self._own_runs:
            return
        for j in [j for j in self._run_handlers if run[0] <= j <= run[1]]:
            for tell in list(self._run_handlers[j]):
                tell((self.keys.alive(j), present))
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
        if self._signing is not None:
            self._on_signed_batch(payload, run)
            return
        try:
            if is_state_batch(payload):
                entries, refused = self._watched_rows(payload, run)
            else:
                entries, refused = decode_batch(payload, *run)
        except (MessageError, ValueError):  # ValueError: batch_wire.BatchError
            self.refused["batch"] += 1
            return
        if refused:
            self.refused["batch_entry"] += refused
        self._dispatch(entries)

    def _on_signed_batch(self, payload: bytes, run: tuple[int, int]) -> None:
        """The rows robots here watch, as checked Envelopes; a batch refused whole is counted by why."""
        reader = self._reader
        if reader is None:
            # Imported here: numpy comes with it, which a robot alone needs only once it hears a packed
            # neighbour.
            from agent.signing.batches import BatchReader

            signing = self._signing
            assert signing is not None
            reader = self._reader = BatchReader(signing.roster, self._goal, signing.verifier(self._goal))
            # the rows as the swarm's model signs a robot alone's (its lone signer's batch_rows)
            self._batch_rows = model_part(self._model, lambda p: p.lone_signer).batch_rows
        if not is_state_batch(payload):
            self.refused["batch_unsigned"] += 1
            return
        try:
            entries, counts = self._batch_rows(reader, payload, run, self._handlers)
        except ValueError as exc:  # batch_wire.BatchError
            self.refused[f"batch_{exc}" if str(exc) in _BATCH_REASONS else "batch"] += 1
            return
        self.refused.update(counts)
        self._dispatch(entries)

    def _watched_rows(self, payload: bytes, run: tuple[int, int]) -> tuple[list[tuple[int, bytes]], int]:
        """The entries of a packed process's columnar batch (agent/core/paper/batch_wire.py) that robots
        here watch, each as the state message it would have sent alone."""
        model = self._model  # its batch decoder loads numpy, which a robot alone needs only now
        batch = model.decode_batch(payload, *run)
        handlers, ids = self._handlers, batch.ids.tolist()
        entries = [
            (rid, model.encode(batch.msgs.message(k, batch.round)))
            for k, rid in enumerate(ids)
            if rid in handlers and batch.sent[k]
        ]
        return entries, batch.refused

    def close(self) -> None:
        declared: list[Declared] = [*self._tokens, *self._publishers.values()]
        for d in declared:
            try:
                undeclare(d)
            except zenoh.ZError:
                pass
        self._tokens.clear()
        self._publishers.clear()
