"""The robots of one packed agent process, stepped as one batch (agent/core/paper/batch.py) over Zenoh.

A process hosting K robots runs one alpha-synchronizer whose peers are the *sources* of its robots'
neighbours: other packed processes (each publishes one columnar batch per round on its batch key,
agent/core/paper/batch_wire.py) and robots alone in their process (state/<id>). Round r+1 starts once every
source it waits for has sent round r (or was dropped), the same rules as a robot's own synchronizer
with processes in place of robots (agent/core/synchronizer.py). Every hosted robot then steps on the
messages its own neighbours sent: remote ones from the sources' batches, local ones from this
process's previous round, in memory. A robot's round still uses only its own reading and its
neighbours' messages; the process only keeps its robots in step with each other.

What a robot alone in its process does per message, this does per batch: decode (a few numpy views),
file it with the synchronizer, gather the rows onto the robots' edges, step, encode one batch.

The mission's cost model chooses the batch core: PackedAgents steps BatchNodes (the paper's model),
PackedSwept steps BatchSwept (agent/core/swept/batch.py, the swept model: per heading bin, the beams
in every row, versions 3 and 4 of the batch); `packed_kind` picks one. Both share everything but
the core, the wire and the reports (_Packed). Signed swept batches are signed and tokened like the
paper's, without claim evidence (docs/security.md, limits).
"""

from __future__ import annotations

import asyncio
import bisect
import time
from collections import Counter
from collections.abc import Callable, Iterable
from typing import Any, Generic, NamedTuple, TypeVar

import numpy as np

from agent.batch_signing import BatchSigner
from agent.core.batch_frame import BatchError
from agent.core.columns import NONE, Bools, Floats, Inbox, Ints, same_floats
from agent.core.models import model_of, model_part
from agent.core.paper.batch import BatchNodes, Messages, Round
from agent.core.paper.batch_evidence import ADMITTED, REASONS, Claims, Codes, Proofs, check_claims, no_proofs
from agent.core.paper.batch_wire import Evidence, StateBatch, decode_batch, encode_batch
from agent.core.paper.evidence import Advert, check_claim
from agent.core.paper.wire import decode, encode
from agent.core.swept import wire as swept_wire
from agent.core.swept.batch import BatchSwept, SweptColumns, SweptInbox, SweptRound
from agent.core.swept.batch_wire import SweptBatch, decode_swept_batch, encode_swept_batch, on_the_wire
from agent.core.swept.node import SweptReport
from agent.core.synchronizer import AlphaSynchronizer
from agent.core.types import Mission, NodeReport
from agent.core.wire import WireError, is_state_batch
from agent.interfaces import BatchTransport, BulkSensors, Run
from agent.keys import id_spans
from agent.loss import MessageLoss
from agent.messages import ChangeRound, Stats, encode_report
from agent.report_batch import Bins, ReportBatcher
from agent.runtime import AgentConfig, UnfitMission, Wake, decode_control
from agent.signing import Envelope, Proof, Token, encode_core, encode_envelope

C = TypeVar("C", Messages, SweptColumns)  # what robots say, as columns (the model's)
N = TypeVar("N", BatchNodes, BatchSwept)  # the batch core
R = TypeVar("R", Round, SweptRound)  # what its round gives
B = TypeVar("B", StateBatch, SweptBatch)  # a decoded batch


class Sample(NamedTuple, Generic[C]):
    """One source's messages of one round: a batch, or a lone robot's message as a batch of one."""

    round: int
    ids: Ints
    sent: Bools
    msgs: C
    batch: StateBatch | None = None  # signed mode, paper model: the checked batch it came in
    envelope: Envelope | None = None  # signed mode, paper model: the lone robot's envelope


class _Held(Generic[C]):
    """The newest message this process holds from every robot it hears, by robot id (columns), and
    which robots' rows changed since the last round took them (step_held of the batch core)."""

    def __init__(self, empty: Callable[[int], C]) -> None:
        self._empty: Callable[[int], C] = empty  # columns of n rows that hold nothing
        self.heard: Bools = np.zeros(0, bool)
        self.msgs: C = empty(0)
        self._changed: list[Ints] = []
        self.version = 0  # counts the changes of what is held

    def _fit(self, top: int) -> None:
        n = len(self.heard)
        if top < n:
            return
        size = max(top + 1, 2 * n)
        grown = self._empty(size)
        if n:
            grown.put(slice(0, n), self.msgs)
        heard = np.zeros(size, bool)
        heard[:n] = self.heard
        self.heard, self.msgs = heard, grown

    def put(self, ids: Ints, sent: Bools, msgs: C) -> None:
        if len(ids) == 0:
            return
        self._fit(int(ids[-1]))
        rows = np.flatnonzero(sent)
        at = ids[rows]
        new = msgs.take(rows)
        moved = ~self.heard[at] | self.msgs.take(at).differs(new)
        if np.any(moved):
            self._changed.append(at[moved])
            self.version += 1
        self.heard[at] = True
        self.msgs.put(at, new)

    def clear(self, ids: Ints) -> None:
        ids = ids[ids < len(self.heard)]
        self._changed.append(ids[self.heard[ids]])
        self.version += 1
        self.heard[ids] = False

    def table(self, top: int) -> tuple[Bools, C, Ints]:
        """Everything held, by robot id (at least up to `top`): whether heard and what, and the robots
        whose rows changed since the last call."""
        self._fit(top)
        changed = np.concatenate(self._changed) if self._changed else np.zeros(0, np.int64)
        self._changed = []
        return self.heard, self.msgs, changed


