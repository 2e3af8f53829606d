"""What an agent tells observers: its report (its node's, its last change, its statistics), full or
short, each a positional msgpack array led by its version (docs/protocol.md, "Reports"); decoders raise
MessageError for anything that is not a valid report, never another exception.

A robot of the swept model reports its SweptReport (costs, next and hops per heading bin) in version 3;
the short form leaves out a node part that is unchanged since the robot's latest full report."""

from __future__ import annotations

import math
from typing import Any, NamedTuple, cast

import msgpack

from agent.core.fields import MessageError
from agent.core.limits import MAX_ROBOTS
from agent.core.swept.node import SweptReport
from agent.core.swept.place import BINS
from agent.core.types import (
    NodeReport,
    SafetyClass,
)
from agent.protocol.messages import packer

REPORT_VERSION = 2  # a report is an array led by its own version: v1 was a string-keyed map


SWEPT_REPORT_VERSION = 3  # v2's array with a SweptReport's node part: per-bin costs, next and hops


# NodeReport's (and SweptReport's) cls .. neighbors: what a full report carries besides id and round
NODE_PART = slice(2, 9)


_FULL, _SHORT = 13, 7  # elements of the two forms


_STATS = 14  # elements of the stats array


_CLASSES = {c.value: c for c in SafetyClass}


# What NamedTuple._make does, without its Python-level call: the monitor builds these for every report.
# The caller passes every field (no defaults are applied).
_new = tuple.__new__


class Stats(NamedTuple):
    """An agent's counters, in the order its reports carry them (docs/protocol.md, "Reports")."""

    sent: int  # state messages published
    repeats: int  # of them re-published while waiting
    lost: int  # dropped by fault injection
    received: int  # neighbours' state messages taken
    bytes_received: int
    bad: int  # payloads rejected
    duplicate: int
    stale: int
    dropped_timeout: int
    dropped_liveliness: int
    rejoined: int
    jumps: int
    round_ms: float | None  # median of the latest round durations (None: no round finished yet)
    bad_reasons: dict[str, int] | None  # the rejected payloads by reason; None while there are none


class Report(NamedTuple):
    """A robot's latest report as an observer holds it: round, last change, reading version and
    statistics of the latest report, the node as of the robot's latest full report."""

    id: int
    round: int
    changed: int  # the round in which cost, next hop, seq or request last changed, or it jumped to
    sense_version: int | None  # version of the reading the round used (None: not from the world service)
    stats: Stats
    node: NodeReport  # node.round is the round of the full report it came in; swept: its best bin
    plan: SweptReport | None = None  # the model's own report where it says more than `node` (the swept bins)


def settled_state(report: NodeReport | SweptReport) -> tuple[object, ...]:
    """What must stay unchanged for a report's changed round to stay: cost, next hop, seq and request
    (NodeReport.settled_state), or in the swept model every bin's cost and next state."""
    if isinstance(report, SweptReport):
        return (report.costs, report.next, report.seq, report.request)
    return report.settled_state()


class ChangeRound:
    """A robot's `changed` round, as its reports carry it: the round in which its settled state last
    changed (a seq flooding or a request is work too), or the round it jumped to. Rounds skipped by a
    jump (it joined late, or its neighbours had dropped it) were not run, so they are not quiet
    rounds: the state from before the jump may be all it has yet, with neighbours still unheard.
    agent/protocol/report_batch.py applies the same rule to a packed process's rows at once."""

    __slots__ = ("_round", "changed", "state")

    def __init__(self) -> None:
        self.changed = 0
        self.state: tuple[object, ...] = ()  # the settled state of the latest report
        self._round: int | None = None

    def see(self, report: NodeReport | SweptReport) -> int:
        """Take the robot's report of its next round; returns its changed round."""
        state = settled_state(report)
        if self._round is None or report.round != self._round + 1 or state != self.state:
            self.changed = report.round
        self._round, self.state = report.round, state
        return self.changed


def encode_report(
    report: NodeReport | SweptReport,
    *,
    changed: int,
    sense_version: int | None,
    stats: Stats,
    base: int | None = None,
) -> bytes:
    """The full form, or with `base` (the round of this robot's latest full report, whose node part
    this one repeats) the short form without the node part."""
    v = SWEPT_REPORT_VERSION if type(report) is SweptReport else REPORT_VERSION
    head = (v, report.id, report.round, changed, sense_version, stats)
    node = cast("tuple[object, ...]", report[NODE_PART])
    return packer.pack(head + node if base is None else (*head, base))


