"""The view of a finished run: its recorded timeline (deploy/observe/timeline.py), record by record.

Each page seeks on its own ({"seek": k} over its WebSocket: play, pause, step and the round slider are
the page's); the server keeps one Scene per page and answers a step forward with the rows of that
record alone, any other jump with the whole scene at record k, rebuilt from the start.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from deploy.observe.timeline import read_timeline
from deploy.web.scene import CLASS_NAMES, Scene
from deploy.web.server import ControlError
from sim_world.result import FAILED, RESULT_NAME
from sim_world.service import world_from_truth
from sim_world.transport.record import record_at
from sim_world.world_ops import apply_op


class Replay:
    mode = "replay"

    def __init__(self, folder: Path) -> None:
        header, self.records = read_timeline(folder)
        self.truth = header["truth"]
        self._carried: dict[str, Any] = {}  # result.json's `carried` block, if the run carried the object
        self._add_result(folder / RESULT_NAME)
        self.folder = folder
        self._last: Scene | None = None  # the scene a page last moved: what /api/status shows

    def _add_result(self, path: Path) -> None:
        """The run's result.json as its last record, if it says more than the timeline's last one: a
        run that ended a moment after a change did not record it."""
        try:
            result = json.loads(path.read_text())
            robots = result["robots"]
        except (OSError, ValueError, KeyError, TypeError):
            return
        carried = result.get("carried") if isinstance(result, dict) else None
        if isinstance(carried, dict) and isinstance(carried.get("poses"), list):
            self._carried = carried
        if result.get("status") == FAILED or not self.records:
            return
        rows: dict[int, list[Any]] = {}
        for rec in self.records:
            rows.update((r[0], r) for r in rec.get("rows", []))
        code = {name: k for k, name in enumerate(CLASS_NAMES)}
        final = [
            [r["id"], code[r["class"]], r["cost"], r["next_hop"], r["theta_d"], r["gamma"], r["neighbors"]]
            for r in robots
            if r.get("class") in code
        ]

        def same(a: list[Any] | None, b: list[Any]) -> bool:  # result.json sorts the neighbours
            return a is not None and a[:6] == b[:6] and sorted(a[6]) == b[6]

        changed = [row for row in final if not same(rows.get(row[0]), row)]
        if changed:
            last = self.records[-1]
            status = dict(last.get("status", {}))
            if result.get("converged"):
                status["settled"] = status.get("alive", 0)
            self.records.append({"t": last.get("t", 0.0), "round": last.get("round", -1), "rows": changed,
                                 "status": status})  # fmt: skip

    def _fresh(self) -> Scene:
        return Scene(world_from_truth(self.truth))

    def scene_for(self, client: dict[str, Any]) -> Scene:
        scene = client.get("scene")
        if isinstance(scene, Scene):
            return scene
        if self._last is None:
            self._last = self._fresh()
            self._apply(self._last, range(len(self.records)))
        return self._last

    def opening(self, client: dict[str, Any]) -> list[dict[str, Any]]:
        scene = client["scene"] = self._fresh()
        client["at"] = -1
        hello = {
            "type": "hello",
            "mode": self.mode,
            "name": str(self.folder),
            "rounds": [r.get("round", -1) for r in self.records],
            "t": [r.get("t", 0.0) for r in self.records],
        }
        return [hello, *self._seek(client, scene, 0 if self.records else -1, full=True)]

    def on_message(self, client: dict[str, Any], msg: dict[str, Any]) -> list[dict[str, Any]]:
        k = msg.get("seek")
        scene = client.get("scene")
        if type(k) is not int or not isinstance(scene, Scene) or not self.records:
            return []
        return self._seek(client, scene, max(0, min(k, len(self.records) - 1)))

    def _seek(
        self, client: dict[str, Any], scene: Scene, k: int, *, full: bool = False
    ) -> list[dict[str, Any]]:
        at = client["at"]
        if k == at + 1 and not full:
            before = scene.world.version
            rows, dead = self._apply(scene, [k])
            client["at"] = k
            self._last = scene
            out = [scene.world_message()] if scene.world.version != before else []
            return [*out, {**scene.update_message(rows, dead), "at": k}]
        if k <= at or full:
            scene = client["scene"] = self._fresh()
            at = -1
        self._apply(scene, range(at + 1, k + 1))
        client["at"] = k
        self._last = scene
        return [scene.world_message(), {**scene.update_message([], None, full=True), "at": k}]

    def _apply(self, scene: Scene, ks: Any) -> tuple[list[Any], frozenset[int] | None]:
        """Records ks (ascending) into the scene; the rows of the last one and its dead set, if any."""
        rows: list[Any] = []
        dead: frozenset[int] | None = None
        for k in ks:
            rec = self.records[k]
            ops = rec.get("ops", [])
            for op in ops:
                apply_op(scene.world, op)
            dead = frozenset(rec["dead"]) if "dead" in rec else None
            rows = scene.take((tuple(r[:6]) + (tuple(r[6]),) for r in rec.get("rows", [])), dead,
                              rec.get("status", {}))  # fmt: skip
            scene.ops_done(ops)
            scene.object = self._object_at(rec.get("round", -1))
        return rows, dead

    def _object_at(self, rnd: int) -> dict[str, Any] | None:
        """The carried object as the live view had it at round rnd (its record's form)."""
        return record_at(self._carried, rnd)

    async def control(self, cmd: dict[str, Any]) -> str:
        raise ControlError("a replay has no swarm to change")