class _Packed(Generic[N, C, R]):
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
    ) -> None:
        self.net, self.sensors, self.clock = net, sensors, clock
        self.signer = signer  # signed mode (agent/batch_signing.py): batches signed and checked
        self.config = config = config or AgentConfig()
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
        self._held: _Held[C] = held
        self._last: R | None = None  # the previous round's outcome, by position in nodes.ids
        self._last_sent: Bools = np.zeros(0, bool)
        self._wake = Wake()
        self._stop: str | None = None
        self._loss: dict[int, MessageLoss] = {}  # fault injection per robot
        self._delay: dict[int, float] = {}
        self._killed: set[int] = set()
        self._payloads: list[tuple[Run, bytes]] = []  # this round's, for repeats
        # sources (_source_of): a remote batch run lo..hi as ~lo, a lone remote robot by its id
        self._announced: dict[int, int] = {}  # lo -> hi of remote runs with a batch token
        self._los: list[int] = []  # sorted keys of _announced
        self._sources: frozenset[int] = frozenset()
        self._source_ids: dict[int, Ints] = {}  # a source's robots in its latest sample
        self._watched: dict[int, Run] = {}  # source -> what the transport watches for it
        self._alive: set[int] = set()  # robot tokens present
        self._reports: _Reporter[N, C, R] = _Reporter(self)
        self._pending: set[int] = set()  # robots whose reading changed since the last round
        self._routed = False  # readings known: neighbours (and so sources) can be worked out
        self._top = 0

    # --- control from outside ----------------------------------------------------------------------------

    def start(self) -> None:
        self.sync.start(self.clock())
        self._wake.set()

    def stop(self, why: str = "stopped") -> None:
        self._stop = why
        self._wake.set()

    # --- sources --------------------------------------------------------------------------------------------

    def _source_of(self, j: int) -> int:
        """The source robot j speaks through: ~lo (a negative id) for the remote run lo..hi that holds
        it, j itself for a robot alone (run and robot ids never collide in the synchronizer)."""
        k = bisect.bisect_right(self._los, j) - 1
        if k >= 0 and j <= self._announced[self._los[k]]:
            return ~self._los[k]
        return j

    def _feed_of(self, src: int) -> Run:
        """What the transport watches for a source: the run's batch, or (j, j) robot j's state."""
        return (~src, self._announced[~src]) if src < 0 else (src, src)

    def _heard(self) -> tuple[set[int], set[int]]:
        """(every robot the hosted robots hear, those of them hosted elsewhere)."""
        _, nbr = self.nodes.edges()
        heard = {int(j) for j in np.unique(nbr)}
        return heard, heard - self._own

    def _route(self) -> None:
        """Watch exactly the sources of the hosted robots' neighbours; tell the synchronizer."""
        heard, remote = self._heard()
        self._top = max(heard, default=0)  # the largest id a robot hears: the held table reaches it
        if self.signer is not None:
            self._route_signed(heard, remote)
        # Rounds back to back only for a process whose robots hear nobody outside it: one that waits
        # for sources not yet heard (or never to be: robots alone that are silent) idles like a robot.
        self.sync.busy_alone = bool(heard) and not remote
        sources = frozenset(self._source_of(j) for j in remote)
        want = {src: self._feed_of(src) for src in sources}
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
        if present:
            self._announced[lo] = hi
        else:
            self._announced.pop(lo, None)
        self._los = sorted(self._announced)
        if self._routed:
            self._route()
        self.sync.on_liveliness(~lo, present, self.clock())
        self._wake.set()

    def _on_alive(self, j: int, present: bool) -> None:
        if present:
            self._alive.add(j)
        else:
            self._alive.discard(j)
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
        """A batch decoded (signed mode: opened, its rows without a token dropped); None if refused
        whole. Refusals are counted."""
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
        self.sync.on_message(src, sample, now)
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
        _, remote = self._heard()
        try:
            async with asyncio.timeout(wait):
                while any(self._source_of(j) == j and j not in self._alive for j in remote):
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
        ids = self._hosted()
        for rid in sorted(changed & (ids | self._own)):
            reading = readings.get(rid)
            if reading is None or rid in self._killed:
                if rid in ids:
                    self._leave(rid)
                    ids.discard(rid)
            elif rid in ids:
                self.nodes.set_reading(rid, reading)
        return bool(len(self.nodes.ids))

    def _hosted(self) -> set[int]:
        return set(self.nodes.ids.tolist())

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
        if self._last is not None and len(self._last_sent) == len(nodes.ids):
            held.put(nodes.ids, self._last_sent, self._heard_own(self._last))
        heard, msgs, changed = held.table(self._top)
        out = self._core_step(heard, msgs, changed)
        sent = np.ones(len(nodes.ids), bool)
        for rid, loss in self._loss.items():
            if loss and rid in self._own:
                try:
                    k = nodes.position(rid)
                except KeyError:
                    continue
                if loss.lost():
                    sent[k] = False
        self.counters["lost"] += int(np.count_nonzero(~sent))
        self._last, self._last_sent = out, sent
        self._stepped(rnd, out)
        self._encode(rnd, out, sent)
        delay = max(self._delay.values(), default=0.0)
        if delay:
            await asyncio.sleep(delay)
            now = self.clock()
        self._publish(now)
        self.counters["rounds"] += 1
        self._reports.report(rnd, self._report_rows(out), lambda k: self._report_of(out, k, rnd), now)

    def _hold(self, inbox: dict[int, Sample[C]]) -> None:
        """Every source's rows of the round into what is held. A source no longer watched (its process
        vanished: its robots now count as robots alone, silent) or dropped is heard no more, so what it
        said goes too."""
        held = self._held
        for src in self._sources | self._source_ids.keys():
            sample = inbox.get(src) if src in self._sources else None
            before = self._source_ids.get(src)
            if sample is None:
                if before is not None:
                    held.clear(before)
                    del self._source_ids[src]
                continue
            if before is not None and not np.array_equal(before, sample.ids):
                held.clear(np.setdiff1d(before, sample.ids))
            self._source_ids[src] = sample.ids
            held.put(sample.ids, sample.sent, sample.msgs)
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

    def _tokens(self, seq: Ints) -> list[Token]:
        """Signed mode: the goal's tokens of these seqs (those this process holds or issues)."""
        signer = self.signer
        assert signer is not None
        return [t for s in np.unique(seq[seq > 0]).tolist() if (t := signer.token(s)) is not None]

    def _publish(self, now: float, *, repeat: bool = False) -> None:
        self.sync.sent(now, repeat=repeat)
        for run, payload in self._payloads:
            self.net.publish_state(run, payload)

    def statistics(self) -> Stats:
        s, c = self.sync.counters, self.counters
        return Stats(
            c["sent"], c["repeats"], c["lost"], c["received"], c["bytes_received"],
            sum(self.bad.values()) + sum(self.net.refused.values()),
            s["duplicate"], s["stale"], s["dropped_timeout"], s["dropped_liveliness"], s["rejoined"],
            s["jumps"], None, dict(self.bad + Counter(self.net.refused)) or None,
        )  # fmt: skip

    def close(self) -> None:
        self.net.close()
        self.sensors.close()

    # --- what each model does its own way ------------------------------------------------------------------

    def _begin(self, ids: list[int], mission: Mission) -> tuple[N, _Held[C]]:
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

    def _report_rows(self, out: R) -> _ReportRows:
        raise NotImplementedError

    def _report_of(self, out: R, k: int, rnd: int) -> NodeReport | SweptReport:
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

    def _route_signed(self, heard: set[int], remote: set[int]) -> None:
        """What signed mode works out from the edges, once they change (the paper's claim checks)."""

    def _relay_from(self, sample: Sample[C]) -> None:
        """Signed mode: keep what a sample vouches for, once it is held (the paper's proofs)."""


