"""The scenario format: what it accepts, what it rejects and how it says so."""

from __future__ import annotations

import copy
import json
import math

import pytest

from agent.core.types import CostParams, Metric, Mission, ObjectSpec, SafetyClass
from agent.protocol.messages import (
    MessageError,
    cost_from_map,
    cost_to_map,
    decode_mission,
    encode_mission,
    object_from_map,
    object_to_map,
    pack,
)
from sim_world.events import (
    SCENARIO_EVENTS,
    AddRobots,
    CloseDoor,
    Kill,
    OpenDoor,
    RemoveRobots,
    Rogue,
    RogueStop,
    SetDelay,
    SetLoss,
    event_from_json,
    event_from_record,
)
from sim_world.scenario import (
    Door,
    Scenario,
    ScenarioError,
    load_scenario,
    parse_scenario,
    shipped_scenarios,
)
from sim_world.world import World
from sim_world.world_ops import OpError, apply_op

SQUARE = [[4.0, 4.0], [6.0, 4.0], [6.0, 6.0], [4.0, 6.0]]
DOOR = [[4.0, 7.0], [6.0, 7.0], [6.0, 7.5], [4.0, 7.5]]


def valid() -> dict:
    return {
        "name": "unit",
        "bounds": [0, 0, 10, 10],
        "obstacles": [SQUARE],
        "doors": [{"name": "d1", "polygon": DOOR}],
        "object": {"length": 0.8, "width": 0.4},
        "comm_range": 1.5,
        "robots": [[1, 1, 0], [2, 1, 0.5], [3, 1, -1.0]],
        "goal": 0,
        "start": 2,
        "cost": {"alpha": 2.0, "force": 1.0, "torque": 0.5, "metric": "hops"},
        "events": [
            {"action": "close_door", "door": "d1", "round": 5},
            {"action": "set_loss", "probability": 0.1},
            {"action": "remove_robots", "ids": [1], "round": 7},
            {"action": "add_robots", "robots": [[8, 8, 0]], "round": 7},
            {"action": "open_door", "door": "d1"},
        ],
    }


def with_(path: str, value) -> dict:
    """valid() with the field at a dotted path (list indices as numbers) set to value."""
    data = valid()
    keys = [int(k) if k.isdigit() else k for k in path.split(".")]
    target = data
    for k in keys[:-1]:
        target = target[k]
    target[keys[-1]] = value
    return data


def without(key: str) -> dict:
    data = valid()
    del data[key]
    return data


def error_of(data) -> str:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(data)
    return str(info.value)


# --- accepted --------------------------------------------------------------------------------------------


def test_valid_scenario_is_parsed_into_typed_fields():
    s = parse_scenario(valid())
    assert s.name == "unit"
    assert s.bounds == (0.0, 0.0, 10.0, 10.0)
    assert s.obstacles == (tuple(tuple(p) for p in SQUARE),)
    assert s.doors == (Door(name="d1", polygon=tuple(tuple(p) for p in DOOR), closed=False),)
    assert s.obj == ObjectSpec(length=0.8, width=0.4)
    assert s.comm_range == 1.5
    assert s.robots == ((1.0, 1.0, 0.0), (2.0, 1.0, 0.5), (3.0, 1.0, -1.0))
    assert (s.goal, s.start) == (0, 2)
    assert s.cost == CostParams(alpha=2.0, force=1.0, torque=0.5, metric=Metric.HOPS)
    assert s.events == (
        CloseDoor("d1", round=5),
        SetLoss(0.1),
        RemoveRobots((1,), round=7),
        AddRobots(((8.0, 8.0, 0.0),), round=7),
        OpenDoor("d1"),
    )
    assert [e.to_json() for e in s.events] == [
        {"action": "close_door", "door": "d1", "round": 5},
        {"action": "set_loss", "probability": 0.1},
        {"action": "remove_robots", "ids": [1], "round": 7},
        {"action": "add_robots", "robots": [[8.0, 8.0, 0.0]], "round": 7},
        {"action": "open_door", "door": "d1"},
    ]


def test_optional_fields_have_defaults():
    data = valid()
    for key in ("obstacles", "doors", "cost", "events"):
        del data[key]
    s = parse_scenario(data)
    assert s.obstacles == () and s.doors == () and s.events == ()
    assert s.cost == CostParams(alpha=1.0, force=1.0, torque=0.0, metric=Metric.EUCLIDEAN)


