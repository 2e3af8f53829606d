"""Events: the changes a swarm goes through while it plans, one frozen dataclass each.

Each event class holds everything about its kind of change: its fields, how they are read and validated
from a scenario file (the `action` names the class), its JSON form (to_json), the world admin operations
that make it (ops; apply runs them on a World) and its one-line description. Consumers dispatch on the
class: the memory runner (deploy/launch/memory/paper.py), the Zenoh firing (deploy/observe/faults.py) and
`swarmpath inject`. Adding a kind of event is one class here, plus its Zenoh firing in faults.py when it
is not a change of the world.

Kill and SetDelay are `swarmpath inject`'s alone: a scenario file cannot name them. Rogue and RogueStop
are the adversary of docs/security.md: robot N's agent replaced by a liar holding N's credentials, and
the liar gone with N out of the world.

The world service changes its world only through op records (sim_world/world_ops.py apply_op, the one
place a World is changed by an event).
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

from agent.core.limits import MAX_COST
from agent.core.types import ObjectSpec, SafetyClass
from agent.protocol.messages import object_from_map
from sim_world import rogue_claims
from sim_world.checks import (
    MAX_ROBOTS,
    MAX_ROUND,
    Bounds,
    Pose,
    ScenarioError,
    integer,
    list_of,
    natural,
    non_negative,
    number,
    object_with,
    poses_inside,
    read_map,
    string,
)
from sim_world.fields import describe, printable
from sim_world.transport.spec import check_fits
from sim_world.world_ops import WorldOps, apply_op

# --- events -----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Context:
    """What an event in a scenario file is checked against (None: not checked)."""

    doors: Collection[str] | None = None
    bounds: Bounds | None = None
    goal: int | None = None


SCENARIO_EVENTS: dict[str, type[Event]] = {}  # action -> class, for the events a scenario file may name


@dataclass(frozen=True)
class Event:
    action: ClassVar[str]
    json_fields: ClassVar[frozenset[str]] = frozenset()  # besides action and round, in a scenario file
    optional_fields: ClassVar[frozenset[str]] = frozenset()  # those of json_fields a file may leave out
    round: int | None = field(default=None, kw_only=True)  # fire at this round (None: once settled)

    def __init_subclass__(cls, *, action: str | None = None, scenario: bool = True, **kw: Any) -> None:
        super().__init_subclass__(**kw)
        if action is not None:
            cls.action = action
            if scenario:
                SCENARIO_EVENTS[action] = cls

    def ops(self) -> tuple[dict[str, Any], ...]:
        """The world's op records that make this change; none for a change of the links or agents."""
        return ()

    def ends_agents(self) -> tuple[int, ...]:
        """The robots whose agents this event ends (kills, or removes from the world): over Zenoh they
        are gone only a moment after it fired, and the record says when (`gone_round`)."""
        return ()

    def apply(self, world: WorldOps) -> list[int]:
        """Change the world as this event says; returns the ids of robots it added (else empty)."""
        answers = [apply_op(world, op) for op in self.ops()]
        return [int(a["id"]) for a in answers if "id" in a]

    def describe(self) -> str:
        raise NotImplementedError

    def to_json(self) -> dict[str, Any]:
        """The scenario file's form: action, the event's fields, round (only when given)."""
        out: dict[str, Any] = {"action": self.action, **self._fields_json()}
        if self.round is not None:
            out["round"] = self.round
        return out

    def record(
        self,
        *,
        fired_round: int,
        reconverged_round: int,
        converged: bool,
        path: list[int],
        path_cost: float | None,
        added_ids: list[int] | None = None,
        snapshot: list[list[Any]] | None = None,
        gone_round: int | None = None,
    ) -> dict[str, Any]:
        """result.json's record of this event: when it fired, when the agents it ended were seen gone
        (`gone_round`, for an event that ends agents), when the swarm settled again and on what;
        `snapshot` is every robot's [id, cost, next_hop] then (snapshot_of)."""
        out = {**self.to_json(), "fired_round": fired_round}
        if gone_round is not None:
            out["gone_round"] = gone_round
        if added_ids:
            out["added_ids"] = added_ids
        out.update(reconverged_round=reconverged_round, converged=converged, path=path, path_cost=path_cost)
        if snapshot is not None:
            out["snapshot"] = snapshot
        return out

    def _fields_json(self) -> dict[str, Any]:
        raise NotImplementedError

    @classmethod
    def _fields_from_json(cls, item: dict[str, Any], where: str, ctx: _Context) -> dict[str, Any]:
        raise NotImplementedError


