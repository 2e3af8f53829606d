"""What the page draws and shows, as JSON messages: the same for a live swarm and for a replay.

A Scene holds a world (ground truth: obstacles, doors, where each robot is) and every robot's row
(deploy/observe/timeline.py); its feeder (live.py, replay.py) gives it the rows that changed, and it
answers with the messages the page takes (deploy/web/static/view.js draws them):

    {"type": "world", ...}   the geometry, the doors and every robot's pose; again after a world change
    {"type": "update", "full": bool, "rows": [row, ...], "dead": [id, ...] | null, "status": {...}}

The status is the page's side panel and the JSON of /api/status: round, robots settled, the path from
start to goal and its cost, psi, gamma, the event timeline.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Mapping
from typing import Any

from deploy.observe.timeline import Row, all_settled
from sim_world.result import follow_path, path_length, shortest_length
from sim_world.world import World

HISTORY = 6  # a robot's last rows kept for its detail panel
MAX_EVENTS = 200  # the timeline keeps the latest ones
CLASS_NAMES = ("S", "SM", "U")


def describe_op(op: Mapping[str, Any]) -> str:
    """One line for an op record of world/truth (sim_world/events.py)."""
    kind = op.get("op")
    if kind == "door":
        return f"door {op.get('name')} {'closed' if op.get('closed') else 'opened'}"
    if kind == "add":
        return f"robot added at ({op.get('x'):.2f}, {op.get('y'):.2f})"
    if kind == "remove":
        return f"robot {op.get('id')} removed"
    return str(kind)


class Scene:
    def __init__(self, world: World) -> None:
        self.world = world
        self.rows: dict[int, Row] = {}
        self.dead: frozenset[int] = frozenset()
        self.figures: dict[str, Any] = {}  # the observer's status figures (timeline.STATUS_FIELDS)
        self.events: deque[dict[str, Any]] = deque(maxlen=MAX_EVENTS)
        self.history: dict[int, deque[tuple[int, Row]]] = {}  # (round, row), for the detail panel
        self._shortest: tuple[int, float | None] = (-1, None)  # (world version, length) [m]
        self.object: dict[str, Any] | None = None  # the carried object's latest record (world/events)
        self._settled = False

    def take(self, rows: Iterable[Row], dead: frozenset[int] | None, figures: dict[str, Any]) -> list[Row]:
        """New rows, the robots not live (None: as they were) and the status figures; returns the rows."""
        rnd = figures.get("round", -1)
        taken = list(rows)
        for row in taken:
            self.rows[row[0]] = row
            self.history.setdefault(row[0], deque(maxlen=HISTORY)).append((rnd, row))
        if dead is not None:
            self.dead = dead
        self.figures = figures
        settled = all_settled(figures)
        if settled and not self._settled:
            self.note(rnd, "settled", f"all {figures['alive']} robots settled")
        self._settled = settled
        return taken

    def note(self, rnd: int, kind: str, text: str) -> None:
        """An entry of the event timeline: kind "fired" (a change of the world or the swarm), "settled"."""
        self.events.append({"round": rnd, "kind": kind, "text": text})

    def ops_done(self, ops: Iterable[Mapping[str, Any]]) -> None:
        for op in ops:
            self.note(self.figures.get("round", -1), "fired", describe_op(op))

    def world_message(self) -> dict[str, Any]:
        w = self.world
        scn = w.scenario
        return {
            "type": "world",
            "version": w.version,
            "name": scn.name,
            "bounds": list(scn.bounds),
            "obstacles": [list(map(list, p)) for p in scn.obstacles],
            "doors": [
                {"name": d.name, "polygon": list(map(list, d.polygon)), "closed": w.door_closed(d.name)}
                for d in scn.doors
            ],
            "robots": [[i, round(x, 4), round(y, 4)] for i, (x, y, _) in w.poses().items()],
            "start": scn.start,
            "goal": scn.goal,
            "comm_range": scn.comm_range,
        }

    def update_message(
        self, rows: list[Row], dead: frozenset[int] | None, *, full: bool = False
    ) -> dict[str, Any]:
        return {
            "type": "update",
            "full": full,
            "rows": list(self.rows.values()) if full else rows,
            "dead": sorted(self.dead) if full or dead is not None else None,
            "status": self.status(),
        }

    def path(self) -> list[int]:
        """start, its next hop, ... goal, as the rows say; empty while the chain breaks or loops."""
        scn = self.world.scenario
        ids = self.world.robot_ids()
        if scn.start not in ids or scn.goal not in ids:
            return []
        return follow_path({i: r[3] for i, r in self.rows.items()}, scn.start, scn.goal)

    def shortest(self) -> None:
        """The shortest start-to-goal length in the world as it is, for psi. The reference planner's
        work on the whole graph (a second for thousands of robots): done while the swarm starts, and
        after a world change only once the swarm has settled again, never while it is busy planning."""
        scn = self.world.scenario
        self._shortest = (self.world.version, shortest_length(self.world, scn.start, scn.goal))

    def status(self) -> dict[str, Any]:
        path = self.path()
        scn = self.world.scenario
        psi: float | None = 0.0
        gamma = 0.0
        if path:
            if self._shortest[0] != self.world.version and self._settled:
                self.shortest()
            if self._shortest[0] == self.world.version:
                shortest = self._shortest[1]
                planned = path_length(path, self.world.poses())
                if shortest is not None:
                    psi = shortest / planned if planned > 0 else 1.0  # as result.json's psi
            else:
                psi = None  # not yet: see shortest()
            gamma = sum(self.rows[i][5] for i in path) / len(path)
        return {
            **self.figures,
            "path": path,
            "path_cost": self.rows[scn.start][2] if path else None,
            "psi": psi,
            "path_gamma": gamma,
            "settled_all": self._settled,
            "doors": {d.name: self.world.door_closed(d.name) for d in scn.doors},
            "events": list(self.events),
            "object": self._object(),
        }

    def _object(self) -> dict[str, Any] | None:
        """The carried object as the page draws it: pose [x, y, theta], status (and reason), size [m]."""
        if self.object is None:
            return None
        obj = self.world.scenario.obj
        keep = {k: self.object[k] for k in ("round", "pose", "status", "reason") if k in self.object}
        return keep | {"length": obj.length, "width": obj.width}

    def robot(self, rid: int) -> dict[str, Any] | None:
        """The detail panel of one robot: what its latest row says, and its last rows."""
        if rid not in self.world.robot_ids():
            return None
        x, y, heading = self.world.pose(rid)
        row = self.rows.get(rid)
        out: dict[str, Any] = {"id": rid, "x": x, "y": y, "heading": heading, "alive": rid not in self.dead}
        if row is not None:
            out.update(_row_map(row))
        out["last"] = [{"round": r, **_row_map(rw)} for r, rw in self.history.get(rid, ())][::-1]
        return out


def _row_map(row: Row) -> dict[str, Any]:
    _, cls, cost, next_hop, theta_d, gamma, neighbours = row
    return {
        "class": CLASS_NAMES[cls],
        "cost": cost,
        "next_hop": next_hop,
        "theta_d": theta_d,
        "gamma": gamma,
        "neighbours": list(neighbours),
    }