def test_partial_cost_keeps_other_defaults():
    s = parse_scenario(with_("cost", {"alpha": 3}))
    assert s.cost == CostParams(alpha=3.0, force=1.0, torque=0.0, metric=Metric.EUCLIDEAN)


def test_explicit_robot_may_stand_inside_an_obstacle():
    # it is then simply U; only the bounds are enforced for explicit robots
    s = parse_scenario(with_("robots", [[5, 5, 0], [1, 1, 0], [2, 2, 0]]))
    assert s.robots[0] == (5.0, 5.0, 0.0)


def test_closed_ring_and_door_closed_flag():
    data = with_("obstacles", [SQUARE + [SQUARE[0]]])
    data["doors"][0]["closed"] = True
    s = parse_scenario(data)
    assert s.doors[0].closed is True
    assert len(s.obstacles[0]) == 5


def test_to_json_round_trips():
    s = parse_scenario(valid())
    again = parse_scenario(json.loads(json.dumps(s.to_json())))
    assert again == s


def test_round_trip_of_random_placement_gives_explicit_list():
    s = parse_scenario(with_("robots", {"count": 30, "seed": 3, "min_separation": 0.5}))
    j = s.to_json()
    assert isinstance(j["robots"], list) and len(j["robots"]) == 30
    assert parse_scenario(j) == s


# --- rejected, with the field path in the message ---------------------------------------------------------


def test_spec_example_message():
    msg = error_of(with_("robots", [[1, 1, 0], [2, 2, 0], [3, 3, 0], [1, 2]]))
    assert "robots[3]: expected [x, y, heading] of 3 numbers, got [1, 2]" in msg