class PackedAgents(_Packed[BatchNodes, Messages, Round]):
    """The paper model's robots of one process (BatchNodes), with the claim checks of signed mode."""

    def _begin(self, ids: list[int], mission: Mission) -> tuple[BatchNodes, _Held[Messages]]:
        # signed mode
        self._hears: Bools = np.zeros(0, bool)  # by robot id: does a hosted robot hear it
        self._hosts: Bools = np.zeros(0, bool)  # by robot id: is it hosted here
        self._edge_keys: Ints = np.zeros(0, np.int64)  # (hosted id, neighbour id) of every edge, sorted
        self._lone: Ints = np.zeros(0, np.int64)  # remote robots heard that speak alone, sorted
        self._cert_rows: Ints = np.zeros(0, np.int64)  # positions of the hosted robots that hear one
        self._said: dict[int, _Said] = {}  # this process's rows by round
        self._said_version = 0  # counts the rounds whose rows differ from the round before's
        self._route_version = 0  # counts the changes of the readings' edges
        self._relay: dict[int, Proof] = {}  # remote robot -> the signed core of what is held from it
        self._checked: dict[int, Sample] = {}  # source -> its sample whose claims were checked last
        self._verdicts: dict[int, _Verdicts] = {}  # source -> its last batch's verdicts, and on what
        self._held_before = Messages.empty(0)  # the held rows before the previous step's
        self._held_before_version = -1
        return model_of(mission).batch(ids, mission), _Held(Messages.empty)

    def _route_signed(self, heard: set[int], remote: set[int]) -> None:
        owner, nbr = self.nodes.edges()
        self._hears = _mask(heard)
        self._hosts = _mask(self.nodes.ids.tolist())
        self._edge_keys = np.sort(self.nodes.ids[owner] * _SPAN + nbr)
        self._lone = np.array(sorted(j for j in remote if self._source_of(j) == j), np.int64)
        self._cert_rows = np.unique(owner[np.isin(nbr, self._lone)])
        self._route_version += 1

    # --- the paper model's core, wire and reports ------------------------------------------------------

    def _batch_sample(self, run: Run, payload: bytes) -> Sample[Messages] | None:
        batch = self._open(
            payload, run, decode_batch, None if self.signer is None else self.signer.reader.open
        )
        if batch is None:
            return None
        signed = None if self.signer is None else batch
        return Sample(batch.round, batch.ids, batch.sent, batch.msgs, signed)

    def _state_sample(self, j: int, payload: bytes) -> Sample[Messages] | None:
        seq = self._near_seq()
        env = None
        try:
            if self.signer is None:
                msg = decode(payload, self.sync.near_round, seq)
            else:
                env = self.signer.reader.verifier.open(payload, j, self.sync.near_round, seq)
                msg = env.advert.msg
                if env.token is not None:
                    self.signer.reader.take_token(env.token)
        except WireError as exc:
            self.bad[exc.reason] += 1
            return None
        msgs, sent = Messages.of([msg])
        return Sample(msg.round, np.array([j], np.int64), sent, msgs, None, env)

    def _checked_inbox(self, inbox: dict[int, Sample[Messages]]) -> dict[int, Sample[Messages]]:
        if self.signer is not None:
            self._check_inbox(inbox)
        return inbox

    def _heard_own(self, out: Round) -> Messages:
        return out.said

    def _core_step(self, heard: Bools, msgs: Messages, changed: Ints) -> Round:
        return self.nodes.step_held(Inbox(heard, msgs), changed)

    def _stepped(self, rnd: int, out: Round) -> None:
        if self.signer is None:
            return
        nodes = self.nodes
        last = self._said.get(rnd - 1)
        if last is None or not np.array_equal(last.ids, nodes.ids) or np.any(last.said.differs(out.said)):
            self._said_version += 1
        self._said = {r: v for r, v in self._said.items() if r > rnd - _OWN_ROUNDS}
        self._said[rnd] = _Said(nodes.ids, out.said, out.next_hop, self._said_version)

    def _run_payload(self, rnd: int, rows: Ints, sent: Bools, out: Round) -> bytes:
        ids, said = self.nodes.ids[rows], out.said.take(rows)
        if self.signer is None:
            return encode_batch(rnd, ids, sent[rows], said)
        evidence = self._evidence(rnd, rows, out)
        return encode_batch(rnd, ids, sent[rows], said, evidence, self.signer.sign_batch)

    def _report_rows(self, out: Round) -> _ReportRows:
        said = out.said
        return _ReportRows(said.cls, out.gamma, said.theta, said.cost, out.next_hop, out.hops, said.seq,
                           said.request, None)  # fmt: skip

    def _report_of(self, out: Round, k: int, rnd: int) -> NodeReport:
        return out.report(self.nodes, k, rnd)

    # --- signed mode ----------------------------------------------------------------------------------

    def _check_inbox(self, inbox: dict[int, Sample]) -> None:
        """Check the claims of every new sample of the round's inbox before any is held: a claim
        through a robot of a third process is checked against what was held from it until now."""
        for src, sample in inbox.items():
            if self._checked.get(src) is sample:
                continue
            self._checked[src] = sample
            if sample.batch is not None:
                self._check_batch(src, sample, sample.batch)
            elif sample.envelope is not None:
                self._check_lone(sample, sample.envelope)
        if self._held_before_version != self._held.version:
            self._held_before, self._held_before_version = self._held.msgs.copy(), self._held.version

    def _refuse(self, sample: Sample, rows: Ints, codes: Codes) -> None:
        """Rows refused (a verdict other than admitted) offer no route; counted by reason."""
        bad = codes != ADMITTED
        if not np.any(bad):
            return
        for code, n in enumerate(np.bincount(codes[bad], minlength=len(VERDICTS)).tolist()):
            if n:
                self.bad[str(VERDICTS[code])] += n
        at = rows[bad]
        sample.msgs.cost[at], sample.msgs.hops[at] = np.nan, 0

    def _check_lone(self, sample: Sample, env: Envelope) -> None:
        signer = self.signer
        assert signer is not None
        claim, proof = env.advert, env.proof
        if proof is None or claim.next_hop is None or claim.msg.cost is None:
            reason = check_claim(claim, None, signer.reader.goal)
        else:
            reason = self._carried(claim, proof)
        self._refuse(sample, np.zeros(1, np.int64), np.array([VERDICTS.index(reason)], np.int8))

    def _proof_genuine(self, proof: Proof, j: int) -> bool:
        """Is proof robot j's signed core? Held directly from j (its own key), or verified."""
        held = self._relay.get(j)
        assert self.signer is not None
        return (held is not None and held.core == proof.core) or self.signer.reader.verifier.core_ok(proof, j)

    def _check_batch(self, src: int, sample: Sample, batch: StateBatch) -> None:
        """The claims of the rows this process's robots hear (agent/core/paper/batch_evidence.py), each by
        where its next hop is: a robot alone (the proof the row carries), here (this process's own
        rows of the round before the batch's, or the one before), the row's own signer (vouched), a
        third process whose rows are held (those, as held over the last two rounds); else the
        sender's signed word."""
        assert batch.evidence is not None
        ev, held = batch.evidence, self._held
        rows = np.flatnonzero(sample.sent & _lookup(self._hears, sample.ids))
        if not len(rows):
            return
        m, n, rnd = sample.msgs, len(rows), sample.round
        nxt = ev.next_hop[rows]
        claims = Claims(
            sample.ids[rows], np.full(n, rnd, np.int64), m.cost[rows], m.hops[rows], m.seq[rows], nxt
        )
        # The same claims against the same proofs as the source's last batch (a quiet swarm): the same
        # verdicts, without working them out again.
        basis = (*(self._said[r].version if r in self._said else -1 for r in (rnd - 1, rnd - 2)),
                 held.version, self._held_before_version, self._route_version)  # fmt: skip
        last = self._verdicts.get(src)
        if last is not None and last.holds(basis, rows, claims, ev):
            self._refuse(sample, rows, last.codes)
            return
        codes = self._verdicts_of(sample, rows, claims, ev)
        self._verdicts[src] = _Verdicts(basis, rows, claims, ev.proofs, codes)
        self._refuse(sample, rows, codes)

    def _verdicts_of(self, sample: Sample, rows: Ints, claims: Claims, ev: Evidence) -> Codes:
        signer = self.signer
        assert signer is not None
        reader, held, rnd, n, nxt = signer.reader, self._held, sample.round, len(rows), claims.next_hop
        carried = np.zeros(n, bool)
        if ev.proofs:
            carried = np.isin(claims.sender, np.fromiter(ev.proofs, np.int64, len(ev.proofs)))
        own = ~carried & _lookup(self._hosts, nxt)
        same = ~carried & ~own & (reader.signer_of(nxt) == reader.signer_of(claims.sender[:1]))
        alone = ~carried & ~own & ~same & _lookup(reader.alone, nxt)
        third = ~carried & ~own & ~same & ~alone & _lookup(held.heard, nxt)
        proofs = no_proofs(n)
        self._own_proofs(proofs, claims, own, rnd - 1)
        _held_proofs(proofs, claims, third, held.msgs)
        codes = check_claims(claims, proofs, reader.goal)
        codes[~(carried | own | alone | third) & (codes == _NO_PROOF)] = ADMITTED  # vouched, or its word
        retry = (own | third) & (codes != ADMITTED)
        if np.any(retry):  # a claim that used a row a round older
            proofs = no_proofs(n)
            self._own_proofs(proofs, claims, own & retry, rnd - 2)
            _held_proofs(proofs, claims, third & retry, self._held_before)
            codes[retry & (check_claims(claims, proofs, reader.goal) == ADMITTED)] = ADMITTED
        for e in np.flatnonzero(carried).tolist():
            i = int(claims.sender[e])
            claim = Advert(i, sample.msgs.message(int(rows[e]), rnd), int(nxt[e]), frozenset())
            codes[e] = VERDICTS.index(self._carried(claim, Proof(*ev.proofs[i])))
        return codes

    def _own_proofs(self, proofs: Proofs, claims: Claims, mask: Bools, rnd: int) -> None:
        """This process's own rows of round rnd as the proofs of the claims `mask` routed through them."""
        said_of = self._said.get(rnd)
        if said_of is None or not len(said_of.ids) or not len(self._edge_keys) or not np.any(mask):
            return
        ids, said = said_of.ids, said_of.said
        sub = np.flatnonzero(mask)
        nxt = claims.next_hop[sub]
        pos = np.clip(np.searchsorted(ids, nxt), 0, len(ids) - 1)
        keys = nxt * _SPAN + claims.sender[sub]
        at = np.clip(np.searchsorted(self._edge_keys, keys), 0, len(self._edge_keys) - 1)
        proofs.present[sub], proofs.sender[sub], proofs.round[sub] = ids[pos] == nxt, nxt, rnd
        proofs.cost[sub], proofs.hops[sub], proofs.seq[sub] = said.cost[pos], said.hops[pos], said.seq[pos]
        proofs.hears[sub] = self._edge_keys[at] == keys

    def _carried(self, claim: Advert, proof: Proof) -> str | None:
        """check_claim on the proof a claim carries, then (only if it passes) its signature."""
        signer = self.signer
        assert signer is not None and claim.next_hop is not None
        try:
            evidence = signer.reader.verifier.proof_advert(proof, claim)
        except WireError:
            return "proof_malformed"
        reason = check_claim(claim, evidence, signer.reader.goal)
        if reason is None and not self._proof_genuine(proof, claim.next_hop):
            return "proof_signature"
        return reason

    def _relay_from(self, sample: Sample) -> None:
        """Keep the signed cores of what is now held, for the proofs of the rows routed through them."""
        if sample.envelope is not None:
            env = sample.envelope
            self._relay[env.advert.sender] = Proof(env.core, env.sig)
        elif sample.batch is not None and self._singles and self.signer is not None:
            for rid, (core, sig, _) in self.signer.reader.certs(sample.batch).items():
                self._relay[rid] = Proof(core, sig)

    def _evidence(self, rnd: int, rows: Ints, out: Round) -> Evidence:
        """A batch's evidence: its rows' next hops, the tokens of their seqs, the cores of the robots
        alone they route through, and the certs of its rows that robots alone hear."""
        signer = self.signer
        assert signer is not None
        nxt, seq, ids = out.next_hop[rows], out.said.seq[rows], self.nodes.ids[rows]
        tokens = self._tokens(seq)
        proofs: dict[int, tuple[bytes, bytes]] = {}
        for k in np.flatnonzero(np.isin(nxt, self._lone) if len(self._lone) else []).tolist():
            relay = self._relay.get(int(nxt[k]))
            if relay is not None:
                proofs[int(ids[k])] = (relay.core, relay.sig)
        lo, hi = int(rows[0]), int(rows[-1])
        certs: list[tuple[bytes, bytes]] = [
            self._signed_core(int(k), rnd, out)
            for k in self._cert_rows[(self._cert_rows >= lo) & (self._cert_rows <= hi)].tolist()
        ]
        return Evidence(nxt, [(t.seq, t.sig) for t in tokens], proofs, certs)

    def _signed_core(self, k: int, rnd: int, out: Round) -> Proof:
        """Robot k's round signed on its own (a cert; a robot alone's core)."""
        assert self.signer is not None
        msg = out.said.message(k, rnd)
        j = int(out.next_hop[k])
        core = encode_core(
            int(self.nodes.ids[k]), encode(msg), None if j == NONE else j, self.nodes.neighbors_of(k)
        )
        return self.signer.sign_core(core)

    def _lone_payload(self, k: int, rnd: int, out: Round) -> bytes:
        msg = out.said.message(k, rnd)
        signer = self.signer
        if signer is None:
            return encode(msg)
        token = signer.token(msg.seq) if msg.seq > 0 else None
        j = int(out.next_hop[k])
        return encode_envelope(
            self._signed_core(k, rnd, out), token, None if j == NONE else self._proof_for(j, rnd)
        )

    def _proof_for(self, j: int, rnd: int) -> Proof | None:
        """The signed core of next hop j that this round used: this process's own of the round
        before, or the one held from another."""
        said_of = self._said.get(rnd - 1)
        if said_of is not None and j in self._own:
            ids, said, nxt = said_of.ids, said_of.said, said_of.next_hop
            k = int(np.searchsorted(ids, j))
            try:
                now = self.nodes.position(j)  # (a robot that left since has no reading to name)
            except KeyError:
                return None
            if k < len(ids) and ids[k] == j:
                h = int(nxt[k])
                core = encode_core(j, encode(said.message(k, rnd - 1)), None if h == NONE else h,
                                   self.nodes.neighbors_of(now))  # fmt: skip
                assert self.signer is not None
                return self.signer.sign_core(core)
        return self._relay.get(j)


