"""The robots of one packed agent process, stepped as one batch (agent/core/batch.py) over Zenoh.

A process hosting K robots runs one alpha-synchronizer whose peers are the *sources* of its robots'
neighbours: other packed processes (each publishes one columnar batch per round on its batch key,
agent/core/batch_wire.py) and robots alone in their process (state/<id>). Round r+1 starts once every
source it waits for has sent round r (or was dropped), the same rules as a robot's own synchronizer
with processes in place of robots (agent/core/synchronizer.py). Every hosted robot then steps on the
messages its own neighbours sent: remote ones from the sources' batches, local ones from this
process's previous round, in memory. A robot's round still uses only its own reading and its
neighbours' messages; the process only keeps its robots in step with each other.

What a robot alone in its process does per message, this does per batch: decode (a few numpy views),
file it with the synchronizer, gather the rows onto the robots' edges, step, encode one batch.
"""

from __future__ import annotations

import asyncio
import bisect
import time
from collections import Counter
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from agent.batch_signing import BatchSigner
from agent.core.batch import NONE, BatchNodes, Bools, Inbox, Ints, Messages, Round
from agent.core.batch_evidence import ADMITTED, REASONS, Claims, Codes, Proofs, check_claims, no_proofs
from agent.core.batch_wire import BatchError, Evidence, StateBatch, decode_batch, encode_batch
from agent.core.evidence import Advert, check_claim
from agent.core.synchronizer import AlphaSynchronizer
from agent.core.types import Mission
from agent.core.wire import WireError, decode, encode, is_state_batch
from agent.interfaces import BatchTransport, BulkSensors, Run
from agent.keys import id_spans
from agent.loss import MessageLoss
from agent.messages import Stats, encode_report
from agent.report_batch import ReportBatcher
from agent.runtime import AgentConfig, Wake, decode_control
from agent.signing import Envelope, Proof, encode_core, encode_envelope


class Sample(NamedTuple):
    """One source's messages of one round: a batch, or a lone robot's message as a batch of one."""

    round: int
    ids: Ints
    sent: Bools
    msgs: Messages
    batch: StateBatch | None = None  # signed mode: the checked batch it came in
    envelope: Envelope | None = None  # signed mode: the lone robot's envelope


class _Held:
    """The newest message this process holds from every robot it hears, by robot id (columns), and
    which robots' rows changed since the last round took them (BatchNodes.step_held)."""

    def __init__(self) -> None:
        self.heard: Bools = np.zeros(0, bool)
        self.msgs = Messages.empty(0)
        self._changed: list[Ints] = []

    def _fit(self, top: int) -> None:
        n = len(self.heard)
        if top < n:
            return
        size = max(top + 1, 2 * n)
        grown = Messages.empty(size)
        grown.put(slice(0, n), self.msgs)
        heard = np.zeros(size, bool)
        heard[:n] = self.heard
        self.heard, self.msgs = heard, grown

    def put(self, ids: Ints, sent: Bools, msgs: Messages) -> None:
        if len(ids) == 0:
            return
        self._fit(int(ids[-1]))
        rows = np.flatnonzero(sent)
        at = ids[rows]
        new = msgs.take(rows)
        moved = ~self.heard[at] | self.msgs.take(at).differs(new)
        if np.any(moved):
            self._changed.append(at[moved])
        self.heard[at] = True
        self.msgs.put(at, new)

    def clear(self, ids: Ints) -> None:
        ids = ids[ids < len(self.heard)]
        self._changed.append(ids[self.heard[ids]])
        self.heard[ids] = False

    def table(self, top: int) -> tuple[Inbox, Ints]:
        """Everything held, by robot id (at least up to `top`), and the robots whose rows changed
        since the last call."""
        self._fit(top)
        changed = np.concatenate(self._changed) if self._changed else np.zeros(0, np.int64)
        self._changed = []
        return Inbox(self.heard, self.msgs), changed


