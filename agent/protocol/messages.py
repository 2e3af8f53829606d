"""msgpack payloads other than the per-round state message (which is agent/core/paper/wire.py).

Each is a map with a version field "v", but for the report, a positional array led by its version
(every robot sends one every round or two, and the monitor decodes them all); docs/protocol.md lists
every field. Decoders raise MessageError (a ValueError) for anything that is not a valid payload,
never another exception.

- reading: a robot's sensing in its own frame, as the world service serves it (version 3 with a range scan;
  the carried object's notice, when one is near, in agent/protocol/notice.py's form)
- readings: the readings of robots lo..hi in one payload, for a process that hosts many robots
- mission: the object, the cost model and the goal robot
- report:  what an agent tells observers (its NodeReport, its last change and its statistics); the
           short form leaves out a node part that is unchanged since the robot's latest full report;
           a model whose report says more than that has its own form (agent/core/models.py ReportForm)
- batch:   the state messages or reports of a packed process's robots lo..hi, as one array
(the columnar report batch of a packed process that steps its robots as one batch is
agent/protocol/report_batch.py)
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any, TypeVar

import msgpack

import agent.plugins  # noqa: F401 - models from outside the package are known by their names
from agent.core.fields import FieldError, MessageError, number_field
from agent.core.limits import MAX_BEAMS, MAX_COST_FACTOR, MAX_DISTANCE, MAX_ROBOTS
from agent.core.models import UnknownModel, model_names, plan_model
from agent.core.routes import Rule
from agent.core.types import (
    CostParams,
    Metric,
    Mission,
    NeighborObs,
    ObjectSpec,
    SensorReading,
)
from agent.protocol.notice import decode_notice, encode_notice

VERSION = 1
RULES = frozenset(r.value for r in Rule)  # a mission's "rule"
MAX_NEXT_HOP_EVERY = 1000  # [rounds] a mission's "next_hop_every"
QUIET_ROUNDS = 3  # rounds without a change of cost or next hop after which a robot counts as settled


_T = TypeVar("_T")


def pack(value: Any) -> bytes:
    packed: bytes = msgpack.packb(value, use_bin_type=True)
    return packed


def unpack_map(payload: bytes, what: str, versions: tuple[int, ...] = (VERSION,)) -> dict[str, Any]:
    try:
        value = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception as exc:  # noqa: BLE001 - msgpack raises several unrelated types for garbage
        raise MessageError(f"{what}: undecodable ({type(exc).__name__})") from None
    if not isinstance(value, dict):
        raise MessageError(f"{what}: not a map")
    v = value.get("v")
    if isinstance(v, bool) or v not in versions:
        raise MessageError(f"{what}: unknown version {value.get('v')!r}")
    return value


def _num(x: Any, what: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
        raise MessageError(f"{what}: not a finite number")
    return float(x)


def _distance(x: Any, what: str) -> float:
    d = _num(x, what)
    if not 0.0 <= d <= MAX_DISTANCE:
        raise MessageError(f"{what}: not a distance in [0, {MAX_DISTANCE:g}] m")
    return d


def _int(x: Any, what: str) -> int:
    if isinstance(x, bool) or not isinstance(x, int):
        raise MessageError(f"{what}: not an integer")
    return x


# --- sensing --------------------------------------------------------------------------------------------


READING_VERSION = 2  # v2 added the epoch "ep"; a v1 reading still decodes, as epoch 0
SCAN_READING_VERSION = 3  # v3 is v2 with the range scan "sc"; a reading without a scan stays v2


@dataclass(frozen=True)
class ReadingUpdate:
    """One sensing payload: the reading, its version, or the news that the robot left the world."""

    reading: SensorReading | None  # None: removed
    version: int  # world version at which this robot's reading last changed
    epoch: int = 0  # which start of the world service sent it (0: a v1 payload, which has none)


def encode_reading(reading: SensorReading | None, version: int, epoch: int = 0) -> bytes:
    head = {"v": READING_VERSION, "ep": epoch, "sv": version}
    if reading is None:
        return pack({**head, "removed": True})
    body = {
        "nb": [[n.id, n.range, n.bearing, n.rel_heading] for n in reading.neighbors],
        "ob": [reading.obstacle_range, reading.obstacle_bearing],
    }
    if reading.carried is not None:  # optional: a reading without the object is what it was
        body["ca"] = encode_notice(reading.carried)
    if not reading.scan:
        return pack({**head, **body})
    # the beams as float64 bytes: the agents plan on the very floats the world computed
    beams = struct.pack(f"<{len(reading.scan)}d", *reading.scan)
    scan = [reading.scan_range, reading.scan_noise, beams]
    return pack({**head, "v": SCAN_READING_VERSION, **body, "sc": scan})


def decode_reading(payload: bytes) -> ReadingUpdate:
    m = unpack_map(payload, "reading", versions=(VERSION, READING_VERSION, SCAN_READING_VERSION))
    try:
        version = _int(m["sv"], "sv")
        epoch = _int(m["ep"], "ep") if m["v"] != VERSION else 0
        if version < 0 or epoch < 0:
            raise MessageError("reading: sv and ep are natural numbers")
        if m.get("removed"):
            return ReadingUpdate(None, version, epoch)
        nbs = m["nb"]
        ob_range, ob_bearing = m["ob"]
        if not isinstance(nbs, list):
            raise MessageError("reading: nb is not a list")
        obs = []
        for item in nbs:
            if type(item) is not list or len(item) != 4:
                raise MessageError("reading: a neighbour is not [id, range, bearing, rel_heading]")
            j, rng, bearing, rel = item
            if type(j) is not int or not 0 <= j < MAX_ROBOTS:
                raise MessageError(f"reading: neighbour id {j!r} is not a robot id")
            # a negative range would make a negative edge cost, a longer one a cost past MAX_COST
            obs.append(NeighborObs(j, _distance(rng, "range"), _num(bearing, "bearing"), _num(rel, "rel")))
        if len({o.id for o in obs}) != len(obs):
            raise MessageError("reading: a neighbour is listed twice")
        if (m["v"] == SCAN_READING_VERSION) != ("sc" in m):
            raise MessageError("reading: a scan is carried by a version 3 reading, and by it only")
        reading = SensorReading(tuple(obs), _distance(ob_range, "ob"), _num(ob_bearing, "ob"))
        if "sc" in m:
            reading = _with_scan(reading, m["sc"])
        if "ca" in m:
            ca = decode_notice(m["ca"], len(reading.scan), reading.scan_range)
            reading = replace(reading, carried=ca)
        return ReadingUpdate(reading, version, epoch)
    except (KeyError, TypeError, ValueError) as exc:
        if isinstance(exc, MessageError):
            raise
        raise MessageError(f"reading: {exc!r}") from None


def _with_scan(reading: SensorReading, sc: Any) -> SensorReading:
    """The reading with the scan of a v3 payload's "sc": [R, sigma, beams as float64 bytes], every
    beam in [0, R]."""
    if type(sc) is not list or len(sc) != 3:
        raise MessageError("reading: sc is not [max_range, noise, beams]")
    max_range, noise, beams = _distance(sc[0], "scan max_range"), _distance(sc[1], "scan noise"), sc[2]
    if max_range == 0.0:
        raise MessageError("reading: scan max_range is 0")
    if type(beams) is not bytes or len(beams) % 8 or not 0 < len(beams) <= 8 * MAX_BEAMS:
        raise MessageError(f"reading: scan beams are not 1..{MAX_BEAMS} float64 values")
    scan = struct.unpack(f"<{len(beams) // 8}d", beams)
    if not all(0.0 <= d <= max_range for d in scan):  # a NaN fails too
        raise MessageError("reading: a scan beam is not a distance in [0, max_range]")
    return SensorReading(
        reading.neighbors,
        reading.obstacle_range,
        reading.obstacle_bearing,
        scan=scan,
        scan_range=max_range,
        scan_noise=noise,
    )


READINGS_VERSION = 1


@dataclass(frozen=True)
class Readings:
    """The readings of robots lo..hi in one payload (docs/protocol.md, "Readings in bulk")."""

    epoch: int  # the world service's start that sent it; every entry is of this epoch
    version: int  # the world's version when it was sent; no entry is newer
    lo: int
    hi: int
    entries: list[tuple[int, ReadingUpdate]]  # ids ascending, each in lo..hi


def encode_readings(epoch: int, version: int, lo: int, hi: int, flat: list[int | bytes]) -> bytes:
    """`flat` is [id, reading, id, reading, ...], ids ascending in lo..hi, each reading a payload of
    encode_reading: the world sends the payloads it holds for world/sense/<id> as they are."""
    return pack({"v": READINGS_VERSION, "ep": epoch, "wv": version, "lo": lo, "hi": hi, "rd": flat})


def decode_readings(payload: bytes) -> Readings:
    """Strict: a payload the world would not send (an entry that does not decode, of another epoch,
    newer than the payload, outside lo..hi or out of order) raises MessageError as a whole."""
    m = unpack_map(payload, "readings", versions=(READINGS_VERSION,))
    try:
        epoch, version = _int(m["ep"], "ep"), _int(m["wv"], "wv")
        lo, hi = _int(m["lo"], "lo"), _int(m["hi"], "hi")
        flat = m["rd"]
    except KeyError as exc:
        raise MessageError(f"readings: {exc!r}") from None
    if min(epoch, version, lo) < 0 or hi < lo:
        raise MessageError("readings: ep, wv, lo and hi are natural numbers, lo <= hi")
    if not isinstance(flat, list) or len(flat) % 2:
        raise MessageError("readings: rd is not an id/reading array")
    entries = []
    last = lo - 1
    for k in range(0, len(flat), 2):
        rid, p = flat[k], flat[k + 1]
        if type(rid) is not int or not last < rid <= hi or type(p) is not bytes:
            raise MessageError(f"readings: entry {k // 2} is not a new id of {lo}..{hi} and a reading")
        upd = decode_reading(p)
        if upd.epoch != epoch or upd.version > version:
            raise MessageError(f"readings: robot {rid}'s reading is of another epoch or newer than wv")
        entries.append((rid, upd))
        last = rid
    return Readings(epoch, version, lo, hi, entries)


# --- mission --------------------------------------------------------------------------------------------
# The object and the cost parameters have one map form each, the same in the scenario file (JSON), the
# mission payload (msgpack) and result.json: object_to_map/cost_to_map write it, object_from_map and
# cost_from_map read and validate it (missing cost fields take CostParams' defaults).

COST_FIELDS = ("alpha", "force", "torque", "metric", "model")
OBJECT_FIELDS = ("length", "width")


def object_to_map(obj: ObjectSpec) -> dict[str, float]:
    return {"length": obj.length, "width": obj.width}


def object_from_map(m: Mapping[str, Any]) -> ObjectSpec:
    length = number_field(m.get("length"), "length", "positive", MAX_DISTANCE)
    width = number_field(m.get("width"), "width", "positive", MAX_DISTANCE)
    if length < width:
        # the object's local x-axis is its long side (reading note 3); MinDim must be the width
        raise FieldError("", "length >= width", m, got=f"length={length:g}, width={width:g}")
    return ObjectSpec(length=length, width=width)


def cost_to_map(cost: CostParams) -> dict[str, float | str]:
    m: dict[str, float | str] = {
        "alpha": cost.alpha,
        "force": cost.force,
        "torque": cost.torque,
        "metric": cost.metric.value,
    }
    if cost.model != CostParams.model:  # absent means "paper": the paper model's files stay as they were
        m["model"] = cost.model
    return m


def known_model(name: str) -> bool:
    try:
        plan_model(name)
    except UnknownModel:
        return False
    return True


def cost_from_map(m: Mapping[str, Any]) -> CostParams:
    metric = m.get("metric", Metric.EUCLIDEAN.value)
    names = [x.value for x in Metric]
    if metric not in names:
        raise FieldError("metric", f"one of {names}", metric)
    model = m.get("model", CostParams.model)
    if not isinstance(model, str) or not known_model(model):
        raise FieldError("model", f"one of {list(model_names())}", model)
    defaults = CostParams()
    # bounded so that no path can cost more than a state message may carry (agent/core/limits.py)
    return CostParams(
        alpha=number_field(m.get("alpha", defaults.alpha), "alpha", "non-negative", MAX_COST_FACTOR),
        force=number_field(m.get("force", defaults.force), "force", "non-negative", MAX_COST_FACTOR),
        torque=number_field(m.get("torque", defaults.torque), "torque", "non-negative", MAX_COST_FACTOR),
        metric=Metric(metric),
        model=model,
    )


def encode_mission(mission: Mission) -> bytes:
    # the planner's defaults are left out: a mission of the feasibility rule, taking the best next hop
    # every round, is the payload it always was
    planner: dict[str, Any] = {}
    if mission.rule is not Rule.FEASIBLE:
        planner["rule"] = mission.rule.value
    if mission.next_hop_every != 1:
        planner["next_hop_every"] = mission.next_hop_every
    return pack(
        {
            "v": VERSION,
            "object": object_to_map(mission.obj),
            "cost": cost_to_map(mission.cost),
            "goal": mission.goal,
            **planner,
        }
    )


def decode_mission(payload: bytes) -> Mission:
    m = unpack_map(payload, "mission")
    try:
        obj = _section(object_from_map, m, "object")
        cost = _section(cost_from_map, m, "cost")
        goal = _int(m["goal"], "goal")
    except KeyError as exc:
        raise MessageError(f"mission: {exc!r}") from None
    if not 0 <= goal < MAX_ROBOTS:
        raise MessageError(f"goal: not a robot id 0..{MAX_ROBOTS - 1}: {goal}")
    rule = m.get("rule", Rule.FEASIBLE.value)
    if rule not in RULES:
        raise MessageError(f"mission: rule is not one of {sorted(RULES)}: {rule!r}")
    every = m.get("next_hop_every", 1)
    if type(every) is not int or not 1 <= every <= MAX_NEXT_HOP_EVERY:
        raise MessageError(f"mission: next_hop_every is not an integer 1..{MAX_NEXT_HOP_EVERY}: {every!r}")
    return Mission(obj=obj, cost=cost, goal=goal, rule=Rule(rule), next_hop_every=every)


def _section(read: Callable[[Mapping[str, Any]], _T], m: Mapping[str, Any], key: str) -> _T:
    value = m[key]
    if not isinstance(value, dict):
        raise MessageError(f"mission: {key} is not a map")
    try:
        return read(value)
    except FieldError as exc:
        raise MessageError(f"mission: {key}{'.' if exc.field else ': '}{exc}") from None


# One packer for every report, reused: a Packer per call was a large part of the encoding. Packing runs in C without
# calling back into Python (plain ints, floats, str, tuples), so it never interleaves with another pack.
packer = msgpack.Packer(use_bin_type=True)


def encode_batch(payloads: dict[int, bytes]) -> bytes:
    """[id, payload, id, payload, ...]: one sample for many robots (docs/protocol.md, "Batches")."""
    flat: list = []
    for rid, payload in payloads.items():
        flat += (rid, payload)
    return packer.pack(flat)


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


@dataclass(frozen=True)
class SenseVersions:
    """The world version of each reading of robots lo..hi (docs/protocol.md, "Readings in bulk")."""

    epoch: int  # the world service's start that answered
    lo: int
    hi: int
    versions: dict[int, int]  # robot -> the version of its reading; a robot of lo..hi not in it has none


def encode_sense_versions(epoch: int, lo: int, hi: int, flat: list[int]) -> bytes:
    """`flat` is [id, version, id, version, ...], ids ascending in lo..hi."""
    return pack({"v": VERSION, "ep": epoch, "lo": lo, "hi": hi, "sv": flat})


def decode_sense_versions(payload: bytes) -> SenseVersions:
    m = unpack_map(payload, "sense versions")
    try:
        epoch, lo, hi, flat = _int(m["ep"], "ep"), _int(m["lo"], "lo"), _int(m["hi"], "hi"), m["sv"]
    except KeyError as exc:
        raise MessageError(f"sense versions: {exc!r}") from None
    if min(epoch, lo) < 0 or hi < lo or not isinstance(flat, list) or len(flat) % 2:
        raise MessageError("sense versions: ep and lo natural numbers, lo <= hi, sv an id/version array")
    versions: dict[int, int] = {}
    for rid, version in zip(flat[::2], flat[1::2], strict=True):
        if type(rid) is not int or not lo <= rid <= hi or type(version) is not int or version < 0:
            raise MessageError(
                f"sense versions: {rid!r}, {version!r} is not an id of {lo}..{hi} and a version"
            )
        versions[rid] = version
    return SenseVersions(epoch, lo, hi, versions)
