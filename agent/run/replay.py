"""A sensors binding that does not use the world service: it replays a recorded sensor log.

The log (written by `swarmpath record`, deploy/observe/record.py) is JSON lines:

    {"format": "swarmpath-sensor-log", "v": 1, "swarm": "lab", "mission": "<base64 mission payload>"}
    {"t": 0.0, "id": 17, "reading": "<base64 reading payload>"}       one line per reading, t ascending

t [s] is when the reading was recorded, relative to the start of the recording; a payload is exactly
what the world service sends on world/sense/<id> (agent.protocol.messages.encode_reading, with the range scan
when the scenario has one), so a removed robot is a line too. Replaying, robot i sees at time t after the replay began the latest of its lines with a
time <= t; the Agent learns of each newer line through the bound handler, on the loop thread, at its
recorded time. A real robot's binding (deploy/README.md) implements the same four members.
"""

from __future__ import annotations

import asyncio
import base64
import json
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from agent.core.types import Mission, SensorReading
from agent.protocol.messages import MessageError, ReadingUpdate, decode_mission, decode_reading

FORMAT = "swarmpath-sensor-log"
LOG_VERSION = 1


class SensorLogError(ValueError):
    """A sensor log that does not follow the format; the message names the line."""


@dataclass(frozen=True)
class SensorLog:
    swarm: str
    mission: Mission
    mission_payload: bytes
    readings: dict[int, list[tuple[float, ReadingUpdate]]]  # per robot, by time [s]

    @property
    def robots(self) -> list[int]:
        return sorted(self.readings)


def load_sensor_log(path: str | Path) -> SensorLog:
    lines = Path(path).read_text(encoding="utf-8").splitlines()
    if not lines:
        raise SensorLogError(f"{path}: empty file")
    try:
        head = json.loads(lines[0])
        if head.get("format") != FORMAT or head.get("v") != LOG_VERSION:
            raise SensorLogError(f"{path}:1: not a {FORMAT} version {LOG_VERSION}")
        mission_payload = base64.b64decode(head["mission"])
        mission = decode_mission(mission_payload)
    except (ValueError, KeyError, TypeError, MessageError) as exc:
        raise SensorLogError(f"{path}:1: bad header: {exc}") from None
    readings: dict[int, list[tuple[float, ReadingUpdate]]] = defaultdict(list)
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        try:
            item = json.loads(line)
            t, rid = float(item["t"]), int(item["id"])
            upd = decode_reading(base64.b64decode(item["reading"]))
        except (ValueError, KeyError, TypeError, MessageError) as exc:
            raise SensorLogError(f"{path}:{n}: {exc}") from None
        readings[rid].append((t, upd))
    for items in readings.values():
        items.sort(key=lambda x: x[0])
    return SensorLog(str(head.get("swarm", "default")), mission, mission_payload, dict(readings))


class ReplaySensors:
    """agent.run.agent.Sensors from a SensorLog: robot rid's recorded readings, at their recorded times."""

    def __init__(self, log: SensorLog, rid: int, *, speed: float = 1.0) -> None:
        self.rid = rid
        self._items = log.readings.get(rid, [])
        self.speed = speed  # 2.0 replays twice as fast
        self.version: int | None = None
        self._reading: SensorReading | None = None
        self._on_change: Callable[[], None] | None = None
        self._timers: list[asyncio.TimerHandle] = []
        self._started = False

    def bind(self, on_change: Callable[[], None]) -> None:
        self._on_change = on_change

    async def wait_ready(self) -> None:
        """The first reading is at once; the later ones are scheduled at their recorded times."""
        if self._started:
            return
        self._started = True
        if not self._items:
            return  # a robot the log does not know: reading() is None, the agent ends ("removed")
        loop = asyncio.get_running_loop()
        t0 = self._items[0][0]
        self._apply(self._items[0][1])
        for t, upd in self._items[1:]:
            self._timers.append(loop.call_later(max(0.0, (t - t0) / self.speed), self._next, upd))

    def _apply(self, upd: ReadingUpdate) -> None:
        self.version = upd.version
        self._reading = upd.reading

    def _next(self, upd: ReadingUpdate) -> None:
        self._apply(upd)
        if self._on_change is not None:
            self._on_change()

    def reading(self, round_no: int) -> SensorReading | None:
        return self._reading

    def close(self) -> None:
        for t in self._timers:
            t.cancel()
        self._timers.clear()
