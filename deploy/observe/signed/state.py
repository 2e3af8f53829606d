"""Reports held against the robots' signed state (docs/security.md, "Reports against the signed state").

An observer given the run's roster also hears what every robot tells its neighbours: a robot alone's
signed envelope on state/<id>, a packed process's signed batch on batch/<lo>-<hi>. A round's report
and its state message are written from the same step, so they say the same thing of that round. A
held report speaks for more rounds than its own, and is compared with a state of any of them:

- its cost and next hop (every heading bin's, where a model has bins), for every round from its
  `changed` round to its round: `changed` is the last round in which they moved;
- its class and theta_d, from the round of its node part (the full report, or the report batch row,
  it came in) to its round: a robot reports whenever they change;
- its hops over the same rounds for a packed robot (a report batch carries every row that differs),
  and for a robot alone only at the node part's round and its own (a change of hops alone waits for
  its next report).

A report that a held state of one of those rounds contradicts is refused (`refused_reports.
signed_state`); a held report that a state arriving later contradicts is dropped and counted the
same, and the robot goes unreported until its next report. What is held: a robot alone's last RING
states; a packed robot's latest row and the rounds it has said it in: every round of consecutive
batches that carried it the same, and every delta batch that leaves it out (it said the same again:
docs/protocol.md, "Delta batches"), unless its process's batches came with a gap since the last full
one or message loss was ever set for it (a lost message is not carried either). Taken as the robot's signed word: a packed process's batch opened as its receivers open it
(its signature verified, once per batch, and its rows' tokens); a robot alone's envelope opened as
its neighbours open it (its seq's token checked), its own signature verified only when a
contradiction rests on it (in honest runs: never); one that fails is dropped and counted
(`refused_reports.state_signature`), and the report stands. A robot alone's round travels modulo 128:
its state is taken only where the round read near its latest report's round (within NEAR of it) is
the one its previous state's round gives (_follows), and never before the robot's first report.
Sans-IO: payloads and reports in, the robots whose held report fell out.
"""

from __future__ import annotations

import asyncio
from collections import Counter, deque
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

import msgpack
import numpy as np

from agent.core.columns import Bools, Floats, Ints, same_floats
from agent.core.models import model_part, plan_model
from agent.protocol.keys import Keys, batch_range, robot_id
from agent.protocol.report_batch import ReportBatch
from agent.protocol.reports import Report
from agent.signing.batches import BatchReader
from agent.signing.envelope import Proof
from agent.signing.material import Roster
from agent.signing.verifier import Verifier

if TYPE_CHECKING:
    from agent.zenoh.hub import Hub
    from deploy.observe.view import SwarmView

UNKNOWN = -2  # a next state a state message does not name (the batch row of a model that names none)
NEAR = 16  # [rounds] a robot alone's state is taken only this close to its latest report's round
RING = 16  # a robot alone's latest states held: a report a few rounds behind its states is still held to them
STATE_RING, DRAIN = 8192, 0.01  # [samples], [s]: the robots alone's states waiting for the monitor's loop


class Said(NamedTuple):
    """What packed robots say of a round, as columns: their states', or what their reports hold."""

    cost: Floats  # (rows, width): per heading bin where the model has them; NaN: no route
    next: Ints  # (rows, width): the next robot, or the next state as robot * 16 + bin; -1, UNKNOWN
    hops: Ints  # (rows, width): -1 without a route
    cls: Ints  # (rows,): CLASS_CODES' index, -1 where the model's state does not say it
    theta: Floats  # (rows,)


# One robot's: (costs, nexts, hops, cls, theta), None for no cost and no theta_d (row())
Row = tuple[tuple[float | None, ...], tuple[int, ...], tuple[int, ...], int, float | None]
# A model reader's columns: (cost, next, hops, cls, theta), each (rows, width) or (rows,); NaN for None
Columns = tuple[Any, Any, Any, Any, Any]


class Batch(NamedTuple):
    round: int
    base: int | None  # of a delta (docs/protocol.md, "Delta batches"); None: a full batch
    ids: Ints  # the rows sent
    cols: Columns  # theirs
    hosted: Ints | None  # of a full batch: every robot its process hosts (sent or not)