def decode_report(payload: bytes, rid: int, known: Report | None = None) -> Report | None:
    """The report in `payload`, which came on robot rid's key (report/<rid> or its batch entry);
    `known` is this observer's latest Report of robot rid, which a short report refers to. None: a
    short report whose full report the observer has not got (it joined late or lost it); the robot's
    next full report will do. Raises MessageError if malformed or about another robot.

    The checks are written out rather than one call per field: the monitor decodes every report of
    the swarm, and a function call costs as much as the check it makes."""
    try:
        m = msgpack.unpackb(payload, use_list=False)  # tuples: nbrs is the NodeReport's tuple as it is
    except Exception as exc:  # noqa: BLE001 - msgpack raises several unrelated types for garbage
        raise MessageError(f"report: undecodable ({type(exc).__name__})") from None
    if type(m) is not tuple or len(m) not in (_FULL, _SHORT):
        raise MessageError("report: not a report array")
    v, named, rnd, changed, sv, stats = m[:6]
    if type(v) is not int or v not in (REPORT_VERSION, SWEPT_REPORT_VERSION):
        raise MessageError(f"report: unknown version {v!r}")
    if type(named) is not int or named != rid:
        raise MessageError(f"report: id {named!r} on robot {rid}'s key")
    if not (_naturals((rnd, changed)) and (sv is None or type(sv) is int and sv >= 0)):
        raise MessageError("report: round, changed or sv is not a natural number")
    stats = decode_stats(stats)
    if len(m) == _SHORT:
        base = m[6]
        if type(base) is not int or not 0 <= base <= rnd:
            raise MessageError("report: base is not a round up to this one")
        if known is None or known.node.round != base or (known.plan is None) != (v == REPORT_VERSION):
            return None
        return _new(Report, (rid, rnd, changed, sv, stats, known.node, known.plan))
    if v == SWEPT_REPORT_VERSION:
        swept = _swept_node(rid, rnd, m)
        return _new(Report, (rid, rnd, changed, sv, stats, swept.node_report(), swept))
    return _new(Report, (rid, rnd, changed, sv, stats, _node(rid, rnd, m), None))


def _naturals(xs: tuple) -> bool:
    """Is every x an int >= 0 (a bool is not)?"""
    for x in xs:
        if type(x) is not int or x < 0:
            return False
    return True


def _finite(x: Any) -> bool:
    """A finite int or float (not a bool)."""
    return (type(x) is float or type(x) is int) and math.isfinite(x)


def decode_stats(s: Any) -> Stats:
    """The stats array of a report or a report batch (msgpack-decoded with tuples), validated."""
    if type(s) is not tuple or len(s) != _STATS:
        raise MessageError("report: stats is not a stats array")
    if not _naturals(s[:-2]):
        raise MessageError("report: a counter is not a natural number")
    ms, reasons = s[-2:]
    if ms is not None and not (_finite(ms) and ms >= 0):
        raise MessageError("report: round_ms is not a duration")
    if reasons is not None and not (
        type(reasons) is dict
        and reasons
        and all(type(k) is str for k in reasons)
        and _naturals(tuple(reasons.values()))
    ):
        raise MessageError("report: bad_reasons is not a map of counts")
    return _new(Stats, s)


def _node(rid: int, rnd: int, m: tuple) -> NodeReport:
    """The node part of a full report m, validated."""
    cls, gamma, theta_d, cost, next_hop, hops, nbrs = m[6:]
    if type(cls) is not str or cls not in _CLASSES:
        raise MessageError(f"report: unknown class {cls!r}")
    if not (_finite(gamma) and (theta_d is None or _finite(theta_d))):
        raise MessageError("report: gamma or theta_d is not a finite number")
    if cost is not None and not (_finite(cost) and cost >= 0):
        raise MessageError("report: cost is not a finite number >= 0")
    if not (
        (next_hop is None or type(next_hop) is int and next_hop >= 0)
        and (hops is None or type(hops) is int and hops >= 0)
    ):
        raise MessageError("report: next_hop or hops is not a natural number")
    if type(nbrs) is not tuple or not _naturals(nbrs):
        raise MessageError("report: nbrs is not an array of robot ids")
    theta_d = None if theta_d is None else float(theta_d)
    cost = None if cost is None else float(cost)
    # seq and request stay the defaults: a report does not carry them
    return _new(
        NodeReport, (rid, rnd, _CLASSES[cls], float(gamma), theta_d, cost, next_hop, hops, nbrs, 0, False)
    )


def _swept_node(rid: int, rnd: int, m: tuple) -> SweptReport:
    """The node part of a full swept report m, validated: BINS costs (finite, >= 0, or nil), next
    hops ([robot, bin] or nil) and hop counts (natural or nil), nil together."""
    cls, gamma, theta_d, costs, nxt, hops, nbrs = m[6:]
    if type(cls) is not str or cls not in _CLASSES:
        raise MessageError(f"report: unknown class {cls!r}")
    if not (_finite(gamma) and (theta_d is None or _finite(theta_d))):
        raise MessageError("report: gamma or theta_d is not a finite number")
    if not (type(costs) is tuple and type(nxt) is tuple and type(hops) is tuple) or not (
        len(costs) == len(nxt) == len(hops) == BINS
    ):
        raise MessageError(f"report: costs, next and hops are not {BINS} bins each")
    for c, n, h in zip(costs, nxt, hops, strict=True):
        if c is None:
            if n is not None or h is not None:
                raise MessageError("report: next or hops on a bin without a cost")
            continue
        if not (_finite(c) and c >= 0 and type(h) is int and h >= 0):
            raise MessageError("report: a bin's cost or hops is out of range")
        if n is not None and not (
            type(n) is tuple and len(n) == 2 and _naturals(n) and n[1] < BINS and n[0] < MAX_ROBOTS
        ):
            raise MessageError("report: a bin's next is not [robot, bin]")
    if type(nbrs) is not tuple or not _naturals(nbrs):
        raise MessageError("report: nbrs is not an array of robot ids")
    return SweptReport(
        rid,
        rnd,
        _CLASSES[cls],
        float(gamma),
        None if theta_d is None else float(theta_d),
        tuple(None if c is None else float(c) for c in costs),
        nxt,
        hops,
        nbrs,
    )
