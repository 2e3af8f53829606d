"""The scenario format: one JSON object describing an environment, the swarm, the object and the mission.

parse_scenario() turns the JSON value into a frozen Scenario, or raises ScenarioError naming the field
path and what was expected, so a hand-written file can be fixed from the message alone. Random robot
placement is resolved here, so everything downstream sees explicit poses. docs/scenario-format.md
describes every field.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from scipy.spatial import cKDTree
from shapely.geometry import Polygon

from agent.core.models import plan_model
from agent.core.routes import Rule
from agent.core.types import CostParams, Mission, ObjectSpec
from agent.protocol.messages import (
    COST_FIELDS,
    OBJECT_FIELDS,
    cost_from_map,
    cost_to_map,
    object_from_map,
    object_to_map,
)
from sim_world.checks import (
    MAX_DISTANCE,
    MAX_EVENTS,
    MAX_FILE_BYTES,
    MAX_LINKS,
    MAX_NESTING,
    MAX_POLYGONS,
    MAX_ROBOTS,
    MAX_VERTICES,
    Bounds,
    Point,
    Pose,
    ScenarioError,
    boolean,
    coordinate,
    integer,
    is_number,
    list_of,
    natural,
    non_negative,
    object_with,
    point,
    poses_inside,
    positive,
    read_map,
    string,
)
from sim_world.events import AddRobots, Event, ObjectChange, event_from_json
from sim_world.fields import describe, nesting_depth
from sim_world.sensing import Scan, default_scan, parse_max_neighbours, parse_planner, parse_sensing
from sim_world.transport.spec import TransportSpec, parse_transport

__all__ = [
    "Door", "Scan", "Scenario", "ScenarioError", "default_scan", "load_scenario", "parse_scenario",
    "shipped_scenarios",
]  # fmt: skip

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"

# Random placement draws candidates in blocks of this size (x block, then y block, then heading block),
# so a seed's swarm depends only on the seed and the scenario, never on timing.
_PLACEMENT_BLOCK = 1024
_PLACEMENT_TRIES_PER_ROBOT = 1000  # generous: a feasible but crowded spec still succeeds
_PLACEMENT_MIN_TRIES = 100_000
_PLACEMENT_MAX_MISSES = 50_000  # consecutive rejections: the free space is full, stop early

Ring = tuple[Point, ...]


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
    events: tuple[Event, ...] = ()
    scan: Scan | None = None  # None: the readings carry no scan
    # a robot senses at most this many neighbours, its nearest (the paper's r-one: 10; reading note 10);
    # None: every robot in range and line of sight
    max_neighbours: int | None = None
    rule: Rule = Rule.FEASIBLE  # `planner.rule`: the Bellman-Ford rule of every node (reading note 13)
    next_hop_every: int = 1  # `planner.next_hop_every` [rounds] (reading note 11)
    transport: TransportSpec | None = None  # the object carried along the tree (sim_world/transport/)
    # did the file name its cost.model (or a flag choose one)? `run --carry` plans with the registry's
    # CARRY_MODEL where nobody did (deploy/launch/model_choice.py); not part of what the scenario is
    model_named: bool = dataclasses.field(default=False, compare=False)
    damping_named: bool = dataclasses.field(default=False, compare=False)  # the file set next_hop_every
    scan_named: bool = dataclasses.field(default=False, compare=False)  # the file's sensing.scan (or false)

    @property
    def noisy_scan(self) -> bool:
        """Do the robots' scans carry noise (so that what they sense is not ground truth)?"""
        return self.scan is not None and self.scan.noise > 0

    @property
    def mission(self) -> Mission:
        """What every robot is told: the object, the cost model, the goal and the rule."""
        return Mission(
            obj=self.obj, cost=self.cost, goal=self.goal, rule=self.rule, next_hop_every=self.next_hop_every
        )

    def with_model(self, model: str) -> Scenario:
        """This scenario planned with another registered cost model (agent/core/models.py); one that
        plans from scans gets the default scan where this has none, as a scenario file naming it would."""
        scan = self.scan
        if scan is None and plan_model(model).needs_scan:
            scan = default_scan(self.comm_range, self.obj)
        if self.next_hop_every > 1 and not plan_model(model).damped_next_hop:
            raise ScenarioError(
                "planner.next_hop_every", f"the {model} model takes its best route every round: only 1"
            )
        return dataclasses.replace(
            self, cost=dataclasses.replace(self.cost, model=model), scan=scan, model_named=True
        )

    def to_json(self) -> dict[str, Any]:
        """The JSON value of this scenario with an explicit robot list; parse_scenario() reads it back equal."""
        return (
            {
                "name": self.name,
                "bounds": list(self.bounds),
                "obstacles": [[list(p) for p in poly] for poly in self.obstacles],
                "doors": [
                    {"name": d.name, "polygon": [list(p) for p in d.polygon], "closed": d.closed}
                    for d in self.doors
                ],
                "object": object_to_map(self.obj),
                "comm_range": self.comm_range,
                "robots": [list(r) for r in self.robots],
                "goal": self.goal,
                "start": self.start,
                "cost": cost_to_map(self.cost),
                "events": [e.to_json() for e in self.events],
            }
            | self._sensing_json()
            | self._planner_json()
            | ({} if self.transport is None else {"transport": self.transport.to_json()})
        )

    def _planner_json(self) -> dict[str, Any]:
        planner: dict[str, Any] = {} if self.rule is Rule.FEASIBLE else {"rule": self.rule.value}
        if self.next_hop_every != 1:
            planner["next_hop_every"] = self.next_hop_every
        return {"planner": planner} if planner else {}

    def _sensing_json(self) -> dict[str, Any]:
        sensing: dict[str, Any] = {}
        if self.scan is not None:
            sensing["scan"] = self.scan.to_json()
        elif self.scan_named:  # "scan": false, as the file said
            sensing["scan"] = False
        if self.max_neighbours is not None:
            sensing["max_neighbours"] = self.max_neighbours
        return {"sensing": sensing} if sensing else {}