class Reader(Protocol):
    """A model's reader of its signed messages and its reports (deploy/observe/signed/<model>.py)."""

    width: int  # columns per row (heading bins; 1)
    cap: int  # the most hops its messages carry: more read as this many

    def lone(self, verifier: Verifier, payload: bytes, rid: int, near: int) -> tuple[int, Row, Proof]:
        """(round, row, its signed core) of a robot alone's envelope, opened as its neighbours open
        it, the round read near `near`; raises ValueError (WireError) for anything else."""
        ...

    def batch(self, reader: BatchReader, payload: bytes, run: tuple[int, int]) -> Batch:
        """A signed batch opened (signature, tokens) as its receivers open it; raises ValueError
        (BatchError, WireError) for anything else."""
        ...

    def report(self, rep: Report) -> Row | None:
        """A robot's own report (None: not this model's)."""
        ...

    def report_rows(self, batch: ReportBatch, take: int) -> Columns | None:
        """The first `take` rows of a report batch (None: not this model's)."""
        ...


def row(cost: Any, nxt: Any, hops: Any, cls: int, theta: float | None, cap: int) -> Row:
    """A robot's Row: no hops without a cost, hops past `cap` as `cap` (costs and theta_d are finite or
    None: the wire and the report decoders refuse the rest)."""
    costs = tuple(None if c is None else float(c) for c in cost)
    capped = tuple(-1 if c is None else min(int(h), cap) for c, h in zip(costs, hops, strict=True))
    return costs, tuple(nxt), capped, cls, None if theta is None else float(theta)


def lone_verdict(
    s_round: int, s: Row, r_round: int, r_node: int, r_changed: int, r: Row
) -> tuple[bool, bool]:
    """(does the state of round s_round contradict the report of a robot alone held (round r_round,
    node part of round r_node, changed r_changed), is that round one its cost and class speak for)."""
    if s_round > r_round:
        return False, False
    settled, key = s_round >= r_changed, s_round >= r_node
    if settled and (s[0] != r[0] or any(a != b and a != UNKNOWN for a, b in zip(s[1], r[1], strict=True))):
        return True, True
    if key and (s[3] != r[3] or s[4] != r[4] or (s_round in (r_round, r_node) and s[2] != r[2])):
        return True, True
    return False, settled and key


def said(cols: Columns, width: int, cap: int) -> Said:
    cost = np.array(cols[0], dtype=np.float64).reshape(-1, width)
    nxt = np.array(cols[1], dtype=np.int64).reshape(-1, width)
    hops = np.where(np.isnan(cost), -1, np.minimum(np.array(cols[2], np.int64).reshape(-1, width), cap))
    return Said(cost, nxt, hops, np.array(cols[3], np.int64).reshape(-1),
                np.array(cols[4], np.float64).reshape(-1))  # fmt: skip


def contradicted(s_lo: Ints, s_hi: Ints, s: Said, r_round: Ints, r_node: Ints, r_changed: Ints, r: Said) -> tuple[Bools, Bools]:  # fmt: skip
    """Per packed row: (does its state, said in every round s_lo..s_hi, contradict the report held, do
    those rounds meet every window of the report); -1 rounds: nothing held."""
    have = (s_hi >= 0) & (r_round >= 0)
    top = np.minimum(s_hi, r_round)
    settled = have & (np.maximum(s_lo, r_changed) <= top)
    key = have & (np.maximum(s_lo, r_node) <= top)
    cost = ~same_floats(s.cost, r.cost).all(axis=1)
    nxt = ((s.next != r.next) & (s.next != UNKNOWN)).any(axis=1)
    bad = settled & (cost | nxt)
    bad |= key & ((s.cls != r.cls) | ~same_floats(s.theta, r.theta) | (s.hops != r.hops).any(axis=1))
    return bad, settled & key


class _Alone:
    """A robot alone: its last states ([round, row, signed core, signature known good]), its report."""

    __slots__ = ("report", "ring", "track")

    def __init__(self) -> None:
        self.ring: deque[list[Any]] = deque(maxlen=RING)
        self.report: tuple[int, int, int, Row] | None = None  # round, node part's round, changed, row
        self.track: int | None = None  # the round of its latest state, read state by state


class _Source:
    """A packed process's batches as the check has them: whom it hosts, its latest round, and whether
    a batch was missed since its last full one (then a row a delta leaves out may have changed)."""

    def __init__(self, lo: int, hi: int) -> None:
        self.lo = lo
        self.hosted = np.zeros(hi - lo + 1, bool)
        self.round = -1
        self.partial = True  # until its first full batch


