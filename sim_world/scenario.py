"""The scenario format: one JSON object describing an environment, the swarm, the object and the mission.

parse_scenario() turns the JSON value into a frozen Scenario, or raises ScenarioError naming the field
path and what was expected, so a hand-written file can be fixed from the message alone. Random robot
placement is resolved here, so everything downstream sees explicit poses. docs/scenario-format.md
describes every field.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon

from agent.core.types import CostParams, Metric, ObjectSpec
from sim_world.fields import check_keys, describe

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"

# Random placement draws candidates in blocks of this size (x block, then y block, then heading block),
# so a seed's swarm depends only on the seed and the scenario, never on timing.
_PLACEMENT_BLOCK = 1024
_PLACEMENT_TRIES_PER_ROBOT = 1000  # generous: a feasible but crowded spec still succeeds
_PLACEMENT_MIN_TRIES = 100_000
_PLACEMENT_MAX_MISSES = 50_000  # consecutive rejections: the free space is full, stop early

_EVENT_FIELDS = {
    "close_door": {"action", "door", "round"},
    "open_door": {"action", "door", "round"},
    "remove_robots": {"action", "ids", "round"},
    "add_robots": {"action", "robots", "round"},
    "set_loss": {"action", "probability", "round"},
}


class ScenarioError(ValueError):
    """A scenario that does not follow the format; the message starts with the field path."""

    def __init__(self, path: str, message: str | None = None) -> None:
        if message is None:  # ScenarioError("whole message") also works
            path, message = "", path
        super().__init__(f"{path}: {message}" if path else message)
        self.path = path  # e.g. "robots[3]"; "" when the problem is the whole document
        self.detail = message


Point = tuple[float, float]
Ring = tuple[Point, ...]
Pose = tuple[float, float, float]


@dataclass(frozen=True)
class Door:
    """A movable obstacle: a polygon that blocks sight and counts for d_min only while closed."""

    name: str
    polygon: Ring
    closed: bool = False


@dataclass(frozen=True)
class Scenario:
    name: str
    bounds: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax [m]
    obstacles: tuple[Ring, ...]  # simple polygons, vertices [m]
    doors: tuple[Door, ...]
    obj: ObjectSpec
    comm_range: float  # [m]
    robots: tuple[Pose, ...]  # x [m], y [m], heading [rad]; robot id = index
    goal: int
    start: int
    cost: CostParams
    events: tuple[dict, ...] = ()

    def to_json(self) -> dict:
        """The JSON value of this scenario with an explicit robot list; parse_scenario() reads it back equal."""
        return {
            "name": self.name,
            "bounds": list(self.bounds),
            "obstacles": [[list(p) for p in poly] for poly in self.obstacles],
            "doors": [
                {"name": d.name, "polygon": [list(p) for p in d.polygon], "closed": d.closed}
                for d in self.doors
            ],
            "object": {"length": self.obj.length, "width": self.obj.width},
            "comm_range": self.comm_range,
            "robots": [list(r) for r in self.robots],
            "goal": self.goal,
            "start": self.start,
            "cost": {
                "alpha": self.cost.alpha,
                "force": self.cost.force,
                "torque": self.cost.torque,
                "metric": self.cost.metric.value,
            },
            "events": [_event_to_json(e) for e in self.events],
        }


# ---------------------------------------------------------------------------------------------------------
# Primitive checks. Each takes the value and its field path and returns the normalized value.


def _is_number(value: Any) -> bool:
    # bool is a subclass of int, but true/false in a coordinate is always a mistake
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _number(value: Any, path: str) -> float:
    if not _is_number(value):
        raise ScenarioError(path, f"expected a number, got {describe(value)}")
    if not math.isfinite(value):
        raise ScenarioError(path, f"expected a finite number, got {describe(value)}")
    return float(value)


def _positive(value: Any, path: str) -> float:
    x = _number(value, path)
    if x <= 0:
        raise ScenarioError(path, f"expected a positive number, got {describe(value)}")
    return x


def _non_negative(value: Any, path: str) -> float:
    x = _number(value, path)
    if x < 0:
        raise ScenarioError(path, f"expected a number >= 0, got {describe(value)}")
    return x


def _int(value: Any, path: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ScenarioError(path, f"expected an integer, got {describe(value)}")
    return value


def _str(value: Any, path: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise ScenarioError(path, f"expected a non-empty string, got {describe(value)}")
    return value


def _list(value: Any, path: str, what: str) -> list:
    if not isinstance(value, list):
        raise ScenarioError(path, f"expected a list of {what}, got {describe(value)}")
    return value


def _object(value: Any, path: str, allowed: set[str], required: set[str]) -> dict:
    if not isinstance(value, dict):
        raise ScenarioError(path, f"expected an object, got {describe(value)}")
    check_keys(value, path, allowed, required, ScenarioError)
    return value


def _point(value: Any, path: str) -> Point:
    if not isinstance(value, list) or len(value) != 2 or not all(_is_number(v) for v in value):
        raise ScenarioError(path, f"expected [x, y] of 2 numbers, got {describe(value)}")
    return (_number(value[0], f"{path}[0]"), _number(value[1], f"{path}[1]"))


def _pose(value: Any, path: str) -> Pose:
    if not isinstance(value, list) or len(value) != 3 or not all(_is_number(v) for v in value):
        raise ScenarioError(path, f"expected [x, y, heading] of 3 numbers, got {describe(value)}")
    return (_number(value[0], f"{path}[0]"), _number(value[1], f"{path}[1]"), _number(value[2], f"{path}[2]"))


def _polygon(value: Any, path: str) -> Ring:
    points = _list(value, path, "[x, y] vertices")
    ring = tuple(_point(p, f"{path}[{k}]") for k, p in enumerate(points))
    # an explicitly closed ring (last vertex == first) is fine
    distinct = ring[:-1] if len(ring) > 1 and ring[0] == ring[-1] else ring
    if len(set(distinct)) < 3:
        raise ScenarioError(
            path, f"expected a polygon of at least 3 distinct [x, y] vertices, got {len(ring)}"
        )
    poly = Polygon(ring)
    if not poly.is_valid or poly.area <= 0:
        reason = shapely.is_valid_reason(poly)
        raise ScenarioError(path, f"not a valid simple polygon ({reason})")
    return ring


def _strictly_inside(pose: Pose | Point, bounds: tuple[float, float, float, float]) -> bool:
    xmin, ymin, xmax, ymax = bounds
    return xmin < pose[0] < xmax and ymin < pose[1] < ymax


# ---------------------------------------------------------------------------------------------------------
# Sections.

_TOP_FIELDS = {
    "name", "bounds", "obstacles", "doors", "object", "comm_range", "robots", "goal", "start", "cost", "events",
}  # fmt: skip
_TOP_REQUIRED = {"name", "bounds", "object", "comm_range", "robots", "goal", "start"}


def _bounds(value: Any, path: str) -> tuple[float, float, float, float]:
    if not isinstance(value, list) or len(value) != 4 or not all(_is_number(v) for v in value):
        raise ScenarioError(path, f"expected [xmin, ymin, xmax, ymax] of 4 numbers, got {describe(value)}")
    xmin, ymin, xmax, ymax = (_number(v, f"{path}[{k}]") for k, v in enumerate(value))
    if not xmin < xmax:
        raise ScenarioError(path, f"expected xmin < xmax, got xmin={xmin:g}, xmax={xmax:g}")
    if not ymin < ymax:
        raise ScenarioError(path, f"expected ymin < ymax, got ymin={ymin:g}, ymax={ymax:g}")
    return (xmin, ymin, xmax, ymax)


def _doors(value: Any, path: str) -> tuple[Door, ...]:
    doors = []
    seen: set[str] = set()
    for k, item in enumerate(_list(value, path, "doors")):
        where = f"{path}[{k}]"
        _object(item, where, {"name", "polygon", "closed"}, {"name", "polygon"})
        name = _str(item["name"], f"{where}.name")
        if name in seen:
            raise ScenarioError(f"{where}.name", f"duplicate door name {name!r}")
        seen.add(name)
        closed = item.get("closed", False)
        if not isinstance(closed, bool):
            raise ScenarioError(f"{where}.closed", f"expected true or false, got {describe(closed)}")
        doors.append(Door(name=name, polygon=_polygon(item["polygon"], f"{where}.polygon"), closed=closed))
    return tuple(doors)


def _object_spec(value: Any, path: str) -> ObjectSpec:
    _object(value, path, {"length", "width"}, {"length", "width"})
    length = _positive(value["length"], f"{path}.length")
    width = _positive(value["width"], f"{path}.width")
    if length < width:
        # the object's local x-axis is its long side (reading note 3); MinDim must be the width
        raise ScenarioError(path, f"expected length >= width, got length={length:g}, width={width:g}")
    return ObjectSpec(length=length, width=width)


def _cost(value: Any, path: str) -> CostParams:
    _object(value, path, {"alpha", "force", "torque", "metric"}, set())
    metric = value.get("metric", Metric.EUCLIDEAN.value)
    names = [m.value for m in Metric]
    if metric not in names:
        raise ScenarioError(f"{path}.metric", f"expected one of {names}, got {describe(metric)}")
    return CostParams(
        alpha=_non_negative(value.get("alpha", 1.0), f"{path}.alpha"),
        force=_non_negative(value.get("force", 1.0), f"{path}.force"),
        torque=_non_negative(value.get("torque", 0.0), f"{path}.torque"),
        metric=Metric(metric),
    )


def _robot_list(value: list, path: str, bounds: tuple[float, float, float, float]) -> tuple[Pose, ...]:
    robots = []
    for k, item in enumerate(value):
        pose = _pose(item, f"{path}[{k}]")
        if not _strictly_inside(pose, bounds):
            raise ScenarioError(
                f"{path}[{k}]",
                f"robot at ({pose[0]:g}, {pose[1]:g}) is not strictly inside bounds {list(bounds)}",
            )
        robots.append(pose)
    return tuple(robots)


def _robots(value: Any, path: str, bounds, blocked_geoms: list[Polygon]) -> tuple[Pose, ...]:
    if isinstance(value, list):
        robots = _robot_list(value, path, bounds)
        if not robots:
            raise ScenarioError(path, "expected at least one robot")
        return robots
    if isinstance(value, dict):
        _object(value, path, {"count", "seed", "min_separation"}, {"count", "seed"})
        count = _int(value["count"], f"{path}.count")
        if count < 1:
            raise ScenarioError(f"{path}.count", f"expected an integer >= 1, got {count}")
        seed = _int(value["seed"], f"{path}.seed")
        if seed < 0:
            raise ScenarioError(f"{path}.seed", f"expected an integer >= 0, got {seed}")
        min_sep = _non_negative(value.get("min_separation", 0.0), f"{path}.min_separation")
        return _place_random(count, seed, min_sep, bounds, blocked_geoms, path)
    raise ScenarioError(
        path, f"expected a list of [x, y, heading] or {{count, seed, min_separation}}, got {describe(value)}"
    )


def _place_random(count, seed, min_sep, bounds, blocked_geoms, path) -> tuple[Pose, ...]:
    """Seeded rejection sampling: uniform in the bounds, not inside/on an obstacle or door, min_sep apart."""
    xmin, ymin, xmax, ymax = bounds
    rng = np.random.default_rng(seed)
    blocked = shapely.union_all(blocked_geoms) if blocked_geoms else None
    if blocked is not None:
        shapely.prepare(blocked)
    # a hash grid with cells of min_sep: a too-close robot can only be in the 3x3 cells around a candidate
    cell = min_sep if min_sep > 0 else 1.0
    grid: dict[tuple[int, int], list[tuple[float, float]]] = {}
    placed: list[Pose] = []
    tries = misses = 0
    max_tries = max(_PLACEMENT_MIN_TRIES, _PLACEMENT_TRIES_PER_ROBOT * count)
    while len(placed) < count and tries < max_tries and misses < _PLACEMENT_MAX_MISSES:
        xs = rng.uniform(xmin, xmax, _PLACEMENT_BLOCK)
        ys = rng.uniform(ymin, ymax, _PLACEMENT_BLOCK)
        hs = rng.uniform(-math.pi, math.pi, _PLACEMENT_BLOCK)  # [rad] in [-pi, pi)
        ok = (xs > xmin) & (xs < xmax) & (ys > ymin) & (ys < ymax)
        if blocked is not None:
            ok &= ~shapely.intersects_xy(blocked, xs, ys)  # intersects: on the boundary is rejected too
        for x, y, h, good in zip(xs.tolist(), ys.tolist(), hs.tolist(), ok.tolist()):
            if len(placed) >= count or tries >= max_tries or misses >= _PLACEMENT_MAX_MISSES:
                break
            tries += 1
            misses += 1
            if not good:
                continue
            if min_sep > 0:
                cx, cy = math.floor(x / cell), math.floor(y / cell)
                near = (
                    q
                    for gx in (cx - 1, cx, cx + 1)
                    for gy in (cy - 1, cy, cy + 1)
                    for q in grid.get((gx, gy), ())
                )
                if any(math.hypot(x - qx, y - qy) < min_sep for qx, qy in near):
                    continue
                grid.setdefault((cx, cy), []).append((x, y))
            placed.append((x, y, h))
            misses = 0
    if len(placed) < count:
        raise ScenarioError(
            path,
            f"could place only {len(placed)} of {count} robots in {tries} tries "
            f"(min_separation={min_sep:g}); lower count or min_separation",
        )
    return tuple(placed)


def _robot_id(value: Any, path: str, n: int) -> int:
    rid = _int(value, path)
    if not 0 <= rid < n:
        raise ScenarioError(path, f"expected a robot id in 0..{n - 1} (index into robots), got {rid}")
    return rid


def _events(value: Any, path: str, door_names: set[str], bounds) -> tuple[dict, ...]:
    events = []
    last_round = -1
    for k, item in enumerate(_list(value, path, "events")):
        where = f"{path}[{k}]"
        if not isinstance(item, dict):
            raise ScenarioError(where, f"expected an object, got {describe(item)}")
        if "action" not in item:
            raise ScenarioError(f"{where}.action", "missing required field")
        action = item["action"]
        if action not in _EVENT_FIELDS:
            raise ScenarioError(
                f"{where}.action", f"expected one of {sorted(_EVENT_FIELDS)}, got {describe(action)}"
            )
        fields = _EVENT_FIELDS[action]
        _object(item, where, fields, fields - {"round"})
        event: dict[str, Any] = {"action": action}
        if action in ("close_door", "open_door"):
            door = _str(item["door"], f"{where}.door")
            if door not in door_names:
                known = ", ".join(sorted(door_names)) or "none"
                raise ScenarioError(f"{where}.door", f"no door named {door!r} (doors: {known})")
            event["door"] = door
        elif action == "remove_robots":
            ids = [
                _int(v, f"{where}.ids[{j}]") for j, v in enumerate(_list(item["ids"], f"{where}.ids", "ids"))
            ]
            if not ids:
                raise ScenarioError(f"{where}.ids", "expected at least one robot id")
            for j, rid in enumerate(ids):
                # ids are not checked against the robot list: add_robots events may create later ids
                if rid < 0:
                    raise ScenarioError(f"{where}.ids[{j}]", f"expected a robot id >= 0, got {rid}")
            if len(set(ids)) != len(ids):
                raise ScenarioError(f"{where}.ids", f"duplicate robot ids in {ids}")
            event["ids"] = ids
        elif action == "add_robots":
            robots = _robot_list(
                _list(item["robots"], f"{where}.robots", "[x, y, heading]"), f"{where}.robots", bounds
            )
            if not robots:
                raise ScenarioError(f"{where}.robots", "expected at least one robot")
            event["robots"] = [list(r) for r in robots]
        else:  # set_loss
            p = _number(item["probability"], f"{where}.probability")
            if not 0 <= p < 1:
                raise ScenarioError(f"{where}.probability", f"expected 0 <= probability < 1, got {p:g}")
            event["probability"] = p
        if "round" in item:
            r = _int(item["round"], f"{where}.round")
            if r < 0:
                raise ScenarioError(f"{where}.round", f"expected an integer >= 0, got {r}")
            if r < last_round:
                # events run in list order; a round going backwards is a contradiction, not a sort request
                raise ScenarioError(
                    f"{where}.round", f"rounds must not decrease along the list, got {r} after {last_round}"
                )
            last_round = r
            event["round"] = r
        events.append(event)
    return tuple(events)


def _event_to_json(event: dict) -> dict:
    out = dict(event)
    if "ids" in out:
        out["ids"] = list(out["ids"])
    if "robots" in out:
        out["robots"] = [list(r) for r in out["robots"]]
    return out


# ---------------------------------------------------------------------------------------------------------
# Public entry points.


def parse_scenario(data: dict, *, where: str = "scenario") -> Scenario:
    """Validate a scenario's JSON value; `where` (e.g. the file name) prefixes every error message."""
    try:
        return _parse(data)
    except ScenarioError as e:
        raise ScenarioError(_join_where(where, e.path), e.detail) from None