# ---------------------------------------------------------------------------------------------------------
# Sections (the primitive checks are sim_world/checks.py).


def _polygon(value: Any, path: str) -> Ring:
    points = list_of(value, path, "[x, y] vertices", MAX_VERTICES)
    ring = tuple(point(p, f"{path}[{k}]") for k, p in enumerate(points))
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


_TOP_FIELDS = {
    "name", "bounds", "obstacles", "doors", "object", "comm_range", "robots", "goal", "start", "cost", "events",
    "sensing", "planner", "transport",
}  # fmt: skip
_TOP_REQUIRED = {"name", "bounds", "object", "comm_range", "robots", "goal", "start"}


def _bounds(value: Any, path: str) -> Bounds:
    if not isinstance(value, list) or len(value) != 4 or not all(is_number(v) for v in value):
        raise ScenarioError(path, f"expected [xmin, ymin, xmax, ymax] of 4 numbers, got {describe(value)}")
    xmin, ymin, xmax, ymax = (coordinate(v, f"{path}[{k}]") for k, v in enumerate(value))
    if not xmin < xmax:
        raise ScenarioError(path, f"expected xmin < xmax, got xmin={xmin:g}, xmax={xmax:g}")
    if not ymin < ymax:
        raise ScenarioError(path, f"expected ymin < ymax, got ymin={ymin:g}, ymax={ymax:g}")
    return (xmin, ymin, xmax, ymax)


def _doors(value: Any, path: str) -> tuple[Door, ...]:
    doors = []
    seen: set[str] = set()
    for k, item in enumerate(list_of(value, path, "doors", MAX_POLYGONS)):
        where = f"{path}[{k}]"
        object_with(item, where, {"name", "polygon", "closed"}, {"name", "polygon"})
        name = string(item["name"], f"{where}.name")
        if name in seen:
            raise ScenarioError(f"{where}.name", f"duplicate door name {name!r}")
        seen.add(name)
        closed = boolean(item.get("closed", False), f"{where}.closed")
        doors.append(Door(name=name, polygon=_polygon(item["polygon"], f"{where}.polygon"), closed=closed))
    return tuple(doors)


def _object_spec(value: Any, path: str) -> ObjectSpec:
    object_with(value, path, set(OBJECT_FIELDS), set(OBJECT_FIELDS))
    return read_map(object_from_map, value, path)


def _cost(value: Any, path: str) -> CostParams:
    object_with(value, path, set(COST_FIELDS), set())
    return read_map(cost_from_map, value, path)  # it applies the limits of agent/core/limits.py


def _robots(value: Any, path: str, bounds: Bounds, blocked_geoms: list[Polygon]) -> tuple[Pose, ...]:
    if isinstance(value, list):
        robots = poses_inside(value, path, bounds)
        if not robots:
            raise ScenarioError(path, "expected at least one robot")
        return robots
    if isinstance(value, dict):
        object_with(value, path, {"count", "seed", "min_separation"}, {"count", "seed"})
        count = integer(value["count"], f"{path}.count", 1, MAX_ROBOTS)
        seed = natural(value["seed"], f"{path}.seed")
        min_sep = non_negative(value.get("min_separation", 0.0), f"{path}.min_separation", MAX_DISTANCE)
        return _place_random(count, seed, min_sep, bounds, blocked_geoms, path)
    raise ScenarioError(
        path, f"expected a list of [x, y, heading] or {{count, seed, min_separation}}, got {describe(value)}"
    )


def _place_random(
    count: int, seed: int, min_sep: float, bounds: Bounds, blocked_geoms: list[Polygon], path: str
) -> tuple[Pose, ...]:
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