class PackedSwept(_Packed[BatchSwept, SweptColumns, SweptRound]):
    """The swept model's robots of one process (BatchSwept): per heading bin, the beams in every row.
    Signed mode signs and tokens the batches and envelopes as the paper's; no claim is screened."""

    def _begin(self, ids: list[int], mission: Mission) -> tuple[BatchSwept, _Held[SweptColumns]]:
        nodes = model_of(mission).batch(ids, mission)
        # every robot scans with the same beams: nodes.beams is known once the readings are
        return nodes, _Held(lambda n: SweptColumns.empty(n, nodes.beams))

    def _check_fit(self) -> None:
        self.nodes.edges()  # built from the readings: their beams
        if not self.nodes.beams:  # as a robot alone refuses it (agent/runtime.py)
            ids = self.nodes.ids
            raise UnfitMission(
                f"robots {ids[0]}..{ids[-1]}: the mission plans with the swept model, which needs a range "
                "scan, and these robots' readings have none (docs/scenario-format.md, the scenario's scan)"
            )

    def _batch_sample(self, run: Run, payload: bytes) -> Sample[SweptColumns] | None:
        reader = None if self.signer is None else self.signer.reader
        batch = self._open(payload, run, decode_swept_batch, None if reader is None else reader.open_swept)
        if batch is None:
            return None
        if self._routed and batch.msgs.beams != self.nodes.beams:
            self.bad["batch_beams"] += 1  # another scanner: its beams are not points here
            return None
        return Sample(batch.round, batch.ids, batch.sent, batch.msgs)

    def _state_sample(self, j: int, payload: bytes) -> Sample[SweptColumns] | None:
        near_round, seq = self.sync.near_round, self._near_seq()
        try:
            if self.signer is None:
                msg = swept_wire.decode(payload, near_round, seq)
            else:
                env = self.signer.reader.verifier.open_swept(payload, j, near_round, seq)
                msg = env.msg
                if env.token is not None:
                    self.signer.reader.take_token(env.token)
        except WireError as exc:
            self.bad[exc.reason] += 1
            return None
        msgs, sent = SweptColumns.of([msg])
        return Sample(msg.round, np.array([j], np.int64), sent, msgs)

    def _checked_inbox(self, inbox: dict[int, Sample[SweptColumns]]) -> dict[int, Sample[SweptColumns]]:
        # a sample taken before the readings (beams unknown then) of another scanner is not held
        beams = self.nodes.beams
        return {src: sample for src, sample in inbox.items() if sample.msgs.beams == beams}

    def _heard_own(self, out: SweptRound) -> SweptColumns:
        said = out.said
        costs, hops = on_the_wire(said.costs, said.hops)
        return SweptColumns(costs, hops, said.seq, said.request, said.scan)

    def _core_step(self, heard: Bools, msgs: SweptColumns, changed: Ints) -> SweptRound:
        return self.nodes.step_held(SweptInbox(heard, msgs), changed)

    def _run_payload(self, rnd: int, rows: Ints, sent: Bools, out: SweptRound) -> bytes:
        ids, said = self.nodes.ids[rows], out.said.take(rows)
        if self.signer is None:
            return encode_swept_batch(rnd, ids, sent[rows], said)
        tokens = [(t.seq, t.sig) for t in self._tokens(said.seq)]
        return encode_swept_batch(rnd, ids, sent[rows], said, tokens, self.signer.sign_batch)

    def _lone_payload(self, k: int, rnd: int, out: SweptRound) -> bytes:
        msg = out.said.message(k, rnd)
        state = swept_wire.encode(msg)
        signer = self.signer
        if signer is None:
            return state
        token = signer.token(msg.seq) if msg.seq > 0 else None
        core = encode_core(int(self.nodes.ids[k]), state, None, self.nodes.neighbors_of(k))
        return encode_envelope(signer.sign_core(core), token, None)

    def _report_rows(self, out: SweptRound) -> _ReportRows:
        said = out.said
        hops = np.where(np.isnan(said.costs), NONE, said.hops)
        best, routed = best_bins(said.costs, hops)
        rows = np.arange(len(best))
        return _ReportRows(
            out.cls, out.gamma, out.theta_d,
            np.where(routed, said.costs[rows, best], np.nan),
            np.where(routed, out.next_id[rows, best], NONE),
            np.where(routed, hops[rows, best], NONE),
            said.seq, said.request, Bins(said.costs, out.next_id, out.next_bin, hops),
        )  # fmt: skip

    def _report_of(self, out: SweptRound, k: int, rnd: int) -> SweptReport:
        return out.report(self.nodes, k, rnd)


