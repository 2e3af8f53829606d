"""What a view holds of many robots at once, as columns: what the judge reads of each (present,
round, changed, reading version) and what the status counts (a cost), without a Python step per
packed robot. The monitor waits four times as long as its last look before the next: at 100,000
robots a look robot by robot took about a second, and the swarm's convergence was seen seconds late.
tests/test_held.py holds them to the reports read one by one."""

from __future__ import annotations

import operator
import statistics
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from itertools import repeat
from typing import Any

import numpy as np
import numpy.typing as npt

from agent.protocol.reports import Report, Stats
from deploy.observe.packed_view import PackedReport, Source

Ints = npt.NDArray[np.int64]
Bools = npt.NDArray[np.bool_]
NONE = -1  # a sense_version that is None (versions are naturals: the decoders refuse the rest)


@dataclass(frozen=True)
class Held:
    """Per robot of `ids`, in their order: what the view's report of it says (False and 0 where
    it has none)."""

    ids: Ints
    present: Bools
    round: Ints
    changed: Ints
    sense_version: Ints  # NONE for None
    reachable: Bools  # its node has a cost
    stats: list[Stats]  # of the reports present, a packed process's once (packed_view.stats_once)


def held(reports: Mapping[int, Report | PackedReport], sources: Iterable[Source], ids: Sequence[int]) -> Held:
    """What `reports` (a SwarmView's; its packed robots' from `sources`) hold of robots `ids`."""
    at = np.asarray(ids, dtype=np.int64).reshape(-1)
    size = int(at.max()) + 1 if len(at) else 0
    want = np.zeros(size, bool)
    want[at] = True
    present, reachable = np.zeros(size, bool), np.zeros(size, bool)
    rnd, changed, sv = np.zeros(size, np.int64), np.zeros(size, np.int64), np.full(size, NONE, np.int64)
    stats: list[Stats] = []
    get = reports.get
    for src in sources:
        lo, hi = src.lo, min(src.lo + len(src.entries), size)
        if hi <= lo or not want[lo:hi].any():
            continue
        w = hi - lo
        entries = src.entries[:w]
        # the robot's report is this source's entry of it (not a report of its own, none, or dropped)
        mine = np.fromiter(map(operator.is_, map(get, range(lo, hi)), entries), bool, w)
        mine &= np.fromiter(map(operator.is_not, entries, repeat(None)), bool, w)
        if not mine.any():
            continue
        part = slice(lo, hi)
        present[part] |= mine
        rnd[part] = np.where(mine, src.rounds[:w], rnd[part])
        changed[part] = np.where(mine, src.changed[:w], changed[part])
        sv[part] = np.where(mine, src.sense_version[:w], sv[part])
        reachable[part] = np.where(mine, src.reachable[:w], reachable[part])
        if (mine & want[part]).any():
            assert src.stats is not None  # set with the batch that brought its first row
            stats.append(src.stats)
    for rid, rep in reports.items():
        if type(rep) is PackedReport or not 0 <= rid < size:
            continue
        present[rid], rnd[rid], changed[rid] = True, rep.round, rep.changed
        sv[rid] = NONE if rep.sense_version is None else rep.sense_version
        reachable[rid] = rep.node.cost is not None
        if want[rid]:
            stats.append(rep.stats)
    return Held(at, present[at], rnd[at], changed[at], sv[at], reachable[at], stats)


def expected_versions(sense_versions: Mapping[int, int], ids: Sequence[int]) -> Ints:
    """The world's reading version of each robot of ids; -2 (no report's) where it has none."""
    versions = map(sense_versions.get, ids)
    return np.fromiter((v if type(v) is int else -2 for v in versions), np.int64, len(ids))


def totals_of(stats: list[Stats], refused: Mapping[str, int], unresolved: int) -> dict[str, Any]:
    """result.json's `totals` from the live robots' stats (a packed process's once), what the view
    refused, and how many live robots it has not resolved."""
    medians = [s.round_ms for s in stats if s.round_ms is not None]
    bad_reasons: Counter[str] = Counter()
    for s in stats:
        if s.bad_reasons:
            bad_reasons.update(s.bad_reasons)
    return {
        "messages": sum(s.received for s in stats),
        "bytes": sum(s.bytes_received for s in stats),
        "sent": sum(s.sent for s in stats),
        "bad": sum(s.bad for s in stats),  # decoding validated them: counts are ints >= 0
        "bad_reasons": dict(sorted(bad_reasons.items())),  # the agents' rejected payloads
        "refused_reports": dict(sorted(refused.items())),  # what the view refused
        "unresolved": unresolved,
        "dropped_timeout": sum(s.dropped_timeout for s in stats),
        "dropped_liveliness": sum(s.dropped_liveliness for s in stats),
        "jumps": sum(s.jumps for s in stats),
        "repeats": sum(s.repeats for s in stats),
        "round_ms_median": round(statistics.median(medians), 3) if medians else None,
    }