def _check_links(robots: tuple[Pose, ...], comm_range: float, path: str) -> None:
    """Refuse a swarm so dense that the world's links would fill the memory; counting the pairs does not
    make them (the tree counts whole blocks of robots at once)."""
    if len(robots) < 2:
        return
    tree = cKDTree(np.array([(x, y) for x, y, _ in robots]))
    # ordered pairs, each robot with itself included: (count - n) / 2 links
    links = (int(tree.count_neighbors(tree, comm_range)) - len(robots)) // 2
    if links > MAX_LINKS:
        raise ScenarioError(
            path,
            f"expected at most {MAX_LINKS} pairs of robots within comm_range, got {links} "
            f"(mean degree {2 * links / len(robots):.0f}); lower comm_range or spread the robots",
        )


def _robot_id(value: Any, path: str, n: int) -> int:
    rid = integer(value, path)
    if not 0 <= rid < n:
        raise ScenarioError(path, f"expected a robot id in 0..{n - 1} (index into robots), got {rid}")
    return rid


def _events(
    value: Any, path: str, door_names: set[str], bounds: Bounds, n_robots: int, goal: int
) -> tuple[Event, ...]:
    events = []
    last_round = -1
    for k, item in enumerate(list_of(value, path, "events", MAX_EVENTS)):
        where = f"{path}[{k}]"
        event = event_from_json(item, where, doors=door_names, bounds=bounds, goal=goal)
        if isinstance(event, AddRobots):
            n_robots += len(event.robots)
            if n_robots > MAX_ROBOTS:  # ids continue after the last one: every robot ever counts
                raise ScenarioError(
                    f"{where}.robots", f"expected at most {MAX_ROBOTS} robots in all, got {n_robots}"
                )
        if event.round is not None:
            if event.round < last_round:
                # events run in list order; a round going backwards is a contradiction, not a sort request
                raise ScenarioError(
                    f"{where}.round",
                    f"rounds must not decrease along the list, got {event.round} after {last_round}",
                )
            last_round = event.round
        events.append(event)
    return tuple(events)


# ---------------------------------------------------------------------------------------------------------
# Public entry points.


def parse_scenario(data: Any, *, where: str = "scenario") -> Scenario:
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
    if nesting_depth(data, MAX_NESTING) > MAX_NESTING:
        raise ScenarioError("", f"expected lists and objects nested at most {MAX_NESTING} deep")
    object_with(data, "", _TOP_FIELDS, _TOP_REQUIRED)
    name = string(data["name"], "name")
    bounds = _bounds(data["bounds"], "bounds")
    obstacles = tuple(
        _polygon(p, f"obstacles[{k}]")
        for k, p in enumerate(list_of(data.get("obstacles", []), "obstacles", "polygons", MAX_POLYGONS))
    )
    doors = _doors(data.get("doors", []), "doors")
    obj = _object_spec(data["object"], "object")
    comm_range = positive(data["comm_range"], "comm_range", MAX_DISTANCE)
    blocked = [Polygon(p) for p in obstacles] + [Polygon(d.polygon) for d in doors]
    robots = _robots(data["robots"], "robots", bounds, blocked)
    _check_links(robots, comm_range, "comm_range")
    goal = _robot_id(data["goal"], "goal", len(robots))
    start = _robot_id(data["start"], "start", len(robots))
    cost = _cost(data.get("cost", {}), "cost")
    events = _events(data.get("events", []), "events", {d.name for d in doors}, bounds, len(robots), goal)
    scan = parse_sensing(data.get("sensing", {}), "sensing", comm_range, obj, cost)
    max_neighbours = parse_max_neighbours(data.get("sensing", {}), "sensing")
    rule, next_hop_every = parse_planner(data.get("planner", {}), "planner", cost)
    transport = (
        None if "transport" not in data else parse_transport(data["transport"], "transport", bounds, obj)
    )
    for k, event in enumerate(events):
        if isinstance(event, ObjectChange) and transport is None:  # the object is measured as it is carried
            raise ScenarioError(f"events[{k}]", 'an object event needs a transport (add a "transport" block)')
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
        scan=scan,
        max_neighbours=max_neighbours,
        rule=rule,
        next_hop_every=next_hop_every,
        transport=transport,
        model_named=isinstance(data.get("cost"), dict) and "model" in data["cost"],
        damping_named=isinstance(data.get("planner"), dict) and "next_hop_every" in data["planner"],
        scan_named=isinstance(data.get("sensing"), dict) and "scan" in data["sensing"],
    )


def _no_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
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
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ScenarioError(str(path), f"expected a file of at most {MAX_FILE_BYTES} bytes, got {size}")
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ScenarioError(str(path), f"cannot read file: {e}") from None
    try:
        data = json.loads(text, object_pairs_hook=_no_duplicate_keys)
    except RecursionError:  # the parser recurses once per level: a deep document exhausts the stack
        raise ScenarioError(
            str(path), f"invalid JSON: lists and objects nested deeper than {MAX_NESTING}"
        ) from None
    except json.JSONDecodeError as e:
        raise ScenarioError(
            str(path), f"invalid JSON at line {e.lineno}, column {e.colno}: {e.msg}"
        ) from None
    except ValueError as e:  # duplicate key; json gives no position for it
        raise ScenarioError(str(path), f"invalid JSON: {e}") from None
    return parse_scenario(data, where=path.name)
