"""The carried object's wire forms (docs/protocol.md, "The carried object"): the ObjectNotice inside a
reading ("ca", optional, in reading versions 2 and 3) and a robot's actuator request on
actuator/<id>. Decoders raise MessageError naming what is wrong, never another exception.

- notice: [length, width, [x, y, theta], [[x, y, theta], ...], rounds, clear_range, clear_bearing,
  [[beam, range], ...]]: the robot's own frame, floats as msgpack float64 (the very floats the world
  computed); the hidden beams need a scan, ascending, each range in [0, the scan's max range].
- move: {"v": 1, "sv": int, "x", "y", "heading"}: the goal pose in the robot's own frame as it stood
  when it sensed the reading of world version sv.
"""

from __future__ import annotations

import math
from typing import Any

from agent.core.fields import MessageError
from agent.core.limits import MAX_DISTANCE
from agent.core.types import ObjectNotice

MAX_SWEEP = 4096  # poses of a notice's sweep
MAX_AHEAD_ROUNDS = 1000  # a notice's rounds
MOVE_VERSION = 1


def _num(x: Any, what: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise MessageError(f"{what}: not a finite number")
    return float(x)


def _coord(x: Any, what: str) -> float:
    v = _num(x, what)
    if abs(v) > MAX_DISTANCE:
        raise MessageError(f"{what}: farther than {MAX_DISTANCE:g} m")
    return v


def _pose(p: Any, what: str) -> tuple[float, float, float]:
    if type(p) is not list or len(p) != 3:
        raise MessageError(f"{what}: not [x, y, theta]")
    return (_coord(p[0], what), _coord(p[1], what), _num(p[2], what))


def encode_notice(n: ObjectNotice) -> list[Any]:
    return [
        n.length,
        n.width,
        list(n.pose),
        [list(p) for p in n.sweep],
        n.rounds,
        n.clear_range,
        n.clear_bearing,
        [[k, r] for k, r in n.hidden],
    ]


def decode_notice(ca: Any, beams: int, scan_range: float) -> ObjectNotice:
    """A reading's "ca" (beams and scan_range: the reading's scan, 0 and 0.0 without one)."""
    if type(ca) is not list or len(ca) != 8:
        raise MessageError("reading: ca is not the object's 8 fields")
    length, width = _num(ca[0], "ca length"), _num(ca[1], "ca width")
    if not 0.0 < width <= length <= MAX_DISTANCE:
        raise MessageError(f"reading: ca needs 0 < width <= length <= {MAX_DISTANCE:g} m")
    sweep = ca[3]
    if type(sweep) is not list or len(sweep) > MAX_SWEEP:
        raise MessageError(f"reading: ca sweep is not a list of at most {MAX_SWEEP} poses")
    rounds = ca[4]
    if type(rounds) is not int or not 0 <= rounds <= MAX_AHEAD_ROUNDS:
        raise MessageError(f"reading: ca rounds is not an integer in 0..{MAX_AHEAD_ROUNDS}")
    clear = _num(ca[5], "ca clear_range")
    if not 0.0 <= clear <= MAX_DISTANCE:
        raise MessageError(f"reading: ca clear_range is not a distance in [0, {MAX_DISTANCE:g}] m")
    hidden = ca[7]
    if type(hidden) is not list or len(hidden) > beams:
        raise MessageError("reading: ca hidden is not a list of the scan's beams")
    out: list[tuple[int, float]] = []
    for item in hidden:
        if type(item) is not list or len(item) != 2 or type(item[0]) is not int:
            raise MessageError("reading: a hidden beam is not [beam, range]")
        k, r = item[0], _num(item[1], "ca hidden range")
        if not (out[-1][0] if out else -1) < k < beams or not 0.0 <= r <= scan_range:
            raise MessageError("reading: a hidden beam is not a new beam of the scan with a range in [0, R]")
        out.append((k, r))
    return ObjectNotice(
        length=length,
        width=width,
        pose=_pose(ca[2], "ca pose"),
        sweep=tuple(_pose(p, "ca sweep") for p in sweep),
        rounds=rounds,
        clear_range=clear,
        clear_bearing=_num(ca[6], "ca clear_bearing"),
        hidden=tuple(out),
    )


def move_request(x: float, y: float, heading: float, version: int) -> dict[str, Any]:
    return {"v": MOVE_VERSION, "sv": version, "x": x, "y": y, "heading": heading}


def decode_move(m: Any) -> tuple[float, float, float, int]:
    """(x, y, heading, sv) of an actuator request (already unpacked)."""
    if not isinstance(m, dict) or m.get("v") != MOVE_VERSION or isinstance(m.get("v"), bool):
        raise MessageError(f"move: not a version {MOVE_VERSION} map")
    sv = m.get("sv")
    if type(sv) is not int or sv < 0:
        raise MessageError("move: sv is not a natural number")
    x, y, h = (
        _coord(m.get("x"), "move x"),
        _coord(m.get("y"), "move y"),
        _num(m.get("heading"), "move heading"),
    )
    return x, y, h, sv
