"""Delta batches (docs/protocol.md "Delta batches"): a packed process sends, most rounds, only the rows
of the robots whose message changed since it last sent them, so that a round's cost follows the wave
instead of the swarm's size; every FULL_EVERY rounds (and whenever its robots change) a full batch,
so that a receiver that lost a delta holds the right rows again within that many rounds.

A receiver that holds every batch of a publisher holds exactly what full batches would have given it:
a robot not listed said what it had said before (a lost message of its own, `sent` 0, is left out, so
the receiver keeps the one before, as with a full batch). `Outbox` is the publisher's side, `Chain`
the receiver's: it turns a delta whose base the receiver has not held yet (its process ran ahead)
into one relative to what is held, so that whichever round's batch the synchronizer hands on, it
names every row that changed since. tests/test_delta_batches.py holds both to full batches."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Generic, TypeVar

import numpy as np

from agent.core.columns import Bools, Columns, Ints, union_rows
from agent.run.packed.held import Sample, merged_batch

C = TypeVar("C", bound=Columns)

FULL_EVERY = 32  # [rounds] between a publisher's full batches
SPAN = 3  # a changed row is carried in this many batches in a row: fewer lost in a row do no harm


class Outbox(Generic[C]):
    """What one run of a process last sent, per robot: the rows the next batch must carry. A row is
    carried until it has been sent unchanged in SPAN batches in a row, so that a receiver that lost
    fewer than SPAN batches in a row (full ones too) holds, from every robot, the
    message of the newest batch it got that sent one: what full batches, or a robot alone's
    synchronizer, would have left it."""

    def __init__(self, full_every: int | None = None) -> None:
        self.full_every = FULL_EVERY if full_every is None else full_every  # 1: full batches only
        self._ids: Ints | None = None
        self._said: C | None = None
        self._next_hop: Ints = np.zeros(0, np.int64)
        self._ever: Bools = np.zeros(0, bool)  # robots sent at least once since the last full batch
        self._stable: Ints = np.zeros(
            0, np.int64
        )  # per robot, the last batches in a row that sent it unchanged
        self._rounds: list[int] = []  # of the last SPAN batches, newest last
        self._unsettled: Ints = np.zeros(0, np.int64)  # the rows whose _stable is below SPAN, ascending
        self._sent: Bools = np.zeros(0, bool)  # the last call's
        self._full_at = 0  # the round of the last full batch
        self._fulls_due = 0  # full batches to send before the next delta

    def full_soon(self) -> None:
        """The next SPAN batches full: a receiver that joined holds none of the rows a delta leaves out."""
        self._fulls_due = SPAN

    def rows(
        self,
        rnd: int,
        ids: Ints,
        sent: Bools,
        said: C,
        next_hop: Ints | None,
        always: Bools,
        touched: Ints | None = None,
    ) -> tuple[Ints | None, int | None]:
        """(the positions of the rows round rnd's batch carries, its base round: a receiver that holds
        a batch of that round or later needs no other); (None, None) for a full batch. `next_hop`: what
        a row carries beside the message (signed paper batches), None if nothing; `always`: rows
        carried even when settled (robots alone hear them row by row); `touched`: the only rows whose
        said or next_hop may differ from the last call's (None: any)."""
        rounds = self._rounds
        if next_hop is None:
            next_hop = np.zeros(len(ids), np.int64)
        moved_ids = self._ids is None or not np.array_equal(ids, self._ids)
        if moved_ids:  # who left is said by full batches only: SPAN of them, so that one lost does no harm
            self._fulls_due = SPAN
        if (
            self._fulls_due
            or self._said is None
            or rnd - self._full_at >= self.full_every
            or rnd <= rounds[-1]
        ):
            self._fulls_due = max(0, self._fulls_due - 1)
            self._ids, self._said, self._next_hop = ids.copy(), said.copy(), next_hop.copy()
            self._ever, self._full_at, self._rounds = sent.copy(), rnd, [*rounds[1 - SPAN :], rnd]
            self._stable = sent.astype(np.int64)  # carried on like changed rows: a lost full one heals too
            self._unsettled = np.arange(len(ids))
            self._sent = sent.copy()
            return None, None
        n = len(ids)
        # A row sent last time with what it says now is sent unchanged; the others may have moved.
        maybe = np.arange(n) if touched is None else union_rows(n, touched, np.flatnonzero(~self._sent))
        fresh = ~self._ever[maybe] | self._said.take(maybe).differs(said.take(maybe))
        at = maybe[sent[maybe] & (fresh | (next_hop[maybe] != self._next_hop[maybe]))]
        self._said.put(at, said.take(at))
        self._next_hop[at] = next_hop[at]
        self._ever[at] = True
        # carried: moved, not yet sent unchanged SPAN times in a row (_unsettled), or always
        unsettled, unsent = self._unsettled, np.flatnonzero(~sent)
        carried = union_rows(n, at, unsettled, np.flatnonzero(always))
        carried = carried[sent[carried]]
        # _stable counts up to SPAN only: a row past it is settled until it moves or is lost
        self._stable[unsettled] += 1
        self._stable[at], self._stable[unsent] = 1, 0
        self._unsettled = union_rows(n, unsettled[self._stable[unsettled] < SPAN], at, unsent)
        self._sent = sent.copy()
        base = rounds[0]  # a receiver that got it or a later one got the rows not carried here
        self._rounds = [*rounds[1 - SPAN :], rnd]
        return carried, base