class PackedAgents:
    """Robots `ids` of one process. `await run()` returns when they all left the world or on stop()."""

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
        self.nodes = BatchNodes(ids, mission)
        self.sync: AlphaSynchronizer[Sample] = AlphaSynchronizer(config.sync)
        self.ready = asyncio.Event()
        self.counters: Counter[str] = Counter()
        self.bad: Counter[str] = Counter()
        self._own = set(ids)
        self._spans = id_spans(ids)  # runs of consecutive ids: a batch each; (id, id): a robot alone
        self._runs = [(lo, hi) for lo, hi in self._spans if hi > lo]
        self._singles = [lo for lo, hi in self._spans if hi == lo]  # between gaps: their own state key
        self._held = _Held()
        self._last: Round | None = None  # the previous round's outcome, by position in nodes.ids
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
        self._reports = _Reporter(self)
        self._pending: set[int] = set()  # robots whose reading changed since the last round
        self._routed = False  # readings known: neighbours (and so sources) can be worked out
        self._top = 0
        # signed mode
        self._hear_ids: Ints = np.zeros(0, np.int64)  # every robot a hosted robot hears, sorted
        self._edge_keys: Ints = np.zeros(0, np.int64)  # (hosted id, neighbour id) of every edge, sorted
        self._lone: Ints = np.zeros(0, np.int64)  # remote robots heard that speak alone, sorted
        self._cert_rows: Ints = np.zeros(0, np.int64)  # positions of the hosted robots that hear one
        self._said: dict[int, tuple[Ints, Messages, Ints]] = {}  # round -> (ids, said, next_hop)
        self._relay: dict[int, Proof] = {}  # remote robot -> the signed core of what is held from it
        self._checked: dict[int, Sample] = {}  # source -> its sample whose claims were checked last
        self._held_before = Messages.empty(0)  # the held rows before the previous step's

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

    def _route_signed(self, heard: set[int], remote: set[int]) -> None:
        owner, nbr = self.nodes.edges()
        self._hear_ids = np.array(sorted(heard), np.int64)
        self._edge_keys = np.sort(self.nodes.ids[owner] * _SPAN + nbr)
        self._lone = np.array(sorted(j for j in remote if self._source_of(j) == j), np.int64)
        self._cert_rows = np.unique(owner[np.isin(nbr, self._lone)])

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
        try:
            if self.signer is None:
                batch = decode_batch(payload, *run)
            else:
                batch, dropped = self.signer.reader.open(payload, run)
                self.bad.update(dropped)
        except BatchError as exc:
            self.bad[_BATCH_REFUSALS.get(str(exc), "batch")] += 1
            return
        if batch.refused:
            self.bad["batch_entry"] += batch.refused
        signed = None if self.signer is None else batch
        self._take(~run[0], Sample(batch.round, batch.ids, batch.sent, batch.msgs, signed), len(payload))

    def _on_state(self, j: int, payload: bytes) -> None:
        seq = int(self.nodes.seq.max()) if len(self.nodes.seq) else 0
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
            return
        msgs, sent = Messages.of([msg])
        self._take(j, Sample(msg.round, np.array([j], np.int64), sent, msgs, None, env), len(payload))

    def _take(self, src: int, sample: Sample, size: int) -> None:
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
        if self.signer is not None:
            self._check_inbox(inbox)
        # Every source held from: a source no longer watched (its process vanished: its robots now
        # count as robots alone, silent) or dropped is heard no more, so what it said goes too.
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
        if self._last is not None and len(self._last_sent) == len(nodes.ids):
            held.put(nodes.ids, self._last_sent, self._last.said)
        table, changed = held.table(self._top)
        out = nodes.step_held(table, changed)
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
        if self.signer is not None:
            self._said = {r: v for r, v in self._said.items() if r > rnd - _OWN_ROUNDS}
            self._said[rnd] = (nodes.ids, out.said, out.next_hop)
        self._encode(rnd, out, sent)
        delay = max(self._delay.values(), default=0.0)
        if delay:
            await asyncio.sleep(delay)
            now = self.clock()
        self._publish(now)
        self.counters["rounds"] += 1
        self._reports.report(rnd, out, now)

    def _encode(self, rnd: int, out: Round, sent: Bools) -> None:
        ids = self.nodes.ids
        self._payloads = []
        for run in self._spans:
            lo, hi = run
            a, b = np.searchsorted(ids, lo), np.searchsorted(ids, hi, side="right")
            if b <= a:
                continue
            if lo == hi:  # a lone robot: its own key, the 24-byte message (signed: its envelope)
                if sent[a]:
                    self._payloads.append((run, self._lone_payload(int(a), rnd, out)))
                continue
            rows = np.arange(a, b)
            said = out.said.take(rows)
            if self.signer is None:
                payload = encode_batch(rnd, ids[rows], sent[rows], said)
            else:
                evidence = self._evidence(rnd, rows, out)
                payload = encode_batch(rnd, ids[rows], sent[rows], said, evidence, self.signer.sign_batch)
            self._payloads.append((run, payload))
        self.counters["sent"] += int(np.count_nonzero(sent))

    # --- signed mode ----------------------------------------------------------------------------------

    def _check_inbox(self, inbox: dict[int, Sample]) -> None:
        """Check the claims of every new sample of the round's inbox before any is held: a claim
        through a robot of a third process is checked against what was held from it until now."""
        for src, sample in inbox.items():
            if self._checked.get(src) is sample:
                continue
            self._checked[src] = sample
            if sample.batch is not None:
                self._check_batch(sample, sample.batch)
            elif sample.envelope is not None:
                self._check_lone(sample, sample.envelope)
        self._held_before = self._held.msgs.copy()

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

    def _check_batch(self, sample: Sample, batch: StateBatch) -> None:
        """The claims of the rows this process's robots hear (agent/core/batch_evidence.py)."""
        signer = self.signer
        assert signer is not None and batch.evidence is not None
        rows = np.flatnonzero(sample.sent & np.isin(sample.ids, self._hear_ids))
        if not len(rows):
            return
        m, n = sample.msgs, len(rows)
        claims = Claims(sample.ids[rows], np.full(n, sample.round, np.int64), m.cost[rows], m.hops[rows],
                        m.seq[rows], batch.evidence.next_hop[rows])  # fmt: skip
        codes = check_claims(claims, no_proofs(n), signer.reader.goal)
        needs = np.flatnonzero(codes == _NO_PROOF)
        if len(needs):
            self._check_proofs(sample, rows, claims, needs, batch.evidence, codes)
        self._refuse(sample, rows, codes)

    def _check_proofs(
        self, sample: Sample, rows: Ints, claims: Claims, needs: Ints, ev: Evidence, codes: Codes
    ) -> None:
        """The verdicts of the rows that need a proof, by where their next hop is: a robot alone (the
        proof they carry), here (this process's own rows of the rounds they may have used), their own
        signer (vouched), another process's held rows; else the sender's signed word."""
        signer = self.signer
        assert signer is not None
        reader, rnd, held = signer.reader, sample.round, self._held
        nxt, senders = claims.next_hop[needs], claims.sender[needs]
        carried = np.isin(senders, np.fromiter(ev.proofs, np.int64, len(ev.proofs)))
        own = ~carried & np.isin(nxt, self.nodes.ids)
        same = ~carried & ~own & (reader.signer_of(nxt) == reader.signer_of(senders))
        alone = ~carried & ~own & ~same & reader.alone[np.clip(nxt, 0, len(reader.alone) - 1)]
        inside = nxt < len(held.heard)
        third = ~carried & ~own & ~same & ~alone & inside & held.heard[np.where(inside, nxt, 0)]
        codes[needs[~(carried | own | alone | third)]] = ADMITTED  # vouched, or on the sender's word
        for e in needs[carried].tolist():
            i, j = int(claims.sender[e]), int(claims.next_hop[e])
            claim = Advert(i, sample.msgs.message(int(rows[e]), rnd), j, frozenset())
            codes[e] = VERDICTS.index(self._carried(claim, Proof(*ev.proofs[i])))
        sub = needs[own]
        if len(sub):
            self._settle(claims, sub, [self._own_proofs(claims, sub, r) for r in (rnd - 1, rnd - 2)], codes)
        sub = needs[third]
        if len(sub):
            self._settle(
                claims, sub, [_held_proofs(claims, sub, m) for m in (held.msgs, self._held_before)], codes
            )

    def _settle(self, claims: Claims, sub: Ints, tries: list[Proofs | None], codes: Codes) -> None:
        """Admitted if any of the proofs tried admits it; else the first try's reason."""
        assert self.signer is not None
        goal = self.signer.reader.goal
        tried = [check_claims(_rows(claims, sub), p, goal) for p in tries if p is not None]
        if tried:
            codes[sub] = np.where(np.any(np.stack(tried) == ADMITTED, axis=0), ADMITTED, tried[0])

    def _own_proofs(self, claims: Claims, sub: Ints, rnd: int) -> Proofs | None:
        """This process's own rows of round rnd as the proofs of claims routed through them."""
        said_of = self._said.get(rnd)
        if said_of is None or not len(said_of[0]) or not len(self._edge_keys):
            return None
        ids, said, _ = said_of
        nxt, sender = claims.next_hop[sub], claims.sender[sub]
        pos = np.clip(np.searchsorted(ids, nxt), 0, len(ids) - 1)
        keys = nxt * _SPAN + sender
        at = np.clip(np.searchsorted(self._edge_keys, keys), 0, len(self._edge_keys) - 1)
        return Proofs(ids[pos] == nxt, nxt, np.full(len(sub), rnd, np.int64), said.cost[pos], said.hops[pos],
                      said.seq[pos], self._edge_keys[at] == keys)  # fmt: skip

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
        tokens = [t for s in np.unique(seq[seq > 0]).tolist() if (t := signer.token(s)) is not None]
        proofs: dict[int, tuple[bytes, bytes]] = {}
        for k in np.flatnonzero(np.isin(nxt, self._lone)).tolist():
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
        """A robot of this process between gaps of its ids speaks alone: its message, or its envelope."""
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
            ids, said, nxt = said_of
            k = int(np.searchsorted(ids, j))
            if k < len(ids) and ids[k] == j:
                h = int(nxt[k])
                core = encode_core(j, encode(said.message(k, rnd - 1)), None if h == NONE else h,
                                   self.nodes.neighbors_of(self.nodes.position(j)))  # fmt: skip
                assert self.signer is not None
                return self.signer.sign_core(core)
        return self._relay.get(j)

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