@pytest.mark.parametrize(
    ("data", "expected"),
    [
        # unknown fields, at every level
        (with_("colour", "red"), "colour: unknown field"),
        (with_("object.lenght", 1.0), "object.lenght: unknown field"),
        (with_("doors.0.colsed", True), "doors[0].colsed: unknown field"),
        (with_("cost.beta", 1.0), "cost.beta: unknown field"),
        (with_("events.0.when", 3), "events[0].when: unknown field"),
        (with_("robots", {"count": 3, "seed": 1, "spacing": 1}), "robots.spacing: unknown field"),
        # missing
        (without("comm_range"), "comm_range: missing required field"),
        (without("goal"), "goal: missing required field"),
        (with_("object", {"length": 1}), "object.width: missing required field"),
        # wrong types
        (with_("name", ""), "name: expected a non-empty string"),
        (with_("name", 3), "name: expected a non-empty string"),
        (with_("comm_range", "1.5"), 'comm_range: expected a number, got "1.5"'),
        (with_("comm_range", True), "comm_range: expected a number, got true"),
        (with_("bounds", [0, 0, 10]), "bounds: expected [xmin, ymin, xmax, ymax] of 4 numbers"),
        (with_("bounds", [0, 0, 10, False]), "bounds: expected [xmin, ymin, xmax, ymax]"),
        (with_("obstacles", {"a": 1}), "obstacles: expected a list of polygons"),
        (with_("obstacles", [[[0, 0], [1, 0], [1, "1"]]]), "obstacles[0][2]: expected [x, y] of 2 numbers"),
        (with_("doors.0.closed", "yes"), 'doors[0].closed: expected true or false, got "yes"'),
        (
            with_("robots", "many"),
            "robots: expected a list of [x, y, heading] or {count, seed, min_separation}",
        ),
        (with_("robots", [[1, 1, True]]), "robots[0]: expected [x, y, heading] of 3 numbers"),
        (with_("cost.metric", "manhattan"), "cost.metric: expected one of ['euclidean', 'hops']"),
        # NaN and infinity
        (with_("comm_range", math.nan), "comm_range: expected a finite number, got NaN"),
        (with_("bounds", [0, 0, math.inf, 10]), "bounds[2]: expected a finite number, got Infinity"),
        (with_("robots", [[1, math.nan, 0]]), "robots[0][1]: expected a finite number, got NaN"),
        (with_("cost.alpha", -math.inf), "cost.alpha: expected a finite number"),
        (
            with_("obstacles", [[[0, 0], [1, 0], [1, math.nan]]]),
            "obstacles[0][2][1]: expected a finite number",
        ),
        # values out of range
        (with_("bounds", [0, 0, 0, 10]), "bounds: expected xmin < xmax"),
        (with_("bounds", [0, 5, 10, 5]), "bounds: expected ymin < ymax"),
        (with_("comm_range", 0), "comm_range: expected a positive number"),
        (with_("object", {"length": 0.3, "width": 0.6}), "object: expected length >= width"),
        (with_("object", {"length": 0.3, "width": 0}), "object.width: expected a positive number"),
        (with_("cost.torque", -1), "cost.torque: expected a number >= 0"),
        (with_("robots", [[0, 5, 0]]), "robots[0]: robot at (0, 5) is not strictly inside bounds"),
        (with_("robots", [[5, 11, 0]]), "robots[0]: robot at (5, 11) is not strictly inside bounds"),
        (with_("robots", []), "robots: expected at least one robot"),
        # bad polygons
        (with_("obstacles", [[[0, 0], [1, 1]]]), "obstacles[0]: expected a polygon of at least 3 distinct"),
        (with_("obstacles", [[[0, 0], [2, 2], [2, 0], [0, 2]]]), "obstacles[0]: not a valid simple polygon"),
        (with_("obstacles", [[[0, 0], [1, 1], [2, 2]]]), "obstacles[0]: not a valid simple polygon"),
        (with_("doors.0.polygon", [[0, 0], [2, 2], [2, 0], [0, 2]]), "doors[0].polygon: not a valid simple"),
        # doors
        (
            with_("doors", [{"name": "a", "polygon": DOOR}, {"name": "a", "polygon": SQUARE}]),
            "doors[1].name: duplicate",
        ),
        # goal and start ids
        (with_("goal", 3), "goal: expected a robot id in 0..2 (index into robots), got 3"),
        (with_("start", -1), "start: expected a robot id in 0..2"),
        (with_("goal", True), "goal: expected an integer, got true"),
        (with_("start", 1.0), "start: expected an integer, got 1.0"),
        # events
        (with_("events", {}), "events: expected a list of events"),
        (with_("events.0.action", "explode"), "events[0].action: expected one of"),
        (with_("events.0.door", "front"), "events[0].door: no door named 'front' (doors: d1)"),
        (with_("events", [{"door": "d1"}]), "events[0].action: missing required field"),
        (with_("events", [{"action": "open_door"}]), "events[0].door: missing required field"),
        (with_("events.0.round", -1), "events[0].round: expected an integer >= 0"),
        (with_("events.0.round", 2.5), "events[0].round: expected an integer"),
        (with_("events.2.round", 4), "events[2].round: rounds must not decrease"),
        (with_("events.1.probability", 1.0), "events[1].probability: expected 0 <= probability < 1"),
        (with_("events.1.probability", "0.1"), "events[1].probability: expected a number"),
        (with_("events.2.ids", [1, True]), "events[2].ids[1]: expected an integer, got true"),
        (with_("events.2.ids", [1, 1]), "events[2].ids: duplicate robot ids"),
        (with_("events.2.ids", []), "events[2].ids: expected at least one robot id"),
        (
            with_("events.3.robots", [[8, 80, 0]]),
            "events[3].robots[0]: robot at (8, 80) is not strictly inside",
        ),
        (with_("events.3.robots", [[8, 8]]), "events[3].robots[0]: expected [x, y, heading] of 3 numbers"),
        (with_("events.3.ids", [1]), "events[3].ids: unknown field"),
        # not an object at all
        ([1, 2, 3], "expected a JSON object at the top level"),
        ("scenario", "expected a JSON object at the top level"),
    ],
)
def test_rejected_with_field_path(data, expected):
    assert expected in error_of(data)


def test_error_is_value_error_with_path_attribute():
    with pytest.raises(ValueError) as info:
        parse_scenario(with_("goal", 9), where="mine.json")
    assert isinstance(info.value, ScenarioError)
    assert str(info.value).startswith("mine.json: goal: ")
    assert info.value.path == "mine.json: goal"


def test_unknown_field_suggests_the_close_match():
    assert "did you mean 'length'?" in error_of(with_("object.lenght", 1.0))


# --- seeded random placement ----------------------------------------------------------------------------