def best_bins(costs: Floats, hops: Ints) -> tuple[Ints, Bools]:
    """Per robot, SweptReport.node_report's bin: the lowest cost, then the fewest hops, then the lowest
    bin; and whether it has a route at all. costs (n, BINS), NaN: none."""
    c = np.where(np.isnan(costs), np.inf, costs)
    low = c.min(axis=1, initial=np.inf, keepdims=True)
    tied = np.where(c == low, hops, np.iinfo(np.int64).max)
    best: Ints = np.argmin(tied, axis=1)  # the first of the fewest hops: the lowest bin
    routed: Bools = np.isfinite(low[:, 0])
    return best, routed


def packed_kind(mission: Mission) -> type[_Packed[Any, Any, Any]]:
    """The packed process of the mission's cost model (its `packed` part)."""
    kind: type[_Packed[Any, Any, Any]] = model_part(model_of(mission), lambda p: p.packed)
    return kind


_SPAN = np.int64(1) << 32  # (robot id, neighbour id) as one int64 key: ids are below 2**32
_OWN_ROUNDS = 3  # rounds of this process's own rows kept: a neighbour's claim used one of the last two
_NO_PROOF = REASONS.index("no_proof")
VERDICTS = (
    *REASONS,
    "proof_malformed",
    "proof_signature",
)  # a row's verdict by code: the claim rule's, then ours
# a refused batch's counter, by BatchError's message (any other: "batch")
_BATCH_REFUSALS = {"signature": "batch_signature", "signer": "batch_signer", "unsigned": "batch_unsigned"}


