"""The robots of one packed agent process, stepped as one batch over Zenoh: the loop every model shares.

A process hosting K robots runs one alpha-synchronizer whose peers are the *sources* of its robots'
neighbours: other packed processes (one columnar batch per round each, on its batch key) and robots
alone in their process (state/<id>). Round r+1 starts once every source it waits for has sent round
r (or was dropped), as a robot's own synchronizer does with robots (agent/core/synchronizer.py).
Every hosted robot then steps on the messages its own neighbours sent: remote ones from the sources'
batches, local ones from this process's previous round, in memory. A robot's round still uses only its own reading and its
neighbours' messages; the process only keeps its robots in step with each other.

What a robot alone in its process does per message, this does per batch: decode (a few numpy views),
file it with the synchronizer, gather the rows onto the robots' edges, step, encode one batch. The
mission's cost model gives the adapter (its `packed` part, `packed_kind`; one module a model here): its
batch core, wire and reports."""

from __future__ import annotations

import asyncio
import time
from collections import Counter
from collections.abc import Callable
from typing import Any, Generic, Protocol, TypeVar

import numpy as np

from agent.core.batch_frame import BatchError
from agent.core.columns import Bools, Columns, Hosted, Ints
from agent.core.models import model_of, model_part
from agent.core.synchronizer import AlphaSynchronizer
from agent.core.types import Mission
from agent.core.wire import is_state_batch
from agent.interfaces import Actuator, BatchTransport, BulkSensors, Run, sensor_refusals
from agent.protocol.keys import id_spans
from agent.protocol.reports import Stats
from agent.run import makeway
from agent.run.agent import AgentConfig, Wake, decode_control
from agent.run.loss import MessageLoss
from agent.run.packed.delta import Chain, Outboxes, hearing, members
from agent.run.packed.held import Held, Sample
from agent.run.packed.late import LateChanges, drawn_sends
from agent.run.packed.reports import Reporter, ReportRows
from agent.run.packed.runs import RemoteRuns
from agent.signing.batches import BatchSigner

C = TypeVar("C", bound=Columns)  # what robots say, as columns (the model's)
N = TypeVar("N", bound=Hosted)  # the batch core
R = TypeVar("R")  # what its round gives
B = TypeVar("B", bound="_Decoded")  # a decoded batch


class _Decoded(Protocol):  # what _open reads of a decoded batch: the rows its checks refused
    @property
    def refused(self) -> int: ...