_RECORD_FIELDS = frozenset(
    {
        "fired_round",
        "gone_round",
        "added_ids",
        "reconverged_round",
        "converged",
        "path",
        "path_cost",
        "snapshot",
        "cut_short",
    }
)


def cut_short(record: dict[str, Any]) -> dict[str, Any]:
    """An event's record made when the next event fired at its round before this one settled (while
    the object is carried, robots making way may keep the swarm from settling): marked `cut_short`
    if not converged, so that the run is judged by the events after it, not taken as not settled."""
    if not record["converged"]:
        record["cut_short"] = True
    return record


def snapshot_of(routes: Mapping[int, tuple[float | None, int | None]]) -> list[list[Any]]:
    """An event record's "snapshot": [id, cost, next_hop] of every robot (id -> (cost, next hop)),
    by id; None where a robot has no route."""
    return [[rid, *routes[rid]] for rid in sorted(routes)]


@dataclass(frozen=True)
class DoorEvent(Event):
    door: str
    closed: ClassVar[bool]
    json_fields = frozenset({"door"})

    def ops(self) -> tuple[dict[str, Any], ...]:
        return ({"op": "door", "name": self.door, "closed": self.closed},)

    def describe(self) -> str:
        return f"{self.action.replace('_', ' ')} {printable(self.door)}"

    def _fields_json(self) -> dict[str, Any]:
        return {"door": self.door}

    @classmethod
    def _fields_from_json(cls, item: dict[str, Any], where: str, ctx: _Context) -> dict[str, Any]:
        door = string(item["door"], f"{where}.door")
        if ctx.doors is not None and door not in ctx.doors:
            known = ", ".join(sorted(ctx.doors)) or "none"
            raise ScenarioError(f"{where}.door", f"no door named {door!r} (doors: {known})")
        return {"door": door}


@dataclass(frozen=True)
class CloseDoor(DoorEvent, action="close_door"):
    """The door becomes an obstacle."""

    closed = True


@dataclass(frozen=True)
class OpenDoor(DoorEvent, action="open_door"):
    """The door becomes free space."""

    closed = False


def _robot(value: Any, where: str) -> int:
    # ids are not checked against the robot list: add_robots events may create later ids
    rid = integer(value, where)
    if rid < 0:
        raise ScenarioError(where, f"expected a robot id >= 0, got {rid}")
    if rid >= MAX_ROBOTS:
        raise ScenarioError(where, f"expected a robot id < {MAX_ROBOTS}, got {rid}")
    return rid


def _ids(value: Any, where: str) -> tuple[int, ...]:
    ids = [_robot(v, f"{where}[{j}]") for j, v in enumerate(list_of(value, where, "ids", MAX_ROBOTS))]
    if not ids:
        raise ScenarioError(where, "expected at least one robot id")
    if len(set(ids)) != len(ids):
        raise ScenarioError(where, f"duplicate robot ids in {describe(ids)}")
    return tuple(ids)


@dataclass(frozen=True)
class RemoveRobots(Event, action="remove_robots"):
    """Those robots leave the world (over Zenoh their agents are killed first, like a crash)."""

    ids: tuple[int, ...]
    json_fields = frozenset({"ids"})

    def __post_init__(self) -> None:
        object.__setattr__(self, "ids", tuple(self.ids))

    def ops(self) -> tuple[dict[str, Any], ...]:
        return tuple({"op": "remove", "id": rid} for rid in self.ids)

    def ends_agents(self) -> tuple[int, ...]:
        return self.ids

    def apply(self, world: WorldOps) -> list[int]:
        live = world.poses()
        for op in self.ops():
            if op["id"] in live:  # already gone: removing twice is not an error of the run
                apply_op(world, op)
        return []

    def describe(self) -> str:
        return f"remove {len(self.ids)} robots"

    def _fields_json(self) -> dict[str, Any]:
        return {"ids": list(self.ids)}

    @classmethod
    def _fields_from_json(cls, item: dict[str, Any], where: str, ctx: _Context) -> dict[str, Any]:
        return {"ids": _ids(item["ids"], f"{where}.ids")}


