"""msgpack payloads other than the per-round state message (which is agent/core/wire.py).

Each is a map with a version field "v"; docs/protocol.md lists every field. Decoders raise
MessageError (a ValueError) for anything that is not a valid payload, never another exception.

- reading: a robot's sensing in its own frame, as the world service serves it
- mission: the object, the cost model and the goal robot
- report:  what an agent tells observers (its NodeReport, its last change and its statistics)
- batch:   the state messages or reports of a packed process's robots lo..hi, as one array
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import msgpack

from agent.core.types import (
    CostParams,
    Metric,
    Mission,
    NeighborObs,
    NodeReport,
    ObjectSpec,
    SafetyClass,
    SensorReading,
)

VERSION = 1
QUIET_ROUNDS = 3  # rounds without a change of cost or next hop after which a robot counts as settled


class MessageError(ValueError):
    pass


def pack(value: Any) -> bytes:
    return msgpack.packb(value, use_bin_type=True)


def unpack_map(payload: bytes, what: str) -> dict:
    try:
        value = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception as exc:  # noqa: BLE001 - msgpack raises several unrelated types for garbage
        raise MessageError(f"{what}: undecodable ({type(exc).__name__})") from None
    if not isinstance(value, dict):
        raise MessageError(f"{what}: not a map")
    if value.get("v") != VERSION:
        raise MessageError(f"{what}: unknown version {value.get('v')!r}")
    return value


def _num(x: Any, what: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise MessageError(f"{what}: not a finite number")
    return float(x)


def _int(x: Any, what: str) -> int:
    if isinstance(x, bool) or not isinstance(x, int):
        raise MessageError(f"{what}: not an integer")
    return x


def _opt(x: Any, conv, what: str):
    return None if x is None else conv(x, what)


# --- sensing --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ReadingUpdate:
    """One sensing payload: the reading, its version, or the news that the robot left the world."""

    reading: SensorReading | None  # None: removed
    version: int  # world version at which this robot's reading last changed


def encode_reading(reading: SensorReading | None, version: int) -> bytes:
    if reading is None:
        return pack({"v": VERSION, "sv": version, "removed": True})
    return pack(
        {
            "v": VERSION,
            "sv": version,
            "nb": [[n.id, n.range, n.bearing, n.rel_heading] for n in reading.neighbors],
            "ob": [reading.obstacle_range, reading.obstacle_bearing],
        }
    )


def decode_reading(payload: bytes) -> ReadingUpdate:
    m = unpack_map(payload, "reading")
    try:
        version = _int(m["sv"], "sv")
        if m.get("removed"):
            return ReadingUpdate(None, version)
        nbs = m["nb"]
        ob_range, ob_bearing = m["ob"]
        if not isinstance(nbs, list):
            raise MessageError("reading: nb is not a list")
        obs = []
        for item in nbs:
            j, rng, bearing, rel = item
            obs.append(
                NeighborObs(_int(j, "id"), _num(rng, "range"), _num(bearing, "bearing"), _num(rel, "rel"))
            )
        return ReadingUpdate(SensorReading(tuple(obs), _num(ob_range, "ob"), _num(ob_bearing, "ob")), version)
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, MessageError):
            raise
        raise MessageError(f"reading: {exc!r}") from None


# --- mission --------------------------------------------------------------------------------------------


def encode_mission(mission: Mission) -> bytes:
    c = mission.cost
    return pack(
        {
            "v": VERSION,
            "object": {"length": mission.obj.length, "width": mission.obj.width},
            "cost": {"alpha": c.alpha, "force": c.force, "torque": c.torque, "metric": c.metric.value},
            "goal": mission.goal,
        }
    )


def decode_mission(payload: bytes) -> Mission:
    m = unpack_map(payload, "mission")
    try:
        o, c = m["object"], m["cost"]
        return Mission(
            obj=ObjectSpec(_num(o["length"], "length"), _num(o["width"], "width")),
            cost=CostParams(
                alpha=_num(c["alpha"], "alpha"),
                force=_num(c["force"], "force"),
                torque=_num(c["torque"], "torque"),
                metric=Metric(c["metric"]),
            ),
            goal=_int(m["goal"], "goal"),
        )
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, MessageError):
            raise
        raise MessageError(f"mission: {exc!r}") from None


# --- reports --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Report:
    """An agent's report as observers receive it."""

    node: NodeReport
    changed: int  # the round in which cost or next hop last changed
    sense_version: int | None  # version of the reading the round used (None: not from the world service)
    stats: dict = field(default_factory=dict)


def encode_report(report: NodeReport, *, changed: int, sense_version: int | None, stats: dict) -> bytes:
    return pack(
        {
            "v": VERSION,
            "id": report.id,
            "round": report.round,
            "cls": report.cls.value,
            "gamma": report.gamma,
            "theta_d": report.theta_d,
            "cost": report.cost,
            "next_hop": report.next_hop,
            "hops": report.hops,
            "nbrs": list(report.neighbors),
            "changed": changed,
            "sv": sense_version,
            "stats": stats,
        }
    )


def decode_report(payload: bytes) -> Report:
    m = unpack_map(payload, "report")
    try:
        cost = _opt(m["cost"], _num, "cost")
        if cost is not None and cost < 0:
            raise MessageError("report: negative cost")
        nbrs = m["nbrs"]
        if not isinstance(nbrs, list):
            raise MessageError("report: nbrs is not a list")
        stats = m.get("stats") or {}
        if not isinstance(stats, dict):
            raise MessageError("report: stats is not a map")
        node = NodeReport(
            id=_int(m["id"], "id"),
            round=_int(m["round"], "round"),
            cls=SafetyClass(m["cls"]),
            gamma=_num(m["gamma"], "gamma"),
            theta_d=_opt(m["theta_d"], _num, "theta_d"),
            cost=cost,
            next_hop=_opt(m["next_hop"], _int, "next_hop"),
            hops=_opt(m["hops"], _int, "hops"),
            neighbors=tuple(_int(j, "nbrs") for j in nbrs),
        )
        return Report(node, _int(m["changed"], "changed"), _opt(m.get("sv"), _int, "sv"), stats)
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, MessageError):
            raise
        raise MessageError(f"report: {exc!r}") from None


def encode_batch(payloads: dict[int, bytes]) -> bytes:
    """[id, payload, id, payload, ...]: one sample for many robots (docs/protocol.md, "Batches")."""
    flat: list = []
    for rid, payload in payloads.items():
        flat += (rid, payload)
    return msgpack.packb(flat, use_bin_type=True)


def decode_batch(payload: bytes, lo: int, hi: int) -> tuple[list[tuple[int, bytes]], int]:
    """(entries, how many were refused) of a batch from the process of robots lo..hi. An entry for a
    robot outside lo..hi is refused: a batch speaks only for its own robots. Raises MessageError if
    the batch itself is not an id/payload array."""
    try:
        flat = msgpack.unpackb(payload, raw=True)
    except Exception as exc:  # noqa: BLE001 - msgpack raises several unrelated types for garbage
        raise MessageError(f"batch: {type(exc).__name__}") from None
    if type(flat) is not list or len(flat) % 2:
        raise MessageError("batch: not an id/payload array")
    entries = []
    for k in range(0, len(flat), 2):
        rid, p = flat[k], flat[k + 1]
        if type(rid) is int and lo <= rid <= hi and type(p) is bytes:
            entries.append((rid, p))
    return entries, len(flat) // 2 - len(entries)
