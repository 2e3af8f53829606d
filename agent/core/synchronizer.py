"""The alpha-synchronizer (paper section 2): asynchronous neighbour messages in, synchronous rounds out.

A robot that has published its round-r message may enter round r+1 once it holds a message of round
>= r from every neighbour it waits for; the node then steps on each neighbour's round-r message, the
synchronous model the in-memory runner executes. Pure bookkeeping: messages, liveliness changes and
sensed neighbourhoods are handed in together with the time `now` [s] on any monotonic clock; the
synchronizer answers when the next round may start and with which inbox. It never sleeps or sends.

Rules, in the order they apply:
- The wait set is the neighbourhood sensed at the last round boundary, minus neighbours that a newer
  sensing no longer reports (shrinking is always safe; additions, and a neighbour that a later sensing
  reports again, wait for the next boundary), minus dropped ones, minus (with liveliness) neighbours
  that have neither a liveliness token nor spoken.
- Messages of later rounds are buffered; a repeated round is a duplicate and an older one is stale;
  both are ignored (they still prove the sender alive).
- A neighbour whose liveliness token disappears, or that stays silent for `timeout` seconds (or 24
  round durations, if rounds are slower) while we wait for it, is dropped: no longer waited for and
  left out of the node's inbox until it speaks again.
- A message `jump` or more rounds ahead means the sender did not wait for us (we joined late or were
  dropped): the next round jumps forward to the sender's round.
- A round lasts at least `period` seconds, and at least `repeat` seconds when there is nobody to wait
  for (an isolated robot idles instead of spinning). While waiting, the current message is re-published
  every `repeat` seconds (or three round durations, if rounds are slower, but at most an eighth of the
  timeout), so that one lost message cannot deadlock two neighbours. A round that needed one repeat
  is not measured (a loss slowed it); one that needed several counts, up to `repeat` seconds.
- Rounds travel as ROUND_BITS bits (agent/core/paper/wire.py); `near_round` is what the wire decoder needs
  to unwrap them. A robot that has heard nobody yet reads every round as ahead of its own (but for a
  few just behind), so a late joiner always moves forward.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar

from agent.core.wire import ROUND_BITS

_HALF = 1 << (ROUND_BITS - 1)  # half the wire's round cycle
_BEHIND = _HALF // 2  # a robot that has heard nobody still reads rounds up to this far back as behind


@dataclass(frozen=True)
class SyncConfig:
    timeout: float = 2.0  # [s] silence after which a neighbour we wait for is dropped
    period: float = 0.0  # [s] minimum round duration (the paper's robots: 2 s)
    repeat: float = 0.5  # [s] re-publish interval while waiting (at least 3 times the last round's duration)
    jump: int = 2  # a neighbour this many rounds ahead makes us jump forward
    liveliness: bool = True  # the transport reports liveliness tokens; unseen neighbours are not waited for


_NEVER = -(1 << 62)


class Rounded(Protocol):
    """What the synchronizer reads of a message: its round. A robot's peers send StateMessages; the
    peers of a packed process are other processes, whose messages are whole batches."""

    @property
    def round(self) -> int: ...


M = TypeVar("M", bound=Rounded)


@dataclass(slots=True)
class _Peer(Generic[M]):
    alive: bool | None = None  # liveliness token present; None = not known (yet)
    dropped: bool = False
    heard: float | None = None  # [s] time of its last message
    since: float = 0.0  # [s] when we began waiting for it
    cur: M | None = None  # its newest message of a round <= ours
    ahead: dict[int, M] | None = None  # its messages of later rounds, by round (kept once made)
    top: int = _NEVER  # the highest round held

    # cur is a plain slot rather than one more dict entry: the receive path of a packed process
    # touches a few hundred robots' peers in turn, and the fewer objects a message touches the better.

    def last(self) -> float:
        """[s] the start of the silence a timeout is measured from."""
        return self.since if self.heard is None else max(self.heard, self.since)


class AlphaSynchronizer(Generic[M]):
    """Round bookkeeping of one robot (or of one packed process, its peers other processes). `round`
    is the round of the message it last published (-1: none)."""

    def __init__(self, config: SyncConfig = SyncConfig()) -> None:
        self.config = config
        self.round = -1
        self.started = False
        self._peers: dict[int, _Peer[M]] = {}
        self._nbrs: frozenset[int] = frozenset()  # neighbourhood of the current round
        self._sensed: frozenset[int] | None = None  # newer sensing, applied at the next boundary
        self._waiting: set[int] = set()  # wait-set members without a message of round >= ours
        # min(last()) over _waiting, None: to be recomputed. The agent asks for timeouts several times a
        # round while messages only ever shrink the set, so the scan runs about once a round.
        self._silent_from: float | None = None
        self._multi: set[int] = set()  # peers holding messages of later rounds (p.ahead)
        self._round_start = 0.0
        self._last_round = 0.0  # [s] duration of the last round that needed no repeat (or several: advance)
        self._set_intervals()
        self._repeated = 0  # how often this round's message had to be re-published
        self._last_sent: float | None = None
        self._jump_to = -1
        self._heard_any = False
        self.busy_alone = False
        self.counters: Counter[str] = Counter()

    # --- inputs --------------------------------------------------------------------------------------

    def start(self, now: float) -> None:
        """Allow round 0 (the swarm was started, or a neighbour's message shows it is running)."""
        if not self.started:
            self.started = True
            self._round_start = now
            for p in self._peers.values():  # silence before the start does not count
                p.since = max(p.since, now)
            self._silent_from = None

    def sensed(self, neighbors: Iterable[int], now: float) -> None:
        """The neighbourhood sensing now reports. It becomes the wait set at the next round boundary."""
        ids = frozenset(neighbors)
        for j in ids:
            self._peer(j, now)
        if self.round < 0:
            self._nbrs = ids  # before round 0 there is no boundary to wait for
            self._sensed = None
        else:
            self._sensed = ids
            self._waiting &= ids  # a neighbour that left is not waited for any longer
            self._silent_from = None

    @property
    def near_round(self) -> int:
        """Reference for unwrapping wire rounds: ours, or (having heard nobody) a good part of a cycle
        ahead, so that a late joiner moves forward."""
        # Having heard nobody, read a round as ahead unless it is at most _BEHIND rounds back: a robot
        # that idled a few rounds alone must not read a neighbour's round 0 as far ahead and jump there.
        return self.round if self._heard_any else self.round + _HALF - min(_BEHIND, self.round + 1)

    def on_message(self, sender: int, msg: M, now: float) -> str:
        """Take a decoded neighbour message; returns 'accepted', 'duplicate' or 'stale'."""
        # _peer() and _update() written out (a dozen messages a round); tests check them against those
        p = self._peers.get(sender)
        if p is None:
            p = _Peer(since=now)
            self._peers[sender] = p
        p.heard = now
        if p.dropped:
            p.dropped = False
            p.since = now
            self.counters["rejoined"] += 1
        r = msg.round
        own = self.round
        if r <= own:
            cur = p.cur
            if cur is not None and cur.round == r:
                verdict = "duplicate"
                self.counters[verdict] += 1
            elif p.top >= r:
                verdict = "stale"
                self.counters[verdict] += 1
            else:  # not counted: every message but a few is accepted, and counting was a large part of this
                verdict = "accepted"
                p.cur = msg  # the newest message of a past round replaces the older one
        else:
            ahead = p.ahead
            if not ahead:
                if ahead is None:
                    ahead = p.ahead = {}
                ahead[r] = msg
                self._multi.add(sender)
                verdict = "accepted"
            elif r in ahead:
                verdict = "duplicate"
                self.counters[verdict] += 1
            else:
                ahead[r] = msg
                verdict = "accepted"
        if verdict == "accepted":
            if r > p.top:  # noqa: PLR1730 - an if is cheaper than max() here
                p.top = r
            self._heard_any = True
            if r >= own + self.config.jump and r > self._jump_to:
                self._jump_to = r
        if p.top < own and sender in self._nbrs and (self._sensed is None or sender in self._sensed):
            self._waiting.add(sender)  # a member by _member(): it is not dropped and has spoken
        else:
            self._waiting.discard(sender)
        self._silent_from = None
        return verdict

    def on_liveliness(self, sender: int, alive: bool, now: float) -> None:
        """A liveliness token appeared (alive) or disappeared (the process died or was cut off)."""
        p = self._peer(sender, now)
        was = p.alive
        p.alive = alive
        if not alive:
            if not p.dropped and sender in self._nbrs:
                self.counters["dropped_liveliness"] += 1
            self._drop(sender, p)
        elif was is not True:
            p.since = max(p.since, now)  # a fresh token: the silence timer starts now
        self._update(sender, p)

    def sent(self, now: float, *, repeat: bool = False) -> None:
        """The current message was published (repeat: re-published) at `now`."""
        self._last_sent = now
        if repeat:
            self._repeated += 1

    # --- decisions -----------------------------------------------------------------------------------

    @property
    def next_round(self) -> int:
        return max(self.round + 1, self._jump_to)

    def _member(self, j: int, p: _Peer[M]) -> bool:
        """Is j in the wait set (sensed now, not dropped, and known to exist)?"""
        if p.dropped or j not in self._nbrs or (self._sensed is not None and j not in self._sensed):
            return False
        return not self.config.liveliness or p.alive is True or p.heard is not None

    def _update(self, j: int, p: _Peer[M]) -> None:
        if self._member(j, p) and p.top < self.round:
            self._waiting.add(j)
        else:
            self._waiting.discard(j)
        self._silent_from = None

    def _drop(self, j: int, p: _Peer[M]) -> None:
        p.dropped = True
        p.cur = None
        if p.ahead:
            p.ahead.clear()
        p.top = _NEVER
        self._waiting.discard(j)
        self._silent_from = None

    def blocking(self, now: float) -> set[int]:
        """Neighbours we are still waiting for, after dropping those silent past the timeout.

        The set is the synchronizer's own: read it, do not keep or change it.
        """
        if self._waiting and now >= self._silence_start() + self._timeout:
            timeout = self._timeout
            for j in [j for j in self._waiting if now >= self._peers[j].last() + timeout]:
                self._drop(j, self._peers[j])
                self.counters["dropped_timeout"] += 1
        return self._waiting

    def _silence_start(self) -> float:
        """[s] The earliest last() over the peers waited for (there is at least one)."""
        earliest = self._silent_from
        if earliest is None:
            peers = self._peers
            for j in self._waiting:
                p = peers[j]
                last = p.since if p.heard is None or p.since > p.heard else p.heard  # p.last(), written out
                if earliest is None or last < earliest:
                    earliest = last
            self._silent_from = earliest
        assert earliest is not None, "called with nobody waited for"
        return earliest

    def ready(self, now: float) -> bool:
        """May the next round start now?"""
        if not self.started:
            return False
        if self.round < 0:
            return True
        if now < self._round_start + self.config.period:
            return False
        if self._jump_to > self.round + 1:
            return True
        if self.blocking(now):
            return False
        peers = self._peers
        for j in self._nbrs:
            if self._member(j, peers[j]):
                return True
        # nobody to wait for: idle pace, unless there is work without peers (a packed process whose
        # robots' neighbours are all its own)
        return self.busy_alone or now >= self._round_start + self.config.repeat

    @property
    def timeout(self) -> float:
        """[s] The silence timeout: the configured one, or 24 round durations on a host so busy that
        rounds are slower than that. A merely slow neighbour must not look dead, and the timeout must
        leave room for eight stretched repeat intervals (see repeat_interval)."""
        return self._timeout

    @property
    def repeat_interval(self) -> float:
        """[s] Re-publish this long after the last send. Rounds that were slow without any loss (a busy
        host) stretch it to three round durations, so that repeats do not add load to a swarm that is
        merely slow (with a timeout of five rounds, the cap below brought repeats faster than rounds and
        multiplied the traffic of big packed swarms); but never past an eighth of the timeout, so that
        a neighbour drops us only after eight losses in a row."""
        return self._repeat_interval

    def _set_intervals(self) -> None:
        """timeout and repeat_interval, worked out once per round: the loop asks for them on every wake."""
        self._timeout = timeout = max(self.config.timeout, 24.0 * self._last_round)
        stretched = max(self.config.repeat, 3.0 * self._last_round)
        self._repeat_interval = min(stretched, timeout / 8.0) if timeout > 0 else stretched

    @property
    def unblocked(self) -> bool:
        """Nobody's message is awaited any more (or a jump is due): only then can a message make the
        next round ready, so only then is it worth waking the robot's loop."""
        return not self._waiting or self._jump_to > self.round + 1

    def repeat_due(self, now: float) -> bool:
        return self._last_sent is not None and now >= self._last_sent + self._repeat_interval

    def deadline(self, now: float) -> float | None:
        """The earliest time at which time alone can change what ready() or repeat_due() say."""
        repeat_at = None if self._last_sent is None else self._last_sent + self._repeat_interval
        if not self.started or self.round < 0:
            return repeat_at
        period_end = self._round_start + self.config.period
        if now < period_end:
            at = period_end
        elif self._waiting:
            at = self._silence_start() + self._timeout
        else:
            at = self._round_start + self.config.repeat  # the idle pace, if that is why
        return at if repeat_at is None or at < repeat_at else repeat_at

    def advance(self, now: float, neighbors: Iterable[int]) -> tuple[int, dict[int, M]]:
        """Enter the next round with the neighbourhood sensed for it; returns (round, inbox).

        The inbox holds, for each neighbour not dropped, its newest message of a round before the new
        one, or failing that its oldest later one (a neighbour that ran ahead).
        """
        new = self.next_round
        if new > self.round + 1 and self.round >= 0:
            self.counters["jumps"] += 1
            self.counters["rounds_skipped"] += new - self.round - 1
        ids = frozenset(neighbors)
        if ids is not self._nbrs and ids != self._nbrs:
            for j in ids - self._nbrs:
                self._peer(j, now).since = now
            self._nbrs = ids
        self._sensed = None
        if self.round >= 0:
            took = now - self._round_start
            if not self._repeated:
                self._last_round = took
                self._set_intervals()
            elif self._repeated > 1:
                # A round slowed by one loss must not stretch repeats. But a round that needed repeat
                # after repeat was slower than the interval, and one loss accounts for one repeat: on
                # an overloaded host every round did so, was never measured, and repeats made up nine
                # sends in ten, which kept it overloaded (docs/performance.md). Count it, up to the
                # configured interval: repeats then come at most three configured intervals apart.
                self._last_round = max(self._last_round, min(took, self.config.repeat))
                self._set_intervals()
        self._repeated = 0
        self.round = new
        self._round_start = now
        # One pass for the inbox and the new wait set (_member() written out: the sensing is now ids).
        inbox: dict[int, M] = {}
        waiting = set()
        peers = self._peers
        liveliness = self.config.liveliness
        for j in ids:
            p = peers[j]
            if p.dropped:
                continue
            ahead = p.ahead
            if not ahead:
                if p.cur is not None:
                    inbox[j] = p.cur
            else:  # no comprehensions in this loop: it runs for every neighbour, every round
                pick = cur = p.cur  # the newest message before the new round, else the oldest after
                before = None if cur is None else cur.round
                after = None
                for q in ahead:
                    if q < new:
                        if before is None or q > before:
                            before, pick = q, ahead[q]
                    elif after is None or q < after:
                        after = q
                if pick is None and after is not None:
                    pick = ahead[after]
                if pick is not None:
                    inbox[j] = pick
            if p.top < new and (not liveliness or p.alive is True or p.heard is not None):
                waiting.add(j)
        multi, self._multi = self._multi, set()
        for j in multi:  # messages of rounds up to the new one are past now: the newest becomes cur
            ahead = peers[j].ahead
            if not ahead:  # dropped meanwhile
                continue
            if len(ahead) == 1:  # a neighbour a round ahead, the usual case on a busy host
                ((q, m),) = ahead.items()
                if q <= new:
                    peers[j].cur = m
                    ahead.clear()
                else:
                    self._multi.add(j)
                continue
            p = peers[j]
            due = None
            for q in ahead:
                if q <= new and (due is None or q > due):
                    due = q
            if due is not None:
                p.cur = ahead[due]
                for q in [q for q in ahead if q <= new]:
                    del ahead[q]
            if ahead:
                self._multi.add(j)
        self._waiting = waiting
        self._silent_from = None
        return new, inbox

    def statistics(self) -> dict[str, int]:
        return {"round": self.round, **self.counters}

    def _peer(self, j: int, now: float) -> _Peer[M]:
        p = self._peers.get(j)
        if p is None:
            p = _Peer(since=now)
            self._peers[j] = p
        return p