class Outboxes(Generic[C]):
    """A process's Outbox per run of its ids (by the run's first id), and the rows every batch carries:
    those of the hosted robots that hear a robot alone elsewhere, which hears rows one by one."""

    def __init__(self) -> None:
        self._of: dict[int, Outbox[C]] = {}
        self.always: Bools = np.zeros(0, bool)  # by position in the batch core's ids

    def routed(self, joined: bool, owner: Ints, nbr: Ints, n: int, alone: Sequence[int] | Ints) -> None:
        """The sources worked out anew (`joined`: one is new, and holds none of the rows a delta leaves
        out); robot owner[e] hears nbr[e] of n hosted; `alone`, the remote robots that speak alone."""
        if joined:
            for outbox in self._of.values():
                outbox.full_soon()
        self.always = np.zeros(n, bool)
        self.always[owner[np.isin(nbr, np.asarray(alone, np.int64))]] = True

    def rows(
        self,
        rnd: int,
        rows: Ints,
        ids: Ints,
        sent: Bools,
        said: C,
        next_hop: Ints | None = None,
        touched: Ints | None = None,
    ) -> tuple[Ints | None, int | None]:
        """Outbox.rows for the run of positions `rows` (ids, sent, said and next_hop: its rows', each
        run called every round); `touched`: the batch core's (agent/core/columns.py Hosted), of
        every position."""
        outbox = self._of.setdefault(int(ids[0]), Outbox())
        if touched is not None and len(rows):  # a run's positions are consecutive
            a, b = np.searchsorted(touched, (rows[0], rows[-1] + 1))
            touched = touched[a:b] - rows[0]
        return outbox.rows(rnd, ids, sent, said, next_hop, self.always[rows], touched=touched)


class Chain(Generic[C]):
    """A receiving process's view of each source's batches: the round of the last one held, and the
    last one received, so that a delta is made relative to what is held (`take`)."""

    def __init__(self) -> None:
        self._last: dict[int, Sample[C]] = {}
        self._held: dict[int, int] = {}
        self.gaps = 0  # deltas whose base was never received (batches lost): healed by the next full
        self.merges = 0  # deltas merged onto the samples received since the last one held
        # Sources since a gap and before their next full batch: some of their rows may be missing or old
        # (a newcomer's first batches are deltas over rounds it never heard). Robots that hear them
        # are not settled (the loop counts them as changed): their inputs are not yet the sources' own.
        self.partial: set[int] = set()

    def take(self, src: int, sample: Sample[C]) -> Sample[C]:
        """The sample to file for this source's batch: a delta over a base not yet held merged onto the
        samples received since (a full one among them makes it full)."""
        last = self._last.get(src)
        if last is not None and sample.round <= last.round:
            return sample  # a repeat, or older: the synchronizer sets it aside
        if sample.base is None:
            self.partial.discard(src)
        elif last is None or last.round < sample.base:
            self.gaps += 1
            self.partial.add(src)
        if last is not None and self._held.get(src) != last.round:
            sample = merged(last, sample)  # (a full one too: a row it does not send is a's)
            self.merges += 1
        self._last[src] = sample
        return sample

    def held(self, src: int, rnd: int) -> None:
        self._held[src] = rnd

    def forget(self, src: int) -> None:
        """The source is heard no more (what was held from it is cleared): its next delta is a gap."""
        self._last.pop(src, None)
        self._held.pop(src, None)
        self.partial.discard(src)


