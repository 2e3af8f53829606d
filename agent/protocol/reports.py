"""What an agent tells observers: its report (its node's, its last change, its statistics), full or
short, each a positional msgpack array led by its version (docs/protocol.md, "Reports"); decoders raise
MessageError for anything that is not a valid report, never another exception.

A model whose report says more than one cost per robot has its own version and node part (its
`report_form`, agent/core/models.py ReportForm); the short form leaves out a node part that is
unchanged since the robot's latest full report."""

from __future__ import annotations

import math
from typing import Any, NamedTuple, cast

import msgpack

from agent.core.fields import MessageError
from agent.core.limits import MAX_ROUND
from agent.core.models import PlanReport, form_of, report_form
from agent.core.types import (
    NodeReport,
    SafetyClass,
)
from agent.protocol.messages import packer

# a report is an array led by its own version: v1 was a string-keyed map; a model's own report form
# has its own (agent/core/models.py ReportForm)
REPORT_VERSION = 2


# NodeReport's (and a model's own report's) cls .. neighbors: what a full report carries besides id
# and round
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
    node: NodeReport  # node.round is the round of the full report it came in; of `plan`: its best
    plan: PlanReport | None = None  # the model's own report where it says more than `node`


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

    def see(self, report: NodeReport | PlanReport, *, late: bool = False) -> int:
        """Take the robot's report of its next round; returns its changed round. `late`: it counts as
        changed whatever it says (a change of its that its neighbours hear only now)."""
        state = report.settled_state()
        if late or self._round is None or report.round != self._round + 1 or state != self.state:
            self.changed = report.round
        self._round, self.state = report.round, state
        return self.changed


def encode_report(
    report: NodeReport | PlanReport,
    *,
    changed: int,
    sense_version: int | None,
    stats: Stats,
    base: int | None = None,
) -> bytes:
    """The full form, or with `base` (the round of this robot's latest full report, whose node part
    this one repeats) the short form without the node part."""
    form = form_of(report)
    v = REPORT_VERSION if form is None else form.version
    head = (v, report.id, report.round, changed, sense_version, stats)
    node = cast("tuple[object, ...]", report)[NODE_PART]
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
    form = None if v == REPORT_VERSION or type(v) is not int else report_form(v)
    if type(v) is not int or v != REPORT_VERSION and form is None:
        raise MessageError(f"report: unknown version {v!r}")
    if type(named) is not int or named != rid:
        raise MessageError(f"report: id {named!r} on robot {rid}'s key")
    if not (_naturals((rnd, changed)) and (sv is None or type(sv) is int and sv >= 0)):
        raise MessageError("report: round, changed or sv is not a natural number")
    if rnd > MAX_ROUND or changed > rnd:
        raise MessageError("report: round past MAX_ROUND, or changed past round")
    stats = decode_stats(stats)
    if len(m) == _SHORT:
        base = m[6]
        if type(base) is not int or not 0 <= base <= rnd:
            raise MessageError("report: base is not a round up to this one")
        if known is None or known.node.round != base or form_of(known.plan) is not form:
            return None
        return _new(Report, (rid, rnd, changed, sv, stats, known.node, known.plan))
    if form is not None:
        plan = form.node_part(rid, rnd, m[6:])
        return _new(Report, (rid, rnd, changed, sv, stats, plan.node_report(), plan))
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
