"""The columnar report batch: one report per packed process per round, for all the robots it hosts.

A process that steps its K robots as one numpy batch (agent/run/packed/loop.py) hands ReportBatcher whole
columns each round; the batcher works out each robot's `changed` round by the rules of a robot's own
reports (agent/run/agent.py `Agent._report`) and returns one payload for `reports/<lo>-<hi>`, or None
when nothing is due. The payload names the round once for every hosted robot (a bitmap of the ids
hosted over lo..hi) and carries rows only for the robots whose report changed in its last SPAN
batches (so an observer that lost fewer than SPAN in a row holds every row again: `p`, the base, is
the round of the batch SPAN back), and for all of them in the first SPAN batches and every
`full_every` rounds, so an observer that lost the first or joined late catches up. The columns
travel as raw little-endian arrays: a round in which few robots changed costs O(changed) bytes and
CPU at both ends. docs/protocol.md, "Report batches", has the format; decode_report_batch is its
strict decoder.

A model whose report says more than one cost per robot (its `report_form`, agent/core/models.py
ReportForm) has a version of its own that adds its columns, each of a fixed width a row; its `c`, `nh`
and `hp` are still the robot's best (its report's node_report), so an observer that draws one cost per
robot reads any version.

The per-robot reports of agent/protocol/messages.py stay: a robot alone in its process and the scalar runtime
send them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np
import numpy.typing as npt

from agent.core.columns import union_rows
from agent.core.limits import MAX_ROUND
from agent.core.models import ReportForm, batch_form
from agent.core.types import SafetyClass
from agent.protocol.messages import QUIET_ROUNDS, MessageError
from agent.protocol.report_plan import Plan, take_rows
from agent.protocol.report_rows import Given, ReportColumns, every_row, gather, touched_rows
from agent.protocol.reports import Stats, decode_stats

REPORT_BATCH_VERSION = 1  # a model's own form has its own (ReportForm.batch_version)
SPAN = 3  # a row that differed is carried in this many batches in a row (the router may drop one)
CLASS_CODES = ("S", "SM", "U")  # cls column: the index of the SafetyClass value

I64 = npt.NDArray[np.int64]
F64 = npt.NDArray[np.float64]
I8 = npt.NDArray[np.int8]
Bools = npt.NDArray[np.bool_]

# The row columns: payload key, wire dtype (little-endian). "deg" is each row's neighbour count, "nb"
# (not a row column) their ids one row after another. Ids, rounds and hops travel as int32: half the
# bytes of a full batch, most of which are neighbour ids.
_INT32 = MAX_ROUND  # ids, rounds and hops travel as int32
_COLUMNS = (
    ("id", "<i4"),
    ("cls", "<i1"),
    ("g", "<f8"),
    ("th", "<f8"),
    ("c", "<f8"),
    ("nh", "<i4"),
    ("hp", "<i4"),
    ("ch", "<i4"),
    ("sv", "<i4"),
    ("deg", "<i4"),
)
_KEYS = frozenset({"v", "r", "p", "full", "n", "h", "st", "nb"} | {k for k, _ in _COLUMNS})


def is_report_batch(payload: bytes) -> bool:
    """Is this a columnar report batch (a msgpack map) rather than an [id, payload, ...] batch (an
    array)? Both travel on reports/<lo>-<hi>; the first byte tells them apart without decoding."""
    return bool(payload) and (0x80 <= payload[0] <= 0x8F or payload[0] in (0xDE, 0xDF))


@dataclass(frozen=True)
class ReportBatch:
    """A decoded report batch. Row columns are aligned (one entry per row); rows[:n] are the robots
    whose report changed since the batch of round `prev`, rows[n:] (a full batch only) the others."""

    round: int
    prev: int  # the round of the process's previous report batch (-1: none)
    full: bool  # every hosted robot has a row
    n: int
    hosted: I64  # the ids of the robots the process hosts, ascending
    stats: Stats  # the process's totals
    ids: I64
    cls: I8  # index into CLASS_CODES
    gamma: F64
    theta_d: F64  # NaN: None
    cost: F64  # NaN: None (no route)
    next_hop: I64  # -1: None
    hops: I64  # -1: None
    changed: I64
    sense_version: I64  # -1: None
    nbr_offsets: I64  # CSR into nbr_ids, length rows + 1
    nbr_ids: I64
    refused: int  # rows for a robot outside lo..hi, dropped
    form: ReportForm | None = None  # the model's own, whose columns `plan` holds
    plan: Plan | None = None  # per row, in form.columns' order


class ReportBatcher:
    """The report batches of the packed process of robots lo..hi. Call encode once every round, with
    the columns of every robot the process hosts now.

    A batch is due when a robot's row (node part, changed round or reading version) differs from the
    previous round's, the set of hosted robots changed, `report_every` rounds passed since the last
    batch, a robot reached QUIET_ROUNDS past its change (the round the judge waits for), or a full
    batch is due (every `full_every` rounds). A batch due only for changes or rounds waits until
    `change_gap` seconds passed since the last one (full ones and a change of the hosted robots do
    not wait): it then carries every row that differed in the rounds it waited, so a view that takes
    it holds what it would have held from a batch every round. The first `first_fulls` batches are
    full. With the model's own report `form`, every call gives its columns too (`plan`)."""

    def __init__(
        self,
        lo: int,
        hi: int,
        *,
        report_every: int = 2,
        full_every: int = 8,
        report_gap: float = 0.0,
        full_gap: float = 0.0,
        change_gap: float = 0.0,
        form: ReportForm | None = None,
        first_fulls: int = SPAN,
    ) -> None:
        if hi < lo or lo < 0 or hi > _INT32:
            raise ValueError(f"report batch of robots {lo}..{hi}")
        self.lo, self.hi = lo, hi
        self.form = form
        self.report_every = report_every
        self.full_every = full_every
        # [s] and at least this long apart, on the caller's clock (`now`): a process that runs a
        # hundred rounds a second must not send its observers a hundred unchanged batches, and a
        # full one every eighth
        self.report_gap, self.full_gap, self.change_gap = report_gap, full_gap, change_gap
        self._owed: I64 | None = None  # ids of rows that differed in rounds whose due batch waited
        self._sent_at = self._full_at = 0.0
        self._prev: ReportColumns | None = None
        self._hosted: tuple[I64 | None, bytes] = (None, b"")  # ids and their bitmap, as last packed
        self._round = -1  # the round of the last call
        self._sent_round = -1
        self._full_round: int | None = None
        # An observer holds no row before it takes a full batch, and no delta makes up for a lost
        # first one: the first `first_fulls` batches are full, so that losing fewer in a row costs
        # nothing (a monitor that lost a process's first batch held its robots unresolved for full_gap)
        if first_fulls < 1:
            raise ValueError("report batch: the first batch is full")
        self._fulls_due = first_fulls
        # (round, ids whose row differed, their positions in `hosted`, hosted) of the last SPAN sent
        self._sent: list[tuple[int, I64, I64, I64]] = []

    def encode(
        self,
        round_no: int,
        ids: np.ndarray,
        cls: np.ndarray,
        gamma: np.ndarray,
        theta_d: np.ndarray,
        cost: np.ndarray,
        next_hop: np.ndarray,
        hops: np.ndarray,
        seq: np.ndarray,
        request: np.ndarray,
        nbr_offsets: np.ndarray,
        nbr_ids: np.ndarray,
        sense_version: np.ndarray,
        stats: Stats,
        now: float = 0.0,
        plan: Plan | None = None,
        late: np.ndarray | None = None,
        touched: np.ndarray | None = None,
    ) -> bytes | None:
        """The payload for keys.report_batch(lo, hi) of round `round_no`, or None if none is due;
        `plan`: the columns of the batcher's report form (and only with one); `late`: rows that count
        as changed this round whatever they say (agent/run/packed/late.py); `touched`: the positions
        of the only rows whose columns may differ from the last call's, the robots, their neighbour
        lists and their readings' versions being the last call's (the batch core's touched rows,
        agent/core/columns.py Hosted); None: any."""
        form = self.form
        if (form is None) != (plan is None):
            raise ValueError("report batch: model columns without their form, or a form without them")
        given = Given(ids, cls, gamma, theta_d, cost, next_hop, hops, seq, request, nbr_offsets, nbr_ids,
                      sense_version, plan, late)  # fmt: skip
        prev = self._prev
        jumped = self._round >= 0 and round_no != self._round + 1
        if touched is None or prev is None or not len(prev.ids) or jumped:
            cur, differs, hosted_changed = every_row(self.lo, self.hi, form, prev, round_no, jumped, given)
        else:
            cur, hosted_changed = prev, False
            differs = touched_rows(form, prev, round_no, np.asarray(touched, np.int64), given)
        self._round = round_no
        self._prev = cur

        full = self._fulls_due > 0 or (
            self._full_round is not None
            and round_no - self._full_round >= self.full_every
            and now - self._full_at >= self.full_gap
        )
        due = (
            full
            or hosted_changed
            or self._owed is not None
            or bool(len(differs))
            or (round_no - self._sent_round >= self.report_every and now - self._sent_at >= self.report_gap)
            or bool(np.any(cur.changed + QUIET_ROUNDS == round_no))
        )
        if not due:
            return None
        owed = cur.ids[:0] if self._owed is None else self._owed
        if not (full or hosted_changed) and now - self._sent_at < self.change_gap:
            self._owed = np.union1d(owed, cur.ids[differs])
            return None
        self._owed = None
        k = len(cur.ids)
        # (owed rows of robots that left are in no batch: they left)
        differs = union_rows(k, differs, _positions(cur.ids, owed))
        sent = self._sent  # rows that differed in the batches after the oldest kept are carried again
        rows = union_rows(
            k, differs, *(at if of is cur.ids else _positions(cur.ids, e) for _, e, at, of in sent[1:])
        )
        n = len(rows)
        if full:
            carried = np.zeros(k, dtype=np.bool_)
            carried[rows] = True
            rows = np.concatenate((rows, np.flatnonzero(~carried)))
            self._full_round, self._full_at = round_no, now
            self._fulls_due = max(self._fulls_due - 1, 0)
        base = sent[0][0] if sent else -1  # a view that took this round's batch or a later one has the rest
        payload = self._pack(round_no, cur, rows, n, full, stats, base)
        self._sent = [*sent[1 - SPAN :], (round_no, cur.ids[differs], differs, cur.ids)]
        self._sent_round, self._sent_at = round_no, now
        return payload

    def _pack(
        self, round_no: int, cur: ReportColumns, rows: I64, n: int, full: bool, stats: Stats, base: int
    ) -> bytes:
        if self._hosted[0] is not cur.ids:  # (the same robots' ids stay the same array)
            bits = np.zeros(self.hi - self.lo + 1, dtype=np.bool_)
            bits[cur.ids - self.lo] = True
            self._hosted = (cur.ids, np.packbits(bits, bitorder="little").tobytes())
        nb, _ = gather(cur.offsets, cur.nbr_ids, rows)
        deg = cur.offsets[rows + 1] - cur.offsets[rows]
        values: tuple[np.ndarray, ...] = (cur.ids[rows], cur.cls[rows], cur.gamma[rows], cur.theta_d[rows],
                                          cur.cost[rows], cur.next_hop[rows], cur.hops[rows], cur.changed[rows],
                                          cur.sense_version[rows], deg)  # fmt: skip
        m: dict[str, Any] = {
            "v": REPORT_BATCH_VERSION if self.form is None else self.form.batch_version,
            "r": round_no,
            "p": base,
            "full": full,
            "n": n,
            "h": self._hosted[1],
            "st": tuple(stats),
            "nb": nb.astype("<i4").tobytes(),
        }
        for (key, dtype), col in zip(_COLUMNS, values, strict=True):
            m[key] = col.astype(dtype).tobytes()
        if self.form is not None and cur.plan is not None:
            for (key, dtype, _), col in zip(self.form.columns, cur.plan, strict=True):
                m[key] = col[rows].astype(dtype).tobytes()
        packed: bytes = msgpack.packb(m, use_bin_type=True)
        return packed