def hearing(
    sources: set[int], announced: Mapping[int, int], nbr: Ints, off: Ints, also: Bools | None = None
) -> Bools:
    """Per robot (neighbour lists nbr[off[k]:off[k + 1]]): does it hear a robot of one of `sources`
    (or is it `also`)? A source is ~lo for the run lo..announced[lo], j for robot j alone
    (agent/run/packed/runs.py)."""
    hit = np.zeros(len(nbr), bool)
    for src in sources:
        lo, hi = (~src, announced.get(~src, ~src - 1)) if src < 0 else (src, src)
        hit |= (nbr >= lo) & (nbr <= hi)
    counts = np.concatenate(([0], np.cumsum(hit)))
    heard = counts[off[1:]] > counts[off[:-1]]
    return heard if also is None else heard | also


def members(before: Ints | None, sample: Sample[Any]) -> tuple[Ints, Ints]:
    """(the source's robots once `sample` is held, those of `before` that left): a full batch names
    them all, a delta only adds the robots it names that were not known (after a gap)."""
    if sample.base is None:
        if before is None or np.array_equal(before, sample.ids):
            return sample.ids, _NONE
        return sample.ids, np.setdiff1d(before, sample.ids)
    if before is None:
        return sample.ids, _NONE
    at = np.clip(np.searchsorted(before, sample.ids), 0, max(len(before) - 1, 0))
    if len(before) and np.array_equal(before[at], sample.ids):
        return before, _NONE
    return np.union1d(before, sample.ids), _NONE


def merged(a: Sample[C], b: Sample[C]) -> Sample[C]:
    """Sample b (a batch after a's) on top of a: b's rows where b sent one, a's elsewhere. b full: its
    robots only, full; b a delta: a's robots and b's, a's base (None if a is full). Signed: the
    batches' evidence merged the same way."""
    if b.base is None and bool(np.all(b.sent)):
        return b  # nothing of a's stays; a lone robot's message keeps its envelope, to be checked
    if b.base is None:
        ids = b.ids
        at = np.clip(np.searchsorted(ids, a.ids), 0, max(len(ids) - 1, 0))
        keep = np.flatnonzero(ids[at] == a.ids) if len(ids) else _NONE  # a's robots still b's
    else:
        ids, keep = np.union1d(a.ids, b.ids), np.arange(len(a.ids))
    a = a._replace(ids=a.ids[keep], sent=a.sent[keep], msgs=a.msgs.take(keep))
    ia, ib = np.searchsorted(ids, a.ids), np.searchsorted(ids, b.ids)
    ib_sent = ib[b.sent]
    msgs = b.msgs.take(np.zeros(len(ids), np.int64)) if len(b.ids) else a.msgs.copy()  # to be overwritten
    msgs.put(ia, a.msgs)
    msgs.put(ib_sent, b.msgs.take(np.flatnonzero(b.sent)))
    sent = np.zeros(len(ids), bool)
    sent[ia] = a.sent
    sent[ib_sent] = True
    batch = None
    if a.batch is not None and b.batch is not None:
        batch = merged_batch(a.batch, b.batch, ids, keep, ia, ib, b.sent)
    return Sample(b.round, ids, sent, msgs, batch, None, None if b.base is None else a.base)


_NONE = np.zeros(0, np.int64)