class _Said(NamedTuple):
    """This process's rows of one round."""

    ids: Ints
    said: Messages
    next_hop: Ints
    version: int  # PackedAgents._said_version: equal versions, equal rows


class _Verdicts(NamedTuple):
    """The verdicts on one source's batch, and what they were worked out on."""

    basis: tuple[int, ...]  # versions of the own rows, held rows and edges used
    rows: Ints
    claims: Claims
    proofs: dict[int, tuple[bytes, bytes]]
    codes: Codes

    def holds(self, basis: tuple[int, ...], rows: Ints, claims: Claims, ev: Evidence) -> bool:
        """Do these verdicts stand for these claims? (A claim's round only moves its window, which
        moves its proofs' with it.)"""
        a, b = self.claims, claims
        return (
            basis == self.basis
            and np.array_equal(rows, self.rows)
            and np.array_equal(a.sender, b.sender)
            and bool(np.all(same_floats(a.cost, b.cost)))
            and np.array_equal(a.hops, b.hops)
            and np.array_equal(a.seq, b.seq)
            and np.array_equal(a.next_hop, b.next_hop)
            and ev.proofs == self.proofs
        )


def _mask(ids: Iterable[int]) -> Bools:
    """A lookup table by robot id: True for `ids`."""
    ids = np.fromiter(ids, np.int64)
    out = np.zeros(int(ids.max()) + 1 if len(ids) else 0, bool)
    out[ids] = True
    return out