def _positions(ids: I64, of: I64) -> I64:
    """The positions in `ids` (ascending) of the ids `of` among them."""
    at = np.minimum(np.searchsorted(ids, of), max(len(ids) - 1, 0))
    found: I64 = at[ids[at] == of] if len(ids) else ids[:0]
    return found


def own_reports(batch: ReportBatch, take: int) -> list[Any]:
    """The model's own reports of a batch's first `take` rows where they say more than one cost per
    robot (its report form's); none otherwise."""
    form, plan = batch.form, batch.plan
    if form is None or plan is None:
        return []
    off = batch.nbr_offsets.tolist()
    nbrs = batch.nbr_ids.tolist()
    heads = []
    for k in range(take):
        theta = float(batch.theta_d[k])
        heads.append((
            int(batch.ids[k]), batch.round, SafetyClass(CLASS_CODES[batch.cls[k]]), float(batch.gamma[k]),
            None if math.isnan(theta) else theta, tuple(nbrs[off[k] : off[k + 1]]),
        ))  # fmt: skip
    return form.reports(heads, take_rows(plan, slice(0, take)))


def _natural(x: Any) -> bool:
    return type(x) is int and x >= 0


def decode_report_batch(payload: bytes, lo: int, hi: int) -> ReportBatch:
    """The report batch in `payload`, which came on reports/<lo>-<hi>. Rows for a robot outside
    lo..hi are dropped and counted in `refused` (a batch speaks only for its own robots); anything
    else that is not a valid batch raises MessageError. No length in the payload is trusted: every
    column must hold exactly one entry per row, the bitmap exactly one bit per id of lo..hi."""
    try:
        m = msgpack.unpackb(payload, use_list=False, raw=False)
    except Exception as exc:  # noqa: BLE001 - msgpack raises several unrelated types for garbage
        raise MessageError(f"report batch: undecodable ({type(exc).__name__})") from None
    if type(m) is not dict:
        raise MessageError("report batch: not a report batch map")
    v = m.get("v")
    form = batch_form(v) if type(v) is int and set(m) != _KEYS else None
    extra = () if form is None else form.columns
    if set(m) != _KEYS | {key for key, _, _ in extra}:
        raise MessageError("report batch: not a report batch map")
    rnd, prev, full, n = m["r"], m["p"], m["full"], m["n"]
    if type(v) is not int or form is None and v != REPORT_BATCH_VERSION:
        raise MessageError(f"report batch: unknown version {v!r}")
    if not (
        _natural(rnd) and rnd <= MAX_ROUND and type(prev) is int and -1 <= prev < rnd and _natural(n)
        and type(full) is bool
    ):  # fmt: skip
        raise MessageError("report batch: r, p, n or full out of range")
    stats = decode_stats(m["st"])
    if any(
        type(m[key]) is not bytes for key in ("h", "nb", *(k for k, _ in _COLUMNS), *(k for k, _, _ in extra))
    ):
        raise MessageError("report batch: a column is not a byte string")
    width = hi - lo + 1
    h = m["h"]
    if len(h) != (width + 7) // 8:
        raise MessageError("report batch: the hosted bitmap does not match the key's range")
    bits = np.unpackbits(np.frombuffer(h, dtype=np.uint8), bitorder="little")
    if bits[width:].any():
        raise MessageError("report batch: the hosted bitmap has bits past the range")
    hosted_at = np.flatnonzero(bits[:width])
    rows = len(m["id"]) // 4
    cols: dict[str, np.ndarray] = {}
    for key, dtype in _COLUMNS:
        b = m[key]
        if len(b) != rows * np.dtype(dtype).itemsize:
            raise MessageError(f"report batch: column {key} does not have one entry per row")
        cols[key] = np.frombuffer(b, dtype=dtype)
    for key, dtype, width in extra:
        b = m[key]
        if len(b) != rows * width * np.dtype(dtype).itemsize:
            raise MessageError(f"report batch: column {key} does not have {width} entries per row")
        wide = np.float64 if np.dtype(dtype).kind == "f" else np.int64
        cols[key] = np.frombuffer(b, dtype=dtype).reshape(rows, width).astype(wide)
    if len(m["nb"]) % 4:
        raise MessageError("report batch: nb is not an array of ids")
    nb = np.frombuffer(m["nb"], dtype="<i4").astype(np.int64)
    ids = cols["id"].astype(np.int64)
    deg = cols["deg"].astype(np.int64)
    if n > rows or (not full and n != rows):
        raise MessageError("report batch: n does not count its changed rows")
    if np.any(np.diff(ids[:n]) <= 0) or np.any(np.diff(ids[n:]) <= 0):
        raise MessageError("report batch: row ids are not ascending")
    if np.any(deg < 0) or int(deg.sum()) != len(nb) or np.any(nb < 0):
        raise MessageError("report batch: the neighbour lists do not add up")
    offsets = np.zeros(rows + 1, dtype=np.int64)
    np.cumsum(deg, out=offsets[1:])
    keep = (ids >= lo) & (ids <= hi)
    refused = rows - int(keep.sum())
    if refused:
        kept = np.flatnonzero(keep)
        nb, _ = gather(offsets, nb, kept)
        offsets = np.zeros(len(kept) + 1, dtype=np.int64)
        np.cumsum(deg[kept], out=offsets[1:])
        n = int(keep[:n].sum())
        ids = ids[kept]
        cols = {key: col[kept] for key, col in cols.items()}
    if not bits[ids - lo].all():
        raise MessageError("report batch: a row for a robot the process does not host")
    if full and not np.array_equal(np.sort(ids), hosted_at + lo):
        raise MessageError("report batch: a full batch without a row for every hosted robot")
    cls, gamma, theta, cost = cols["cls"], cols["g"], cols["th"], cols["c"]
    nh, hp, ch, sv = cols["nh"], cols["hp"], cols["ch"], cols["sv"]
    if np.any((cls < 0) | (cls >= len(CLASS_CODES))):
        raise MessageError("report batch: unknown class")
    if not np.isfinite(gamma).all() or np.any(np.isinf(theta)):
        raise MessageError("report batch: gamma or theta_d is not a finite number")
    if np.any(np.isinf(cost) | (cost < 0)):
        raise MessageError("report batch: cost is not a finite number >= 0")
    if np.any(nh < -1) or np.any(hp < -1) or np.any(sv < -1) or np.any((ch < 0) | (ch > rnd)):
        raise MessageError("report batch: next_hop, hops, changed or sv out of range")
    if form is not None:
        form.check_columns(cols)
    return ReportBatch(
        round=rnd,
        prev=prev,
        full=full,
        n=n,
        hosted=hosted_at.astype(np.int64) + lo,
        stats=stats,
        ids=ids,
        cls=cls.astype(np.int8),
        gamma=gamma.astype(np.float64),
        theta_d=theta.astype(np.float64),
        cost=cost.astype(np.float64),
        next_hop=nh.astype(np.int64),
        hops=hp.astype(np.int64),
        changed=ch.astype(np.int64),
        sense_version=sv.astype(np.int64),
        nbr_offsets=offsets,
        nbr_ids=nb,
        refused=refused,
        form=form,
        plan=None if form is None else tuple(cols[key] for key, _, _ in extra),
    )