class Packed(Generic[N, C, R]):
    """Robots `ids` of one process, stepped by the batch core `nodes`: what both models' packed
    processes share (sources, the synchronizer, readings, membership, the loop, fault injection).
    `await run()` returns when they all left the world or on stop()."""

    def __init__(
        self,
        ids: list[int],
        mission: Mission,
        net: BatchTransport,
        sensors: BulkSensors,
        config: AgentConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
        signer: BatchSigner | None = None,
        actuator: Callable[[int], Actuator] | None = None,
    ) -> None:
        self.net, self.sensors, self.clock = net, sensors, clock
        self._way = makeway.MakingWay(actuator)  # the robots' part while the carried object comes
        self.signer = signer  # signed mode (agent/signing/batches.py): batches signed and checked
        self.config = config = config or AgentConfig()
        self.model = model_of(mission)
        nodes, held = self._begin(ids, mission)
        self.nodes: N = nodes
        self.sync: AlphaSynchronizer[Sample[C]] = AlphaSynchronizer(config.sync)
        self.ready = asyncio.Event()
        self.counters: Counter[str] = Counter()
        self.bad: Counter[str] = Counter()
        self._own = set(ids)
        self._spans = id_spans(ids)  # runs of consecutive ids: a batch each; (id, id): a robot alone
        self._runs = [(lo, hi) for lo, hi in self._spans if hi > lo]
        self._singles = [lo for lo, hi in self._spans if hi == lo]  # between gaps: their own state key
        self._held: Held[C] = held
        self._chain: Chain[C] = Chain()  # the sources' delta batches made relative to what is held
        self._outboxes: Outboxes[C] = Outboxes()  # what each run of ours last sent (delta batches)
        self._last: R | None = None  # the previous round's outcome, by position in nodes.ids
        self._last_sent: Bools = np.zeros(0, bool)
        self._late: LateChanges[C] = LateChanges()  # robots whose change reaches neighbours late
        self._wake = Wake()
        self._stop: str | None = None
        self._loss: dict[int, MessageLoss] = {}  # fault injection per robot
        self._delay: dict[int, float] = {}
        self._killed: set[int] = set()
        self._payloads: list[tuple[Run, bytes]] = []  # this round's, for repeats
        self._announced = RemoteRuns()  # the source each remote robot speaks through
        self._sources: frozenset[int] = frozenset()
        self._source_ids: dict[int, Ints] = {}  # a source's robots in its latest sample
        self._watched: dict[int, Run] = {}  # source -> what the transport watches for it
        self._alive: set[int] = set()  # robot tokens present
        self._reports: Reporter = Reporter(self)
        self._pending: set[int] = set()  # robots whose reading changed since the last round
        self._routed = False  # readings known: neighbours (and so sources) can be worked out
        self._reroute = False  # a robot of a run that went came or went on its own: route again
        self._top = 0

    # --- control from outside ----------------------------------------------------------------------------

    def start(self) -> None:
        self.sync.start(self.clock())
        self._wake.set()

    def stop(self, why: str = "stopped") -> None:
        self._stop = why
        self._wake.set()

    def set_mission(self, mission: Mission) -> None:
        """The object measured anew (agent/zenoh/mission.py): every robot reclassifies from the next round."""
        self.nodes.set_mission(mission)
        self._wake.set()

    # --- sources --------------------------------------------------------------------------------------------

    def _heard(self) -> tuple[set[int], set[int]]:
        """(every robot the hosted robots hear, those of them hosted elsewhere)."""
        _, nbr = self.nodes.edges()
        heard = {int(j) for j in np.unique(nbr)}
        return heard, heard - self._own

    def _route(self) -> None:
        """Watch exactly the sources of the hosted robots' neighbours; tell the synchronizer."""
        self._reroute = False
        heard, remote = self._heard()
        self._top = max(heard, default=0)  # the largest id a robot hears: the held table reaches it
        remote_ids = np.array(sorted(remote), np.int64)
        absent = self._announced.absent(remote_ids, self._alive)  # nobody speaks for them
        if absent.any():
            remote_ids = remote_ids[~absent]
            remote = set(remote_ids.tolist())
        lone = self._announced.alone(remote_ids)  # they hear rows one by one: all batches
        if self.signer is not None:
            self._route_signed(heard, lone)
        # Rounds back to back only for a process whose robots hear nobody outside it: one that waits
        # for sources not yet heard (or never to be: robots alone that are silent) idles like a robot.
        self.sync.busy_alone = bool(heard) and not remote
        sources = frozenset(self._announced.sources(remote_ids).tolist())
        # what the transport watches for a source: the run's batch, or (j, j) robot j's state
        want = {src: (~src, self._announced.his[~src]) if src < 0 else (src, src) for src in sources}
        for src in [src for src, feed in self._watched.items() if want.get(src) != feed]:
            feed = self._watched.pop(src)
            if src < 0:
                self.net.unwatch_run(feed)
            else:
                self.net.unwatch_robot(src)
        for src in sources - set(self._watched):
            self._watched[src] = want[src]
            if src < 0:
                self.net.watch_run(want[src])
            else:
                self.net.watch_robot(src)
        self._routed = True
        self._outboxes.routed(bool(sources - self._sources), *self.nodes.edges(), len(self.nodes.ids), lone)
        if sources != self._sources:
            now = self.clock()
            for src in sources - self._sources:  # a lone robot's token may be known already
                if src >= 0 and src in self._alive:
                    self.sync.on_liveliness(src, True, now)
            self._sources = sources
            self.sync.sensed(sources, now)

    def _on_run(self, run: Run, present: bool) -> None:
        lo, hi = run
        if any(lo <= r <= hi for r in self._own):
            return  # our own (or a forged one over our robots: ours speak for themselves)
        self._announced.told(lo, hi, present)
        if self._routed:
            self._route()
        self.sync.on_liveliness(~lo, present, self.clock())
        self._wake.set()

    def _on_alive(self, j: int, present: bool) -> None:
        if present:
            self._alive.add(j)
        else:
            self._alive.discard(j)
        # absent, or no longer: routed anew (once, however many such tokens come at a time)
        self._reroute |= self._routed and self._announced.was_gone(j)
        if j in self._sources:
            self.sync.on_liveliness(j, present, self.clock())
        self._wake.set()

    # --- in -------------------------------------------------------------------------------------------------

    def _on_batch(self, run: tuple[int, int], payload: bytes) -> None:
        if not is_state_batch(payload):
            self.bad["batch_format"] += 1
            return
        sample = self._batch_sample(run, payload)
        if sample is not None:
            self._take(~run[0], sample, len(payload))

    def _on_state(self, j: int, payload: bytes) -> None:
        sample = self._state_sample(j, payload)
        if sample is not None:
            self._take(j, sample, len(payload))

    def _open(
        self,
        payload: bytes,
        run: Run,
        decode: Callable[[bytes, int, int], B],
        open_signed: Callable[[bytes, Run], tuple[B, Counter[str]]] | None,
    ) -> B | None:
        """A batch decoded (signed: opened, rows without a token dropped); None if refused whole (counted)."""
        try:
            if open_signed is None:
                batch = decode(payload, *run)
            else:
                batch, dropped = open_signed(payload, run)
                self.bad.update(dropped)
        except BatchError as exc:
            self.bad[_BATCH_REFUSALS.get(str(exc), "batch")] += 1
            return None
        if batch.refused:
            self.bad["batch_entry"] += batch.refused
        return batch

    def _near_seq(self) -> int:
        """The seq a lone neighbour's short wire seq is unwrapped near: the newest of the robots here."""
        return int(self.nodes.seq.max()) if len(self.nodes.seq) else 0

    def _take(self, src: int, sample: Sample[C], size: int) -> None:
        now = self.clock()
        self.counters["received"] += int(np.count_nonzero(sample.sent))
        self.counters["bytes_received"] += size
        self.sync.on_message(src, self._chain.take(src, sample), now)
        if not self.sync.started and self.config.start_on_message:
            self.sync.start(now)
            self._wake.set()
        elif self.sync.unblocked:
            self._wake.set()

    def _on_control(self, rid: int, payload: bytes) -> None:
        if rid not in self._own:
            return
        control = decode_control(
            payload, self._loss.get(rid, MessageLoss()).probability, self._delay.get(rid, 0.0)
        )
        if control is None:
            self.bad["control"] += 1
            return
        loss = self._loss.setdefault(rid, MessageLoss(0.0, rid))
        loss.probability = control.loss
        self._delay[rid] = control.delay
        if control.seed is not None:
            loss.reseed(control.seed * 1_000_003 + rid)
        if control.kill or control.stop:  # the robot's task ends as a crashed one would
            self._killed.add(rid)
            self._pending.add(rid)
            self._wake.set()

    # --- the loop -------------------------------------------------------------------------------------------

    async def run(self) -> str:
        self.net.bind(self._on_batch, self._on_state, self._on_run, self._on_alive, self._on_control)
        self.sensors.bind(self._on_sensed)
        self.net.warm()  # long before the first round: the link has sent them on by then
        await self.sensors.wait_ready()
        if not self._apply_readings(set(self._own)):
            return "removed"
        self._check_fit()
        self.net.announce()  # first: the processes starting beside this one wait for it too
        await self._accounted(ACCOUNT_WAIT)
        self._route()
        self.ready.set()
        try:
            await self._loop()
        finally:
            self._wake.disarm()
        return self._stop or "removed"

    async def _accounted(self, wait: float) -> None:
        """Until every remote neighbour is known to speak in a batch or alone (its batch token or its
        own token is seen), at most `wait` seconds: a neighbour of unknown source is watched on its
        own key, a subscription per robot, and processes starting side by side announce themselves
        within moments of each other."""
        _, heard = self._heard()
        remote = np.array(sorted(heard), np.int64)
        try:
            async with asyncio.timeout(wait):
                while any(j not in self._alive for j in self._announced.alone(remote).tolist()):
                    self._wake.clear()
                    await self._wake.wait()
        except TimeoutError:
            pass

    def _on_sensed(self, changed: set[int]) -> None:
        self._pending |= changed
        self._wake.set()

    def _apply_readings(self, changed: set[int]) -> bool:
        """Take the changed readings (a robot with none has left the world); False once none is left."""
        readings = self.sensors.readings()
        self._reports.stale = True
        ids = set(self.nodes.ids.tolist())
        for rid in sorted(changed & (ids | self._own)):
            reading = readings.get(rid)
            if reading is None or rid in self._killed:
                if rid in ids:
                    self._leave(rid)
                    ids.discard(rid)
            elif rid in ids:
                self.nodes.set_reading(rid, self._way.planned(rid, reading))
        return bool(len(self.nodes.ids))

    def _leave(self, rid: int) -> None:
        """Robot rid is no longer hosted (removed from the world, or killed): its state goes with it,
        and the process's batches and report batches no longer list it."""
        self.nodes.remove(rid)
        if rid in self._killed:
            self.net.gone(rid)
        self._held.clear(np.array([rid], np.int64))
        # positions moved: the others hear this round's local messages from what is held (a round older)
        self._last = None

    async def _loop(self) -> None:
        sync = self.sync
        while self._stop is None:
            self.net.poll()
            now = self.clock()
            if self._pending:
                pending, self._pending = self._pending, set()
                if not self._apply_readings(pending | self._killed):
                    self._stop = "killed" if self._killed else "removed"
                    break
                self._route()
            elif self._reroute:
                self._route()
            if sync.ready(now):
                await self._step(now)
                await asyncio.sleep(0)
                continue
            if sync.repeat_due(now):
                self.counters["repeats"] += 1
                self._publish(now, repeat=True)
            deadline = sync.deadline(now)
            if self.net.poll():
                continue
            self._wake.clear()
            self._wake.arm(deadline, now)
            await self._wake.wait()

    async def _step(self, now: float) -> None:
        nodes, held = self.nodes, self._held
        rnd, inbox = self.sync.advance(now, self._sources)
        self._hold(self._checked_inbox(inbox))
        before = None
        if self._last is not None and len(self._last_sent) == len(nodes.ids):
            before = self._heard_own(self._last)
            held.put_own(nodes.ids, self._last_sent, before, touched=nodes.touched)  # (_last's step's)
        heard, msgs, changed = held.table(self._top)
        out = self._core_step(heard, msgs, changed)
        sent = drawn_sends(len(nodes.ids), nodes.position, self._loss, self._own)
        self.counters["lost"] += int(np.count_nonzero(~sent))
        late = self._late.late(nodes.ids, sent, lambda: self._heard_own(out), lambda: before)
        if self._chain.partial:  # robots that hear rows not all held yet (delta.py Chain) are not settled
            late = hearing(self._chain.partial, self._announced.his, nodes.nbr, nodes.off, late)
        self._last, self._last_sent = out, sent
        self._stepped(rnd, out)
        self._encode(rnd, out, sent)
        delay = max(self._delay.values(), default=0.0)
        if delay:
            await asyncio.sleep(delay)
            now = self.clock()
        self._publish(now)
        self.counters["rounds"] += 1
        self._reports.report(rnd, self._report_rows(out), lambda k: self._report_of(out, k, rnd), now, late)

    def _hold(self, inbox: dict[int, Sample[C]]) -> None:
        """Every source's rows of the round into what is held. A source no longer watched (its process
        vanished: its robots now count as robots alone, silent) or dropped is heard no more, so what it
        said goes too."""
        held, chain = self._held, self._chain
        for src in self._sources | self._source_ids.keys():
            sample = inbox.get(src) if src in self._sources else None
            before = self._source_ids.get(src)
            if sample is None:
                if before is not None:
                    held.clear(before)
                    del self._source_ids[src]
                    chain.forget(src)
                continue
            self._source_ids[src], gone = members(before, sample)
            if len(gone):
                held.clear(gone)
            held.put(sample.ids, sample.sent, sample.msgs)
            chain.held(src, sample.round)
            self._relay_from(sample)

    def _encode(self, rnd: int, out: R, sent: Bools) -> None:
        ids = self.nodes.ids
        self._payloads = []
        for run in self._spans:
            lo, hi = run
            a, b = np.searchsorted(ids, lo), np.searchsorted(ids, hi, side="right")
            if b <= a:
                continue
            if lo == hi:  # a lone robot: its own key, its own message (signed: its envelope)
                if sent[a]:
                    self._payloads.append((run, self._lone_payload(int(a), rnd, out)))
                continue
            self._payloads.append((run, self._run_payload(rnd, np.arange(a, b), sent, out)))
        self.counters["sent"] += int(np.count_nonzero(sent))

    def _publish(self, now: float, *, repeat: bool = False) -> None:
        self.sync.sent(now, repeat=repeat)
        for run, payload in self._payloads:
            self.net.publish_state(run, payload)

    def statistics(self) -> Stats:
        s, c = self.sync.counters, self.counters
        bad = self.bad + Counter(self.net.refused) + Counter(sensor_refusals(self.sensors))
        return Stats(
            c["sent"], c["repeats"], c["lost"], c["received"], c["bytes_received"], sum(bad.values()),
            s["duplicate"], s["stale"], s["dropped_timeout"], s["dropped_liveliness"], s["rejoined"],
            s["jumps"], None, dict(bad) or None,
        )  # fmt: skip

    def close(self) -> None:
        self.net.close()
        self.sensors.close()

    # --- what each model does its own way ------------------------------------------------------------------

    def _begin(self, ids: list[int], mission: Mission) -> tuple[N, Held[C]]:
        """The batch core of robots `ids` and the table of what they hear (and what else the model
        keeps)."""
        raise NotImplementedError

    def _batch_sample(self, run: Run, payload: bytes) -> Sample[C] | None:
        """A batch of run's publisher as a sample; None (counted in bad) if refused."""
        raise NotImplementedError

    def _state_sample(self, j: int, payload: bytes) -> Sample[C] | None:
        """Robot j's message (it speaks alone) as a sample of one; None (counted) if refused."""
        raise NotImplementedError

    def _checked_inbox(self, inbox: dict[int, Sample[C]]) -> dict[int, Sample[C]]:
        """The round's inbox as it may be held (signed mode, paper: its claims checked)."""
        return inbox

    def _heard_own(self, out: R) -> C:
        """What this process's robots hear of each other from the previous round."""
        raise NotImplementedError

    def _core_step(self, heard: Bools, msgs: C, changed: Ints) -> R:
        """The batch core's round on what is held (by sender id) and the senders whose rows changed."""
        raise NotImplementedError

    def _stepped(self, rnd: int, out: R) -> None:
        """After round rnd's step, before its batch is encoded (signed mode, paper: its own rows kept)."""

    def _report_rows(self, out: R) -> ReportRows:
        raise NotImplementedError

    def _report_of(self, out: R, k: int, rnd: int) -> Any:
        """Robot k's report of the round (a robot alone between gaps reports on its own key)."""
        raise NotImplementedError

    def _run_payload(self, rnd: int, rows: Ints, sent: Bools, out: R) -> bytes:
        """The batch of this round's rows `rows` (positions in nodes.ids, a run of ids)."""
        raise NotImplementedError

    def _lone_payload(self, k: int, rnd: int, out: R) -> bytes:
        """A robot of this process between gaps of its ids speaks alone: its message, or its envelope."""
        raise NotImplementedError

    def _check_fit(self) -> None:
        """Raise UnfitMission if the robots' first readings cannot plan the mission."""

    def _route_signed(self, heard: set[int], lone: Ints) -> None:
        """What signed mode works out from the edges, once they change (the paper's claim checks);
        `lone`: the remote robots heard that speak alone, ascending."""

    def _relay_from(self, sample: Sample[C]) -> None:
        """Signed mode: keep what a sample vouches for, once it is held (the paper's proofs)."""


def packed_kind(mission: Mission) -> type[Packed[Any, Any, Any]]:
    """The packed process of the mission's cost model (its `packed` part)."""
    kind: type[Packed[Any, Any, Any]] = model_part(model_of(mission), lambda p: p.packed)
    return kind


# a refused batch's counter, by BatchError's message (any other: "batch")
_BATCH_REFUSALS = {"signature": "batch_signature", "signer": "batch_signer", "unsigned": "batch_unsigned"}
ACCOUNT_WAIT = 10.0  # [s] for the sources of a process's neighbours to announce themselves at start