def _join_where(where: str, path: str) -> str:
    if not where:
        return path
    return f"{where}: {path}" if path else where


def _parse(data: Any) -> Scenario:
    if not isinstance(data, dict):
        raise ScenarioError("", f"expected a JSON object at the top level, got {describe(data)}")
    _object(data, "", _TOP_FIELDS, _TOP_REQUIRED)
    name = _str(data["name"], "name")
    bounds = _bounds(data["bounds"], "bounds")
    obstacles = tuple(
        _polygon(p, f"obstacles[{k}]")
        for k, p in enumerate(_list(data.get("obstacles", []), "obstacles", "polygons"))
    )
    doors = _doors(data.get("doors", []), "doors")
    obj = _object_spec(data["object"], "object")
    comm_range = _positive(data["comm_range"], "comm_range")
    blocked = [Polygon(p) for p in obstacles] + [Polygon(d.polygon) for d in doors]
    robots = _robots(data["robots"], "robots", bounds, blocked)
    goal = _robot_id(data["goal"], "goal", len(robots))
    start = _robot_id(data["start"], "start", len(robots))
    cost = _cost(data.get("cost", {}), "cost")
    events = _events(data.get("events", []), "events", {d.name for d in doors}, bounds)
    return Scenario(
        name=name,
        bounds=bounds,
        obstacles=obstacles,
        doors=doors,
        obj=obj,
        comm_range=comm_range,
        robots=robots,
        goal=goal,
        start=start,
        cost=cost,
        events=events,
    )