def _lookup(mask: Bools, ids: Ints) -> Bools:
    """mask[ids], False for an id beyond it or none (-1)."""
    inside = (ids >= 0) & (ids < len(mask))
    out: Bools = inside.copy()
    out[inside] = mask[ids[inside]]
    return out


def _held_proofs(proofs: Proofs, claims: Claims, mask: Bools, held: Messages) -> None:
    """Rows held from a third process as the proofs of the claims `mask` routed through them: of the
    round before the claim's, as far as this process knows (held within the last two rounds), and
    whom they hear is not known there (a documented limit)."""
    sub = np.flatnonzero(mask & (claims.next_hop < len(held.cost)))
    nxt = claims.next_hop[sub]
    proofs.present[sub], proofs.sender[sub], proofs.round[sub] = True, nxt, claims.round[sub] - 1
    proofs.cost[sub], proofs.hops[sub], proofs.seq[sub] = held.cost[nxt], held.hops[nxt], held.seq[nxt]
    proofs.hears[sub] = True


ACCOUNT_WAIT = 10.0  # [s] for the sources of a process's neighbours to announce themselves at start

# [s] An unchanged packed process reports at most this often, and in full at most this often: its
# rounds can be milliseconds, and its observers need the rounds only to see it stay quiet.
REPORT_GAP, FULL_GAP = 0.05, 1.0