@dataclass(frozen=True)
class AddRobots(Event, action="add_robots"):
    """New robots; their ids continue after the largest id ever used, in list order."""

    robots: tuple[Pose, ...]  # x [m], y [m], heading [rad]
    json_fields = frozenset({"robots"})

    def __post_init__(self) -> None:
        object.__setattr__(self, "robots", tuple((float(x), float(y), float(h)) for x, y, h in self.robots))

    def ops(self) -> tuple[dict[str, Any], ...]:
        return tuple({"op": "add", "x": x, "y": y, "heading": h} for x, y, h in self.robots)

    def describe(self) -> str:
        return f"add {len(self.robots)} robots"

    def _fields_json(self) -> dict[str, Any]:
        return {"robots": [list(r) for r in self.robots]}

    @classmethod
    def _fields_from_json(cls, item: dict[str, Any], where: str, ctx: _Context) -> dict[str, Any]:
        path = f"{where}.robots"
        robots = poses_inside(list_of(item["robots"], path, "[x, y, heading]"), path, ctx.bounds)
        if not robots:
            raise ScenarioError(path, "expected at least one robot")
        return {"robots": robots}


@dataclass(frozen=True)
class SetLoss(Event, action="set_loss"):
    """Every live agent drops this share of its outgoing state messages from then on."""

    probability: float
    seed: int | None = (
        None  # `swarmpath inject loss --seed`: re-seed each agent's draws; not in scenario files
    )
    json_fields = frozenset({"probability"})

    def describe(self) -> str:
        return f"message loss {self.probability:g}"

    def _fields_json(self) -> dict[str, Any]:
        return {"probability": self.probability, **({} if self.seed is None else {"seed": self.seed})}

    @classmethod
    def _fields_from_json(cls, item: dict[str, Any], where: str, ctx: _Context) -> dict[str, Any]:
        p = number(item["probability"], f"{where}.probability")
        if not 0 <= p < 1:
            raise ScenarioError(f"{where}.probability", f"expected 0 <= probability < 1, got {p:g}")
        return {"probability": p}


@dataclass(frozen=True)
class Rogue(Event, action="rogue"):
    """Robot N's agent is replaced by a liar holding N's credentials: it advertises cost C through its
    cheapest neighbour, tries to advance the sequence number and replays old messages (the adversary
    of docs/security.md). It may also lie about its class (`claim_class` S or SM) and, claiming SM,
    its theta_d (`claim_theta` [rad] in its own frame, in [0, pi)); without them it says its own. The
    world keeps the robot: it still senses and is sensed."""

    id: int
    claim_cost: float
    claim_class: SafetyClass | None = None
    claim_theta: float | None = None
    json_fields = frozenset({"id", "claim_cost", *rogue_claims.FIELDS})
    optional_fields = rogue_claims.FIELDS

    def describe(self) -> str:
        lie = rogue_claims.describe_claims(self.claim_class, self.claim_theta)
        return f"robot {self.id} turns rogue, claiming cost {self.claim_cost:g}{lie}"

    def _fields_json(self) -> dict[str, Any]:
        lie = rogue_claims.claims_json(self.claim_class, self.claim_theta)
        return {"id": self.id, "claim_cost": self.claim_cost, **lie}

    @classmethod
    def _fields_from_json(cls, item: dict[str, Any], where: str, ctx: _Context) -> dict[str, Any]:
        rid = _robot(item["id"], f"{where}.id")
        if rid == ctx.goal:
            # The goal's signer issues the sequence numbers: a compromised goal is beyond what the
            # signed state can bound (docs/security.md).
            raise ScenarioError(f"{where}.id", f"the goal ({rid}) cannot be made a rogue")
        cost = non_negative(item["claim_cost"], f"{where}.claim_cost", MAX_COST)
        return {"id": rid, "claim_cost": cost, **rogue_claims.parse_claims(item, where)}