def _random(count=80, seed=7, min_sep=0.4) -> Scenario:
    return parse_scenario(with_("robots", {"count": count, "seed": seed, "min_separation": min_sep}))


def test_seeded_placement_is_deterministic():
    assert _random().robots == _random().robots
    assert _random(seed=8).robots != _random().robots


def test_seeded_placement_respects_bounds_obstacles_doors_and_separation():
    from shapely.geometry import Point, Polygon

    s = _random(count=150, min_sep=0.4)
    assert len(s.robots) == 150
    blocked = [Polygon(SQUARE), Polygon(DOOR)]
    for x, y, h in s.robots:
        assert 0 < x < 10 and 0 < y < 10
        assert -math.pi <= h < math.pi
        assert not any(p.intersects(Point(x, y)) for p in blocked)
    for i, a in enumerate(s.robots):
        for b in s.robots[i + 1 :]:
            assert math.hypot(a[0] - b[0], a[1] - b[1]) >= 0.4


def test_impossible_placement_is_an_error():
    msg = error_of(with_("robots", {"count": 500, "seed": 1, "min_separation": 1.0}))
    assert "robots: could place only" in msg and "of 500 robots" in msg


def test_placement_spec_fields_are_checked():
    assert "robots.count: expected an integer >= 1" in error_of(with_("robots", {"count": 0, "seed": 1}))
    assert "robots.seed: expected an integer" in error_of(with_("robots", {"count": 3, "seed": "x"}))
    assert "robots.seed: missing required field" in error_of(with_("robots", {"count": 3}))
    msg = error_of(with_("robots", {"count": 3, "seed": 1, "min_separation": -1}))
    assert "robots.min_separation: expected a number >= 0" in msg


# --- files ------------------------------------------------------------------------------------------------


def test_load_reports_json_position(tmp_path):
    path = tmp_path / "broken.json"
    path.write_text('{\n  "name": "x",\n  "bounds": [0, 0, 1 1]\n}\n')
    with pytest.raises(ScenarioError) as info:
        load_scenario(str(path))
    msg = str(info.value)
    assert "broken.json" in msg and "invalid JSON at line 3, column" in msg


def test_load_reports_duplicate_keys(tmp_path):
    path = tmp_path / "dup.json"
    path.write_text('{"name": "a", "name": "b"}')
    with pytest.raises(ScenarioError, match="duplicate field 'name'"):
        load_scenario(str(path))


def test_load_prefixes_validation_errors_with_file_name(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(with_("goal", 10)))
    with pytest.raises(ScenarioError, match=r"^bad\.json: goal: expected a robot id"):
        load_scenario(path)


def test_load_unknown_name_lists_shipped():
    with pytest.raises(ScenarioError, match="no such file and no shipped scenario") as info:
        load_scenario("no_such_scenario")
    assert "fig8_doors" in str(info.value)


def test_load_from_path(tmp_path):
    path = tmp_path / "ok.json"
    path.write_text(json.dumps(valid()))
    assert load_scenario(str(path)) == parse_scenario(valid())


# --- shipped scenarios ------------------------------------------------------------------------------------

SHIPPED = [
    "fig11a_rotation_penalty",
    "fig11b_rotation_collision",
    "fig5_simple",
    "fig6_complex",
    "fig8_doors",
    "fig9_arena",
    "fig9b_wall_openings",
    "fig9c_slotted_block",
]


def test_shipped_list():
    assert shipped_scenarios() == SHIPPED


def _classes(world: World) -> dict[int, SafetyClass]:
    obj = world.scenario.obj
    out = {}
    for rid in world.robot_ids():
        d_min, _ = world.nearest_obstacle(rid)
        if d_min < obj.min_dim / 2:
            out[rid] = SafetyClass.U
        elif d_min < obj.max_dim / 2:
            out[rid] = SafetyClass.SM
        else:
            out[rid] = SafetyClass.S
    return out


def _non_u_reachable(world: World, source: int) -> set[int]:
    cls = _classes(world)
    nb = world.neighbors()
    seen, stack = {source}, [source]
    while stack:
        u = stack.pop()
        for v in nb[u]:
            if v not in seen and cls[v] != SafetyClass.U:
                seen.add(v)
                stack.append(v)
    return seen


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenario_loads_round_trips_and_has_a_path(name):
    s = load_scenario(name)
    assert s.name == name
    assert parse_scenario(copy.deepcopy(s.to_json())) == s
    world = World(s)
    cls = _classes(world)
    assert cls[s.goal] != SafetyClass.U and cls[s.start] != SafetyClass.U
    assert s.start in _non_u_reachable(world, s.goal)
    assert len(world.robot_ids()) == len(s.robots)


