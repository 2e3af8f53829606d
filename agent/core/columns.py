"""Many robots' rounds as numpy columns: what every batch core shares (each model's batch.py beside its
node, as agent/core/paper/batch.py).

Layout: robots by position k in `ids` (ascending); the edges of robot k, one per neighbour of its
reading in the reading's order, are positions off[k]..off[k+1] of the edge arrays (CSR). An inbox is
given per edge (`Inbox`): the message robot k holds from that neighbour, or none. Hosted keeps the
robots, their readings and their edges; Columns are a model's message columns."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ClassVar, Generic, NamedTuple, Self, TypeVar

import numpy as np
import numpy.typing as npt

from agent.core.types import Mission, SafetyClass, SensorReading

Floats = npt.NDArray[np.float64]
Ints = npt.NDArray[np.int64]
Bools = npt.NDArray[np.bool_]
Codes = npt.NDArray[np.int8]
S_CODE, SM_CODE, U_CODE = 0, 1, 2
CLASS_CODE = {SafetyClass.S: S_CODE, SafetyClass.SM: SM_CODE, SafetyClass.U: U_CODE}
CODE_CLASS = (SafetyClass.S, SafetyClass.SM, SafetyClass.U)
NONE = -1  # next_hop / hops of a robot without a route


class Columns:
    """Message columns, one row per robot or per edge: a dataclass of arrays whose fields, in order,
    are `columns` (Messages in the paper's batch core, each model its own). A subclass says when two
    rows are other messages (`differs`)."""

    columns: ClassVar[tuple[str, ...]]

    if TYPE_CHECKING:

        def __init__(self, *arrays: Any) -> None: ...  # the subclass's dataclass __init__

    def copy(self) -> Self:
        return type(self)(*(getattr(self, c).copy() for c in self.columns))

    def take(self, index: Ints | slice) -> Self:
        """The rows at `index` (gathering a table of senders onto edges; a slice: views)."""
        return type(self)(*(getattr(self, c)[index] for c in self.columns))

    def put(self, rows: Ints | slice, other: Self) -> None:
        """Rows `rows` become `other`'s, in order."""
        for c in self.columns:
            getattr(self, c)[rows] = getattr(other, c)

    def differs(self, other: Self) -> Bools:
        """Per row: is it another message than `other`'s row?"""
        raise NotImplementedError


C = TypeVar("C", bound=Columns)


@dataclass
class Inbox(Generic[C]):
    """Per edge: whether robot owner[e] holds a message from neighbour nbr[e], and that message."""

    heard: Bools
    msgs: C

    def copy(self) -> Inbox[C]:
        return Inbox(self.heard.copy(), self.msgs.copy())

    def take(self, edges: Ints) -> Inbox[C]:
        """The inbox of these edges only (their positions, in this order)."""
        return Inbox(self.heard[edges], self.msgs.take(edges))

    def differs(self, other: Inbox[C]) -> Bools:
        """Per edge: does robot owner[e] hold something else from nbr[e] than in `other`?"""
        out: Bools = (self.heard != other.heard) | self.msgs.differs(other.msgs)
        return out


def segment_min(values: Floats | Ints, starts: Ints, empty: Bools, fill: float) -> Floats | Ints:
    """Per segment (CSR starts) of the first axis, the minimum of `values`, `fill` for an empty segment."""
    # A sentinel at the end keeps every start a valid index (reduceat needs that); it is `fill`, so
    # the last segment's minimum does not change.
    padded = np.concatenate([values, np.full((1, *values.shape[1:]), fill, dtype=values.dtype)])
    out = np.minimum.reduceat(padded, starts)
    out[empty] = fill
    return out


class Hosted:
    """What every batch core (each model's batch.py, as agent/core/paper/batch.py) does alike: the
    robots it hosts, by position k in ascending `ids`, with their readings, and the edges of those
    readings (CSR: robot k's are off[k]..off[k+1] of owner and nbr). The per-robot state arrays named
    in `state` keep their rows through `add` and `remove`; a joiner's rows are zeros (no route, seq 0)."""

    seq: Ints  # every core's state: its robots' route sequence numbers
    mission: Mission

    def __init__(self, ids: Iterable[int], state: tuple[str, ...]) -> None:
        self.ids: Ints = np.array(sorted(set(ids)), np.int64)
        self._state_names = state
        self._readings: dict[int, SensorReading] = {}
        self._built = False
        # edges (CSR)
        self.off: Ints = np.zeros(1, np.int64)
        self.owner: Ints = np.zeros(0, np.int64)  # position of the robot an edge belongs to
        self.nbr: Ints = np.zeros(0, np.int64)  # the neighbour's id
        # After a step: the positions of the robots whose row of its outcome may differ from the step
        # before's (those computed anew; the others said what they said then), ascending; None: any.
        # The callers' per-round passes (reports, batches, the held table) follow these rows.
        self.touched: Ints | None = None

    # --- membership and readings ----------------------------------------------------------------------

    def position(self, rid: int) -> int:
        k = int(np.searchsorted(self.ids, rid))
        if k == len(self.ids) or self.ids[k] != rid:
            raise KeyError(rid)
        return k

    def set_reading(self, rid: int, reading: SensorReading) -> None:
        self.position(rid)
        self._readings[rid] = reading
        self._built = False

    def add(self, rid: int, reading: SensorReading) -> None:
        """A robot joins with a fresh node (no route, seq 0)."""
        if rid in self._readings or (len(self.ids) and np.any(self.ids == rid)):
            raise ValueError(f"robot {rid} is hosted already")
        self._remap(np.array(sorted({*self.ids.tolist(), rid}), np.int64))
        self._readings[rid] = reading

    def remove(self, rid: int) -> None:
        self.position(rid)
        self._readings.pop(rid, None)
        self._remap(self.ids[self.ids != rid])

    def set_mission(self, mission: Mission) -> None:
        """A new mission (the object measured anew): every robot works out its class, place and edges
        from its reading again with it; the route state (`state`: seq, feasibility distances) stays,
        as after new readings, so that no robot's sequence numbers go back."""
        self.mission = mission
        self._forget()

    @property
    def state_names(self) -> tuple[str, ...]:
        """The per-robot state arrays that outlive a round (kept across a change of membership)."""
        return tuple(self._state_names)

    def _remap(self, ids: Ints) -> None:
        keep = np.isin(ids, self.ids)
        old = np.searchsorted(self.ids, ids[keep])
        for name in self._state_names:
            was = getattr(self, name)
            new = np.zeros((len(ids), *was.shape[1:]), dtype=was.dtype)
            new[keep] = was[old]
            setattr(self, name, new)
        self.ids = ids
        self.touched = None  # positions moved
        self._forget()

    def _forget(self) -> None:
        """The readings or the robots changed: whatever was worked out from them is stale."""
        self._built = False

    def _check_readings(self) -> None:
        missing = [int(r) for r in self.ids if int(r) not in self._readings]
        if missing:
            raise ValueError(f"no reading for robots {missing[:5]}")

    def _build(self) -> None:
        raise NotImplementedError

    def edges(self) -> tuple[Ints, Ints]:
        """(owner position, neighbour id) of every edge, for callers that gather an inbox."""
        if not self._built:
            self._build()
        return self.owner, self.nbr

    def reading_of(self, k: int) -> SensorReading:
        """The reading of the robot at position k."""
        return self._readings[int(self.ids[k])]

    def neighbors_of(self, k: int) -> tuple[int, ...]:
        if not self._built:
            self._build()
        return tuple(self.nbr[self.off[k] : self.off[k + 1]].tolist())


class Hearers(NamedTuple):
    """Who hears whom: the robots (by position) that hear sender senders[j] are at[start[j]:start[j + 1]]."""

    senders: Ints  # every neighbour id of the edges, ascending, once
    start: Ints
    at: Ints


def hearers(owner: Ints, nbr: Ints) -> Hearers:
    """The Hearers of edges (owner[e] hears nbr[e])."""
    order = np.argsort(nbr, kind="stable")
    senders, first = np.unique(nbr[order], return_index=True)
    start = np.append(first, len(nbr)).astype(np.int64)
    return Hearers(senders.astype(np.int64), start, owner[order])


def heard_by(h: Hearers, senders: Ints) -> Ints:
    """The positions of the robots that hear one of `senders` (a robot once per sender it hears)."""
    if not len(h.senders):
        return h.at
    pos = np.minimum(np.searchsorted(h.senders, senders), len(h.senders) - 1)
    pos = pos[h.senders[pos] == senders]
    lo = h.start[pos]
    counts = h.start[pos + 1] - lo
    picked: Ints = h.at[np.repeat(lo - np.cumsum(counts) + counts, counts) + np.arange(int(counts.sum()))]
    return picked


def sub_edges(off: Ints, robots: Ints) -> tuple[Ints, Ints, Ints]:
    """The CSR of the robots at positions `robots` alone: (off, owner, the edges' old positions)."""
    degree = off[robots + 1] - off[robots]
    sub = np.zeros(len(robots) + 1, np.int64)
    np.cumsum(degree, out=sub[1:])
    owner = np.repeat(np.arange(len(robots), dtype=np.int64), degree)
    edges = (off[robots][owner] + (np.arange(sub[-1], dtype=np.int64) - sub[:-1][owner])).astype(np.int64)
    return sub, owner, edges


def same_floats(a: Floats, b: Floats) -> Bools:
    """a == b elementwise, NaN (None) equal to NaN."""
    out: Bools = (a == b) | (np.isnan(a) & np.isnan(b))
    return out


def union_rows(n: int, *parts: Ints) -> Ints:
    """The positions (of n) in any of `parts`, ascending, once. A mask of n: cheaper here than sorting
    even a few hundred positions."""
    mask = np.zeros(n, bool)
    for p in parts:
        mask[p] = True
    return np.flatnonzero(mask)