class StateCheck:
    """Every robot's signed state held, and its latest report as the view took it, by id."""

    def __init__(self, reader: Reader, roster: Roster, goal: int) -> None:
        self.reader = reader
        self.verifier = Verifier(roster, goal)
        self.batches = BatchReader(roster, goal, self.verifier)
        self.width, self.cap = reader.width, reader.cap
        self.refused: Counter[str] = Counter()  # states dropped: "state_signature"
        self.compared = 0  # comparisons made (a robot's report with one state)
        self.inferred = 0  # packed rows whose rounds a delta that left them out moved on
        self.lossy_all = False  # message loss was set for every robot: no delta tells of a row it leaves out
        self._alone: dict[int, _Alone] = {}
        self._sources: dict[int, _Source] = {}
        self._n = 0  # packed rows, by id
        # a packed row's state: what it said in every round s_lo..s_hi (-1: nothing held)
        # (s_exact: the last round a batch carried it; s_hi past it only by the deltas that left it out)
        self.s_lo = self.s_hi = self.s_exact = np.zeros(0, np.int64)
        self.r_round = self.r_node = self.r_changed = np.zeros(0, np.int64)
        self.confirmed = self.lossy = np.zeros(0, bool)  # confirmed: a state of its rounds agreed
        self.s = self.r = said(((), (), (), (), ()), self.width, self.cap)

    def _fit(self, top: int) -> None:
        if top < self._n:
            return
        more = max(top + 1, 2 * self._n, 64) - self._n

        def grow(a: np.ndarray, fill: object) -> np.ndarray:
            return np.concatenate([a, np.full((more, *a.shape[1:]), fill, a.dtype)])

        self.s_lo, self.s_hi, self.s_exact = grow(self.s_lo, -1), grow(self.s_hi, -1), grow(self.s_exact, -1)
        self.r_round = grow(self.r_round, -1)
        self.r_node, self.r_changed = grow(self.r_node, -1), grow(self.r_changed, -1)
        self.confirmed, self.lossy = grow(self.confirmed, False), grow(self.lossy, False)
        fills = (np.nan, -1, -1, -1, np.nan)
        self.s = Said._make(grow(a, f) for a, f in zip(self.s, fills, strict=True))
        self.r = Said._make(grow(a, f) for a, f in zip(self.r, fills, strict=True))
        self._n += more

    # --- robots alone ------------------------------------------------------------------------------

    def on_state(self, rid: int, payload: bytes) -> list[int]:
        """A payload on state/<rid>: [rid] if it contradicts rid's held report (dropped here)."""
        a = self._alone.get(rid)
        if a is None or a.report is None:
            return []  # its round could not be read: nothing to hold it against yet
        rep = a.report
        try:
            rnd, said_row, core = self.reader.lone(self.verifier, payload, rid, rep[0])
        except ValueError:
            return []  # its neighbours refuse it whole too
        if not _follows(a, rnd, rep[0]) or (a.ring and rnd <= a.ring[-1][0]):
            return []
        entry = [rnd, said_row, core, False]
        a.ring.append(entry)
        self.compared += 1
        if said_row != rep[3] and lone_verdict(rnd, said_row, *rep)[0] and self._genuine(rid, a, entry):
            a.report = None
            return [rid]
        return []

    def contradicts(self, rid: int, rep: Report) -> bool:
        """Would robot rid's own report `rep` contradict a state held of it (then it is refused)?"""
        a = self._alone.get(rid)
        if a is None or not a.ring:
            return False
        said_row = self.reader.report(rep)
        if said_row is None:
            return False
        self.compared += len(a.ring)
        for entry in [e for e in a.ring if e[1] != said_row]:  # a state that says what it says agrees
            verdict = lone_verdict(entry[0], entry[1], rep.round, rep.node.round, rep.changed, said_row)
            if verdict[0] and self._genuine(rid, a, entry):
                return True
        return False

    def took(self, rid: int, rep: Report) -> None:
        """The view took robot rid's own report (contradicts() said it may)."""
        said_row = self.reader.report(rep)
        a = self._alone.get(rid)
        if a is None:
            a = self._alone[rid] = _Alone()
        a.report = None if said_row is None else (rep.round, rep.node.round, rep.changed, said_row)

    def _genuine(self, rid: int, a: _Alone, entry: list[Any]) -> bool:
        """Is this state its signer's word? Dropped (counted) if not."""
        if not entry[3]:
            if not self.verifier.core_ok(entry[2], rid):
                self.refused["state_signature"] += 1
                a.ring.remove(entry)
                return False
            entry[3] = True
        return True

    # --- packed processes --------------------------------------------------------------------------

    def on_batch(self, lo: int, hi: int, payload: bytes) -> list[int]:
        """A payload on batch/<lo>-<hi>: the robots whose held report its rows contradict."""
        try:
            b = self.reader.batch(self.batches, payload, (lo, hi))
        except ValueError:
            return []  # its receivers refuse it whole too
        src = self._sources.get(lo)
        if src is None or len(src.hosted) != hi - lo + 1:
            src = self._sources[lo] = _Source(lo, hi)
        if b.round <= src.round:
            return []  # late, or a repeat
        self._fit(hi)
        if b.base is None:
            assert b.hosted is not None
            src.hosted[:] = False
            src.hosted[b.hosted - lo] = True
            src.partial = False
            unsent = src.hosted.copy()  # a message lost: loss is set for it (a mask, not a sort of 50,000)
            unsent[b.ids - lo] = False
            self._lossy(np.flatnonzero(unsent) + lo)
        elif src.round < b.base:
            src.partial = True  # the rows changed in the batches missed may not be carried here
        src.hosted[b.ids - lo] = True
        src.round = m = b.round
        ids = b.ids
        rows = said(b.cols, self.width, self.cap)
        # the row said the same the round before: its rounds grow (a round between two batches may
        # have come in a batch missed, so only the next round's)
        again = (self.s_hi[ids] == m - 1) & _same(Said._make(a[ids] for a in self.s), rows)
        self.s_lo[ids] = np.where(again, self.s_lo[ids], m)
        self.s_hi[ids] = self.s_exact[ids] = m
        for col, v in zip(self.s, rows, strict=True):
            col[ids] = v
        self.confirmed[ids[~again]] = False  # a new value: its report is compared again
        x = ids[~self.confirmed[ids]]
        if b.base is not None and not src.partial and not self.lossy_all:
            left = src.hosted.copy()
            left[b.ids - lo] = False
            same = np.flatnonzero(left) + lo
            # a row a delta leaves out was sent unchanged in the SPAN batches up to this one, which
            # reach back to its base: what it said at the base it said every round since
            same = same[(self.s_hi[same] >= b.base) & ~self.lossy[same]]
            self.s_hi[same] = m
            self.inferred += len(same)
            x = np.concatenate([x, same[~self.confirmed[same]]])
        return self._settle(x)

    def on_report_batch(self, batch: ReportBatch, take: int, resolved: Ints) -> list[int]:
        """The view took a report batch's first `take` rows, and moved the hosted robots it is sure of
        (`resolved`) to its round: the robots whose report a state held now contradicts."""
        cols = self.reader.report_rows(batch, take)
        if cols is None or not len(batch.hosted):
            return []
        self._fit(int(batch.hosted[-1]))
        if batch.stats.lost:  # its process drops messages (fault injection): a delta's gaps tell nothing
            self._lossy(batch.hosted)
        ids = batch.ids[:take]
        resolved = resolved[self.r_round[resolved] >= 0]
        self.r_round[resolved] = batch.round  # a confirmed report stays so: its value did not change
        resolved = resolved[~self.confirmed[resolved]]
        for col, v in zip(self.r, said(cols, self.width, self.cap), strict=True):
            col[ids] = v
        self.r_round[ids], self.r_node[ids], self.r_changed[ids] = (
            batch.round,
            batch.round,
            batch.changed[:take],
        )
        self.confirmed[ids] = False
        return self._settle(np.union1d(ids, resolved))

    def _settle(self, x: Ints) -> list[int]:
        """The packed robots of x whose state contradicts their report, dropped here (a batch's
        signature was verified when it came)."""
        if not len(x):
            return []
        self.compared += len(x)
        bad, agreed = contradicted(self.s_lo[x], self.s_hi[x], Said._make(a[x] for a in self.s), self.r_round[x],
                                   self.r_node[x], self.r_changed[x], Said._make(a[x] for a in self.r))  # fmt: skip
        self.confirmed[x[agreed & ~bad]] = True
        out = x[bad]
        self.r_round[out] = -1
        out_list: list[int] = out.tolist()
        return out_list

    def on_control(self, key: str, payload: bytes) -> None:
        """A control message (fault injection): where it sets message loss, a delta's rows left out
        no longer tell that robot's state (its message may have been lost), for good."""
        try:
            m = msgpack.unpackb(payload, raw=False)
            loss = m.get("loss") if isinstance(m, dict) else None
        except (ValueError, TypeError, msgpack.UnpackException):
            return
        if not (isinstance(loss, (int, float)) and loss > 0):
            return
        try:
            rid = robot_id(key)
        except ValueError:
            self.lossy_all = True  # a command below control/ that is no robot's
            self._lossy(np.arange(self._n))
            return
        self._fit(rid)
        self._lossy(np.array([rid]))

    def _lossy(self, ids: Ints) -> None:
        """Loss is set for these robots: what the deltas that left them out said of them is taken back
        (a message lost then may have been a change)."""
        ids = ids[~self.lossy[ids]]
        self.lossy[ids] = True
        self.s_hi[ids] = self.s_exact[ids]

    def forget(self, rid: int) -> None:
        """Another agent speaks for robot rid now (a rogue's liar): nothing held of it stands."""
        self._alone.pop(rid, None)
        if rid < self._n:
            self.s_lo[rid] = self.s_hi[rid] = self.r_round[rid] = -1