def test_fig8_has_door_events_and_stays_connected_with_upper_door_closed():
    s = load_scenario("fig8_doors")
    assert [type(e) for e in s.events] == [CloseDoor, OpenDoor]
    world = World(s)
    for event in s.events:
        event.apply(world)
        assert s.start in _non_u_reachable(world, s.goal)


# Fig. 9/10's second and third environments: per alpha, (SM robots on the path, robots on the path) as
# docs/scenario-format.md describes the three routes of each
FIG10_ROUTES = {
    "fig9b_wall_openings": {0.0: (3, 11), 2.0: (3, 11), 3.0: (2, 12), 4.0: (0, 16), 8.0: (0, 16)},
    "fig9c_slotted_block": {0.0: (7, 13), 1.0: (7, 13), 1.5: (3, 14), 2.0: (0, 16), 8.0: (0, 16)},
}


@pytest.mark.parametrize("name", sorted(FIG10_ROUTES))
def test_the_fig10_environments_take_three_routes_and_the_swept_box_fits_along_its_own(name):
    from dataclasses import replace

    from deploy.experiments.jobs import plan_once
    from sim_world.reference.swept import swept_reference_carry

    scn = load_scenario(name)
    assert scn.bounds == (0, 0, 2.6, 2.6) and len(scn.robots) <= 60 and scn.cost.metric is Metric.HOPS
    lengths = []
    for alpha, (sm, robots) in FIG10_ROUTES[name].items():
        result, _ = plan_once(replace(scn, cost=replace(scn.cost, alpha=alpha)))
        cls = {r["id"]: r["class"] for r in result["robots"]}
        assert (sum(cls[i] == "SM" for i in result["path"]), len(result["path"])) == (sm, robots), alpha
        lengths.append(result["path_length"])
    assert lengths == sorted(lengths)  # the safer the longer
    data = scn.to_json()
    data["cost"]["model"] = "swept"
    _, path, carry = swept_reference_carry(World(parse_scenario(data)))
    assert path and carry["collision_free"] is True and carry["min_clearance"] > 0.0


def test_load_by_file_name_of_shipped():
    assert load_scenario("fig8_doors.json") == load_scenario("fig8_doors")


def test_documented_example_parses():
    import re
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "scenario-format.md").read_text()
    example = re.search(r"```json\n(\{.*?\n\})\n```", doc, re.DOTALL)
    assert example is not None
    s = parse_scenario(json.loads(example.group(1)))
    assert len(s.robots) == 80 and len(s.events) == 5


# --- typed events ---------------------------------------------------------------------------------------


def test_event_json_round_trips_and_records_read_back():
    s = parse_scenario(valid())
    for event in s.events:
        assert event_from_json(event.to_json()) == event
        record = event.record(fired_round=3, reconverged_round=9, converged=True, path=[2, 0], path_cost=1.5)
        assert list(record) == [
            *event.to_json(),
            "fired_round",
            "reconverged_round",
            "converged",
            "path",
            "path_cost",
        ]
        assert event_from_record(record) == event
    added = AddRobots(((1, 2, 0),)).record(
        fired_round=3, reconverged_round=9, converged=True, path=[], path_cost=None, added_ids=[7]
    )
    assert list(added)[:3] == ["action", "robots", "fired_round"] and added["added_ids"] == [7]
    gone = RemoveRobots((4,)).record(
        fired_round=3, gone_round=5, reconverged_round=9, converged=True, path=[], path_cost=None
    )
    assert list(gone)[:4] == ["action", "ids", "fired_round", "gone_round"]
    assert event_from_record(gone) == RemoveRobots((4,))
    assert [e.ends_agents() for e in (RemoveRobots((4, 5)), RogueStop(3), Kill((1,)), Rogue(3, 1.0))] == [
        (4, 5),
        (3,),
        (1,),
        (),
    ]