@dataclass(frozen=True)
class RogueStop(Event, action="rogue_stop"):
    """The liar of robot N leaves, and so does robot N: the world removes it."""

    id: int
    json_fields = frozenset({"id"})

    def ops(self) -> tuple[dict[str, Any], ...]:
        return ({"op": "remove", "id": self.id},)

    def ends_agents(self) -> tuple[int, ...]:
        return (self.id,)

    def apply(self, world: WorldOps) -> list[int]:
        return RemoveRobots((self.id,)).apply(world)

    def describe(self) -> str:
        return f"the rogue robot {self.id} leaves"

    def _fields_json(self) -> dict[str, Any]:
        return {"id": self.id}

    @classmethod
    def _fields_from_json(cls, item: dict[str, Any], where: str, ctx: _Context) -> dict[str, Any]:
        return {"id": _robot(item["id"], f"{where}.id")}


@dataclass(frozen=True)
class ObjectChange(Event, action="object"):
    """The manipulator robots measured the object anew: from then on the mission's object is this size,
    every robot reclassifies from its own readings with it and the tree re-forms (docs/transport.md,
    "The object changes"). A scenario names it only with a transport (sim_world/scenario.py)."""

    length: float  # [m]
    width: float  # [m]
    json_fields = frozenset({"length", "width"})

    @property
    def obj(self) -> ObjectSpec:
        return ObjectSpec(self.length, self.width)

    def ops(self) -> tuple[dict[str, Any], ...]:
        return ({"op": "object_size", "length": self.length, "width": self.width},)

    def describe(self) -> str:
        return f"the object measured anew: {self.length:g} x {self.width:g} m"

    def _fields_json(self) -> dict[str, Any]:
        return {"length": self.length, "width": self.width}

    @classmethod
    def _fields_from_json(cls, item: dict[str, Any], where: str, ctx: _Context) -> dict[str, Any]:
        obj = read_map(object_from_map, {"length": item["length"], "width": item["width"]}, where)
        if ctx.bounds is not None:
            check_fits(obj, ctx.bounds, where)
        return {"length": obj.length, "width": obj.width}


@dataclass(frozen=True)
class Kill(Event, action="kill", scenario=False):
    """SIGKILL of each robot's agent process (its task alone in a packed process); the world keeps the
    robot, as it keeps a robot whose controller crashed."""

    ids: tuple[int, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "ids", tuple(self.ids))

    def ends_agents(self) -> tuple[int, ...]:
        return self.ids

    def describe(self) -> str:
        return f"kill {len(self.ids)} robots"

    def _fields_json(self) -> dict[str, Any]:
        return {"ids": list(self.ids)}


@dataclass(frozen=True)
class SetDelay(Event, action="set_delay", scenario=False):
    """Every agent it is fired at waits this long more before each round's message."""

    ms: float  # [ms]

    def describe(self) -> str:
        return f"extra delay {self.ms:g} ms"

    def _fields_json(self) -> dict[str, Any]:
        return {"ms": self.ms}


def event_from_json(
    value: Any,
    where: str = "event",
    *,
    doors: Collection[str] | None = None,
    bounds: Bounds | None = None,
    goal: int | None = None,
) -> Event:
    """Read and validate one event of a scenario file; `doors`, `bounds` and `goal`, when given, are
    the scenario's (a door must exist, a new robot must be inside, the goal is no rogue). Raises
    ScenarioError."""
    if not isinstance(value, dict):
        raise ScenarioError(where, f"expected an object, got {describe(value)}")
    if "action" not in value:
        raise ScenarioError(f"{where}.action", "missing required field")
    action = value["action"]
    cls = SCENARIO_EVENTS.get(action) if isinstance(action, str) else None
    if cls is None:
        raise ScenarioError(
            f"{where}.action", f"expected one of {sorted(SCENARIO_EVENTS)}, got {describe(action)}"
        )
    allowed = {"action", "round", *cls.json_fields}
    object_with(value, where, allowed, allowed - {"round"} - cls.optional_fields)
    kwargs = cls._fields_from_json(value, where, _Context(doors, bounds, goal))
    rnd = natural(value["round"], f"{where}.round", MAX_ROUND) if "round" in value else None
    return cls(**kwargs, round=rnd)


def event_from_record(record: Mapping[str, Any]) -> Event:
    """The event of one of result.json's "events" records (Event.record wrote it)."""
    return event_from_json({k: v for k, v in record.items() if k not in _RECORD_FIELDS}, "record")


def has_rogues(events: Collection[Event]) -> bool:
    """Does an event list turn a robot rogue (which a cost model without a claim rule refuses)?"""
    return any(isinstance(e, Rogue | RogueStop) for e in events)