def _same(a: Said, b: Said) -> Bools:
    """Per row, do a and b say the same (NaN as None)?"""
    out: Bools = (
        same_floats(a.cost, b.cost).all(axis=1) & (a.next == b.next).all(axis=1) & (a.hops == b.hops).all(axis=1)
        & (a.cls == b.cls) & same_floats(a.theta, b.theta)
    )  # fmt: skip
    return out


def _follows(a: _Alone, rnd: int, near: int) -> bool:
    """Is round rnd (read near the latest report's round, `near`) also what the robot's previous
    state's round makes of it, within NEAR of `near`? Either reading alone fails when its anchor is 64
    rounds or more away (states lost in a row; reports lost, or held behind the states): the first
    state after a report is only an anchor, and a disagreement anchors afresh."""
    close = abs(rnd - near) <= NEAR
    after = None if a.track is None else a.track + (rnd - a.track + 64) % 128 - 64
    if close and after != rnd:
        a.track = rnd
        return False
    if after is not None:
        a.track = after
    return close


def state_check(view: SwarmView, roster: Path) -> StateCheck | None:
    """The check of the view's swarm, its model's reader and this roster; None for a model that has no
    reader (its reports are taken as they come). Raises OSError or ValueError for a bad roster."""
    model = plan_model(view.scenario.cost.model)
    if not model.parts.signed_state:
        return None
    reader: Reader = model_part(model, lambda p: p.signed_state)
    check = StateCheck(reader, Roster.load(roster), view.scenario.goal)
    loss = view.truth.get("loss")
    check.lossy_all = isinstance(loss, dict) and bool(loss.get("probability"))
    return check