def test_scenario_files_name_only_the_scenario_events():
    assert sorted(SCENARIO_EVENTS) == [
        "add_robots", "close_door", "object", "open_door", "remove_robots", "rogue", "rogue_stop", "set_loss",
    ]  # fmt: skip
    for inject_only in ({"action": "kill", "ids": [1]}, {"action": "set_delay", "ms": 20}):
        assert "events[1].action: expected one of" in error_of(with_("events.1", inject_only))
    seeded = {"action": "set_loss", "probability": 0.1, "seed": 3}
    assert "events[1].seed: unknown field" in error_of(with_("events.1", seeded))


def test_events_change_the_world_through_the_op_records():
    s = parse_scenario(valid())
    world = World(s)
    assert CloseDoor("d1").ops() == ({"op": "door", "name": "d1", "closed": True},)
    assert AddRobots(((8, 8, 0),)).ops() == ({"op": "add", "x": 8.0, "y": 8.0, "heading": 0.0},)
    assert RemoveRobots((1, 2)).ops() == ({"op": "remove", "id": 1}, {"op": "remove", "id": 2})
    assert SetLoss(0.1).ops() == () and Kill((1,)).ops() == () and SetDelay(5).ops() == ()
    CloseDoor("d1").apply(world)
    assert world.door_closed("d1")
    assert AddRobots(((8, 8, 0), (8, 9, 0))).apply(world) == [3, 4]
    RemoveRobots((1, 1_000)).apply(world)  # an id already gone is no error
    assert world.robot_ids() == [0, 2, 3, 4]
    with pytest.raises(OpError, match="no live robot with id 1"):
        apply_op(world, {"op": "remove", "id": 1})
    with pytest.raises(OpError, match="unknown operation"):
        apply_op(world, {"op": "explode"})
    assert [e.describe() for e in s.events] == [
        "close door d1", "message loss 0.1", "remove 1 robots", "add 1 robots", "open door d1",
    ]  # fmt: skip
    assert Kill((1, 2)).describe() == "kill 2 robots" and SetDelay(20).describe() == "extra delay 20 ms"


# --- the object and cost map forms, the mission payload --------------------------------------------------


def test_cost_and_object_have_one_map_form_in_scenario_mission_and_result():
    s = parse_scenario(valid())
    j = s.to_json()
    assert j["cost"] == cost_to_map(s.cost) == {"alpha": 2.0, "force": 1.0, "torque": 0.5, "metric": "hops"}
    assert j["object"] == object_to_map(s.obj) == {"length": 0.8, "width": 0.4}
    assert cost_from_map(j["cost"]) == s.cost and object_from_map(j["object"]) == s.obj
    assert decode_mission(encode_mission(s.mission)) == s.mission


# The payload as main wrote it before the map forms had one writer: the wire bytes must not move.
MISSION_PAYLOAD = bytes.fromhex(
    "84a17601a66f626a65637482a66c656e677468cb3fe999999999999aa57769647468cb3fd999999999999aa4636f737484"
    "a5616c706861cb4000000000000000a5666f726365cb3ff8000000000000a6746f72717565cb3fd0000000000000a66d65"
    "74726963a4686f7073a4676f616c07"
)


def test_mission_payload_bytes_are_unchanged():
    mission = Mission(
        ObjectSpec(0.8, 0.4), CostParams(alpha=2.0, force=1.5, torque=0.25, metric=Metric.HOPS), 7
    )
    assert encode_mission(mission) == MISSION_PAYLOAD
    assert decode_mission(MISSION_PAYLOAD) == mission


@pytest.mark.parametrize(
    ("mission", "expected"),
    [
        ({"object": {"length": 0.3, "width": 0.6}}, "mission: object: expected length >= width"),
        ({"cost": {"alpha": -1.0}}, "mission: cost.alpha: expected a number >= 0"),
        ({"cost": {"metric": "manhattan"}}, "mission: cost.metric: expected one of ['euclidean', 'hops']"),
        ({"cost": 3}, "mission: cost is not a map"),
        ({"goal": None}, "goal: not an integer"),
    ],
)
def test_bad_mission_payloads_are_message_errors(mission, expected):
    m = {"v": 1, "object": {"length": 0.8, "width": 0.4}, "cost": {}, "goal": 0, **mission}
    with pytest.raises(MessageError) as info:
        decode_mission(pack(m))
    assert str(info.value).startswith(expected)
