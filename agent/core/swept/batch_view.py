"""What the swept batch core makes of one robot's reading: SweptNode's view, one robot at a time.

BatchSwept (agent/core/swept/batch.py) keeps one per hosted robot while its reading stays the same
object, and builds its columns from them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

from agent.core.classify import gamma
from agent.core.columns import CLASS_CODE
from agent.core.swept.place import (
    Box,
    Place,
    place,
    reading_box,
    scan_points,
    swept_class,
    swept_theta_d,
    wire_scan,
    wire_scans,
)
from agent.core.types import Mission, ObjectSpec, SensorReading


class View(NamedTuple):
    """What a robot makes of one reading, as SweptNode's view; kept while the reading is the same object."""

    reading: SensorReading
    box: Box  # the object inflated by this reading's scan margin
    scan: tuple[float, ...]  # wire_scan of the reading's beams
    place: Place
    cls: int  # S_CODE / SM_CODE / U_CODE
    gamma: float
    theta_d: float  # [rad] NaN unless SM
    obj: ObjectSpec  # the mission's, as the view was worked out


def view_of(reading: SensorReading, mission: Mission, scan: tuple[float, ...] | None = None) -> View:
    """The view of a reading (`scan`: its wire_scan, where the caller rounded it already)."""
    scan = wire_scan(reading.scan) if scan is None else scan
    box = reading_box(reading, mission.obj)
    p = place(scan_points(scan, reading.scan_range), box)
    theta = swept_theta_d(p, reading.obstacle_bearing)
    return View(
        reading,
        box,
        scan,
        p,
        CLASS_CODE[swept_class(p)],
        gamma(reading.obstacle_range, mission.obj),
        math.nan if theta is None else theta,
        mission.obj,
    )


def views_of(readings: Sequence[SensorReading], mission: Mission) -> list[View]:
    """view_of of each reading, their beams rounded together (wire_scans)."""
    scans = wire_scans([r.scan for r in readings])
    return [view_of(r, mission, scan) for r, scan in zip(readings, scans, strict=True)]