def watch_state(hub: Hub, keys: Keys, view: SwarmView, wake: asyncio.Event) -> None:
    """Feed every robot's state messages, every packed process's batches and the control messages into
    view.check; the reports they contradict are dropped from the view."""
    check = view.check
    assert check is not None

    # Robots alone put a state a round each: taken from a ring the loop drains every DRAIN seconds,
    # so that no Python runs per sample on Zenoh's thread, whose GIL the monitor's loop would wait
    # for (a state dropped when the ring is full is one fewer held)
    states = hub.subscribe_ring(keys.state_all, STATE_RING)
    loop = asyncio.get_running_loop()

    def drain() -> None:
        dropped = False
        try:
            for _ in range(STATE_RING):
                sample = states.try_recv()
                if sample is None:
                    break
                try:
                    rid = robot_id(str(sample.key_expr))
                except ValueError:
                    continue
                dropped |= view.drop(check.on_state(rid, sample.payload.to_bytes()))
        except Exception:  # noqa: BLE001 - the session is closing: its subscriber is gone
            return
        if dropped:
            wake.set()
        loop.call_later(DRAIN, drain)

    loop.call_soon(drain)

    def on_batch(item: tuple[str, bytes]) -> None:
        try:
            lo, hi = batch_range(item[0])
        except ValueError:
            return
        if view.drop(check.on_batch(lo, hi, item[1])):
            wake.set()

    hub.subscribe_samples(keys.batch_all, on_batch)
    hub.subscribe_samples(keys.control_all, lambda item: check.on_control(*item))