class _ReportRows(NamedTuple):
    """A round's report columns of every hosted robot, by position (agent/report_batch.py)."""

    cls: Codes
    gamma: Floats
    theta_d: Floats
    cost: Floats  # swept: the best bin's, as SweptReport.node_report
    next_hop: Ints
    hops: Ints
    seq: Ints
    request: Bools
    bins: Bins | None  # the swept model's, per bin


class _Reporter(Generic[N, C, R]):
    """The hosted robots' reports: one report batch per run and round (agent/report_batch.py), and
    a full report every round for a robot alone between gaps of the process's ids."""

    def __init__(self, agents: _Packed[N, C, R]) -> None:
        self.agents: _Packed[N, C, R] = agents
        every, full = agents.config.report_every, agents.config.full_every
        self._batchers = {
            run: ReportBatcher(
                *run, report_every=every, full_every=full, report_gap=REPORT_GAP, full_gap=FULL_GAP
            )
            for run in agents._runs
        }
        self._changes: dict[int, ChangeRound] = {}  # of lone robots
        self._versions: Ints = np.zeros(0, np.int64)
        self._versions_of: Ints | None = None  # the ids _versions is for
        self.stale = True  # readings changed: versions to be looked up again

    def _sense_versions(self, ids: Ints) -> Ints:
        if self.stale or self._versions_of is None or not np.array_equal(self._versions_of, ids):
            versions = self.agents.sensors.versions
            self._versions = np.array([versions.get(rid, -1) for rid in ids.tolist()], np.int64)
            self._versions_of, self.stale = ids, False
        return self._versions

    def report(
        self, rnd: int, cols: _ReportRows, single: Callable[[int], NodeReport | SweptReport], now: float
    ) -> None:
        """Round rnd's report batches of `cols`; `single(k)` is robot k's own report (a robot alone)."""
        a = self.agents
        nodes = a.nodes
        ids, off = nodes.ids, nodes.off
        versions = self._sense_versions(ids)
        stats = a.statistics()
        for run, batcher in self._batchers.items():
            lo, hi = int(np.searchsorted(ids, run[0])), int(np.searchsorted(ids, run[1], side="right"))
            rows = slice(lo, hi)
            payload = batcher.encode(
                rnd, ids[rows], cols.cls[rows], cols.gamma[rows], cols.theta_d[rows], cols.cost[rows],
                cols.next_hop[rows], cols.hops[rows], cols.seq[rows], cols.request[rows],
                off[lo : hi + 1] - off[lo], nodes.nbr[off[lo] : off[hi]], versions[rows], stats, now,
                None if cols.bins is None else cols.bins.take(rows),
            )  # fmt: skip
            if payload is not None:
                a.net.publish_report(run, payload)
        for rid in a._singles:
            try:
                k = nodes.position(rid)
            except KeyError:
                continue
            report = single(k)
            change = self._changes.get(rid)
            if change is None:
                change = self._changes[rid] = ChangeRound()
            version = int(versions[k])
            payload = encode_report(
                report,
                changed=change.see(report),
                sense_version=None if version < 0 else version,
                stats=stats if not self._batchers and rid == a._singles[0] else _NO_STATS,
            )
            a.net.publish_report((rid, rid), payload)


_NO_STATS = Stats(0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, None, None)  # the process's are in its batches