def _no_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"duplicate field {key!r}")
        out[key] = value
    return out


def shipped_scenarios() -> list[str]:
    """Names (file stems) of the scenarios shipped in sim_world/scenarios, sorted."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.json"))


def load_scenario(path_or_name: str | Path) -> Scenario:
    """Load a scenario from a JSON file path, or by the name of a shipped scenario (e.g. "fig8_doors")."""
    path = Path(path_or_name)
    if not path.is_file():
        stem = str(path_or_name).removesuffix(".json")
        shipped = SCENARIO_DIR / f"{stem}.json"
        if isinstance(path_or_name, str) and "/" not in stem and shipped.is_file():
            path = shipped
        else:
            raise ScenarioError(
                str(path_or_name),
                f"no such file and no shipped scenario of that name (shipped: {', '.join(shipped_scenarios())})",
            )
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ScenarioError(str(path), f"cannot read file: {e}") from None
    try:
        data = json.loads(text, object_pairs_hook=_no_duplicate_keys)
    except json.JSONDecodeError as e:
        raise ScenarioError(
            str(path), f"invalid JSON at line {e.lineno}, column {e.colno}: {e.msg}"
        ) from None
    except ValueError as e:  # duplicate key; json gives no position for it
        raise ScenarioError(str(path), f"invalid JSON: {e}") from None
    return parse_scenario(data, where=path.name)
