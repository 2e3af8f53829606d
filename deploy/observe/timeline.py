"""What a run records for `swarmpath view --replay DIR`, and the changes the live view pushes.

A `Tracker` holds, robot by robot, what the view draws of it (a row: class, cost, next hop, theta_d in
the global frame, gamma, neighbours) as last taken from a SwarmView, and hands out only the rows that
changed since. The live view pushes those to the page; a `Timeline` appends them to DIR/timeline.msgpack
(four a second at most), so a replay needs only the rows that changed, the world's changes and a
few status figures per record:

    header  {"format": "swarmpath-timeline", "v": 1, "truth": world/truth when the recording began}
    record  {"t": s since the first record, "round": int, "rows": [row, ...], "ops": [op record, ...],
             "dead": [id, ...] (only when it changed), "status": {"alive", "reported", "settled", ...}}
    row     [id, class code (0 S, 1 SM, 2 U), cost|nil, next_hop|nil, theta_d|nil, gamma, [neighbours]]

Every entry is one msgpack object, appended and flushed as it is made: a run that dies leaves every
record but the one being written.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import msgpack

from agent.core.geometry import mod_pi
from agent.core.types import NodeReport, SafetyClass
from sim_world.modes import open_private

if TYPE_CHECKING:
    from deploy.observe.view import SwarmView

FORMAT, VERSION = "swarmpath-timeline", 1
TIMELINE_NAME = "timeline.msgpack"
CLASS_CODE = {SafetyClass.S: 0, SafetyClass.SM: 1, SafetyClass.U: 2}
Row = tuple[int, int, float | None, int | None, float | None, float, tuple[int, ...]]
STATUS_FIELDS = ("robots", "alive", "reported", "round", "settled", "reachable", "path_cost")
MIN_INTERVAL = 0.25  # [s] between two records, at the least: the monitor's progress pace
# A record waits this many times the last one's CPU (every robot's row compared: tens of milliseconds
# for 10,000 robots, a large part of a second for 100,000): recording takes at most a ninth of it.
RECORD_SHARE = 8.0


def row_of(node: NodeReport, heading: float) -> Row:
    """A robot's row; theta_d turned from the robot's own frame into the world's [rad]."""
    theta = None if node.theta_d is None else mod_pi(node.theta_d + heading)
    return (node.id, CLASS_CODE[node.cls], node.cost, node.next_hop, theta, node.gamma, node.neighbors)


class Tracker:
    """The rows of a SwarmView's robots as last taken; `changes` returns what is new since."""

    def __init__(self) -> None:
        self.rows: dict[int, Row] = {}
        # robots of the world whose agent was live and is not now; one never heard is not dead, only
        # not heard yet (a view drawn before the swarm is up shows nobody as dead)
        self.dead: frozenset[int] = frozenset()
        self._heard: set[int] = set()  # robots ever live
        self._nodes: dict[int, NodeReport] = {}  # a packed robot's NodeReport is new only when its row is
        self._headings: tuple[Any, dict[int, float]] = (None, {})

    def changes(self, view: SwarmView) -> tuple[list[Row], frozenset[int] | None]:
        """(the rows that changed, the robots live once and not now if that set changed, else None). A
        robot that left the world leaves its row behind: the world says who is there."""
        version = view.truth.get("version")
        if self._headings[0] != version:
            self._headings = (version, {i: p[2] for i, p in view.world.poses().items()})
        headings = self._headings[1]
        nodes, rows = self._nodes, self.rows
        out = []
        for i, rep in view.reports.items():
            node = rep.node
            if nodes.get(i) is node:
                continue
            nodes[i] = node
            heading = headings.get(i)
            if heading is None:  # not (or no longer) in the world
                continue
            row = row_of(node, heading)
            if rows.get(i) != row:
                rows[i] = row
                out.append(row)
        live = set(view.live())
        heard = self._heard
        heard |= live
        dead = frozenset(i for i in headings if i in heard and i not in live)
        if dead == self.dead:
            return out, None
        self.dead = dead
        return out, dead


def status_of(view: SwarmView) -> dict[str, Any]:
    """The figures a record keeps of SwarmView.status."""
    status = view.status()
    return {k: status[k] for k in STATUS_FIELDS}


def all_settled(status: dict[str, Any]) -> bool:
    """Does SwarmView.status (or a record's figures) say every live robot has settled?"""
    return bool(status.get("alive")) and status.get("settled") == status.get("alive")


class Timeline:
    """DIR/timeline.msgpack for one run: `note` from the observer's loop, as often as it likes; it
    records at most every MIN_INTERVAL seconds (longer when a record costs much), and only when
    something changed."""

    def __init__(self, out: Path, view: SwarmView, now: float) -> None:
        self.path = out / TIMELINE_NAME
        self.tracker = Tracker()
        self._t0 = now
        self._last = float("-inf")
        self._gap = MIN_INTERVAL
        self._ops = len(view.truth["ops"])
        self._status: dict[str, Any] = {}
        # A monitor started again in the middle of a run goes on with its recording.
        if not (view.truth["started"] and self.path.exists()):
            out.mkdir(parents=True, exist_ok=True)
            self._write({"format": FORMAT, "v": VERSION, "truth": view.truth}, append=False)

    def note(self, view: SwarmView, now: float) -> None:
        """A record of what changed, if MIN_INTERVAL (or RECORD_SHARE times the last record's CPU)
        passed since the last one, or at once if the world changed. What changed after the last record
        of a run that ended is in its result.json, which a replay takes as its last record."""
        ops = view.truth["ops"][self._ops :]
        if now - self._last < self._gap and not ops:
            return
        self._last, cpu = now, time.thread_time()
        rows, dead = self.tracker.changes(view)
        self._ops = len(view.truth["ops"])
        status = status_of(view)
        self._gap = max(MIN_INTERVAL, RECORD_SHARE * (time.thread_time() - cpu))
        if not rows and dead is None and not ops and status == self._status:
            return
        self._status = status
        record: dict[str, Any] = {"t": round(now - self._t0, 3), "round": status["round"], "rows": rows}
        if ops:
            record["ops"] = ops
        if dead is not None:
            record["dead"] = sorted(dead)
        record["status"] = status
        self._write(record)

    def _write(self, item: dict[str, Any], append: bool = True) -> None:
        with open_private(self.path, append=append) as f:
            f.write(msgpack.packb(item))


def read_timeline(folder: Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """(the header, the records) of FOLDER/timeline.msgpack; ValueError if it is not one. A record cut
    short at the end (the run died while writing it) is left out."""
    path = folder / TIMELINE_NAME
    if not path.exists():
        raise ValueError(f"{path}: no timeline (was the run made by this version's monitor?)")
    items = list(_items(path.read_bytes()))
    if not items or not isinstance(items[0], dict) or items[0].get("format") != FORMAT:
        raise ValueError(f"{path}: not a swarmpath timeline")
    if items[0].get("v") != VERSION:
        raise ValueError(f"{path}: timeline version {items[0].get('v')!r}, this reads {VERSION}")
    return items[0], [r for r in items[1:] if isinstance(r, dict)]


def _items(data: bytes) -> Iterator[Any]:
    unpacker = msgpack.Unpacker(raw=False, strict_map_key=False)
    unpacker.feed(data)
    try:
        yield from unpacker
    except (msgpack.ExtraData, ValueError):
        return