def _rows(claims: Claims, sub: Ints) -> Claims:
    c = claims
    return Claims(c.sender[sub], c.round[sub], c.cost[sub], c.hops[sub], c.seq[sub], c.next_hop[sub])


def _held_proofs(claims: Claims, sub: Ints, msgs: Messages) -> Proofs | None:
    """The rows held from another process as proofs (assumed of the round before the claim's: held
    within the last two rounds; whom they hear is not known, a documented limit)."""
    nxt = claims.next_hop[sub]
    if not len(msgs.cost) or int(nxt.max()) >= len(msgs.cost):
        return None
    n = len(sub)
    return Proofs(np.ones(n, bool), nxt, claims.round[sub] - 1, msgs.cost[nxt], msgs.hops[nxt], msgs.seq[nxt],
                  np.ones(n, bool))  # fmt: skip


ACCOUNT_WAIT = 10.0  # [s] for the sources of a process's neighbours to announce themselves at start

# [s] An unchanged packed process reports at most this often, and in full at most this often: its
# rounds can be milliseconds, and its observers need the rounds only to see it stay quiet.
REPORT_GAP, FULL_GAP = 0.05, 1.0


class _Reporter:
    """The hosted robots' reports: one report batch per run and round (agent/report_batch.py), and
    a full report every round for a robot alone between gaps of the process's ids."""

    def __init__(self, agents: PackedAgents) -> None:
        self.agents = agents
        every, full = agents.config.report_every, agents.config.full_every
        self._batchers = {
            run: ReportBatcher(
                *run, report_every=every, full_every=full, report_gap=REPORT_GAP, full_gap=FULL_GAP
            )
            for run in agents._runs
        }
        self._settled: dict[int, tuple[float | None, int | None, int, bool]] = {}  # of lone robots
        self._changed: dict[int, int] = {}
        self._versions: Ints = np.zeros(0, np.int64)
        self._versions_of: Ints | None = None  # the ids _versions is for
        self.stale = True  # readings changed: versions to be looked up again

    def _sense_versions(self, ids: Ints) -> Ints:
        if self.stale or self._versions_of is None or not np.array_equal(self._versions_of, ids):
            versions = self.agents.sensors.versions
            self._versions = np.array([versions.get(rid, -1) for rid in ids.tolist()], np.int64)
            self._versions_of, self.stale = ids, False
        return self._versions

    def report(self, rnd: int, out: Round, now: float) -> None:
        a = self.agents
        nodes, said = a.nodes, out.said
        ids, off = nodes.ids, nodes.off
        versions = self._sense_versions(ids)
        stats = a.statistics()
        for run, batcher in self._batchers.items():
            lo, hi = int(np.searchsorted(ids, run[0])), int(np.searchsorted(ids, run[1], side="right"))
            rows = slice(lo, hi)
            payload = batcher.encode(
                rnd, ids[rows], said.cls[rows], out.gamma[rows], said.theta[rows], said.cost[rows],
                out.next_hop[rows], out.hops[rows], said.seq[rows], said.request[rows],
                off[lo : hi + 1] - off[lo], nodes.nbr[off[lo] : off[hi]], versions[rows], stats, now,
            )  # fmt: skip
            if payload is not None:
                a.net.publish_report(run, payload)
        for rid in a._singles:
            try:
                k = nodes.position(rid)
            except KeyError:
                continue
            report = out.report(nodes, k, rnd)
            settled = report.settled_state()
            if self._settled.get(rid) != settled:
                self._settled[rid], self._changed[rid] = settled, rnd
            version = int(versions[k])
            payload = encode_report(
                report,
                changed=self._changed[rid],
                sense_version=None if version < 0 else version,
                stats=stats if not self._batchers and rid == a._singles[0] else _NO_STATS,
            )
            a.net.publish_report((rid, rid), payload)


_NO_STATS = Stats(0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, None, None)  # the process's are in its batches
