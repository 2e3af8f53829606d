"""The scans' resolution, checked on ground truth: a world they resolve has no admitted move that
touches an obstacle; one they do not is refused in one line (sim_world/resolution.py)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely.geometry import Point

from deploy.cli import main as cli
from sim_world.reference.swept import carry_tree
from sim_world.resolution import _cone_distances, refusal, scenario_unresolved, unresolved
from sim_world.scenario import load_scenario, parse_scenario, shipped_scenarios
from sim_world.sharp_worlds import sharp_world
from sim_world.world import World


def swept(data: dict[str, Any]) -> World:
    data = dict(data)
    data["cost"] = data.get("cost", {}) | {"model": "swept"}
    return World(parse_scenario(data))


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 10**6))
def test_on_every_world_the_scans_resolve_no_tree_move_touches_an_obstacle(seed: int) -> None:
    """Random rectangles, thin walls, wedges and sharp triangles, random beams and noise: an accepted
    world's every tree move, as the robots plan it from what they sensed, clears every obstacle on
    ground truth; a refused one is refused in one line that names a robot."""
    world = World(parse_scenario(sharp_world(seed, "swept")))
    line = refusal(world)
    if line is not None:
        assert "\n" not in line and "robot " in line and "--allow-unresolvable" in line
        return
    tree = carry_tree(world)
    assert tree.colliding == [], tree.colliding[:3]


WEDGE_TIP = (0.5 * math.cos(math.radians(5)), 0.5 * math.sin(math.radians(5)))


def wedge_data(beams: int) -> dict[str, Any]:
    """Robot 0 at the origin faces +x; a wedge with a 6 degree tip points at it from 0.5 m, halfway
    between two of its 36 beams (10 degrees apart): the beams pass either side of the tip."""
    tip, bearing, near, far = math.radians(6), math.radians(5), 0.5, 1.3
    half = far * math.tan(tip / 2)
    c, s = math.cos(bearing), math.sin(bearing)
    wedge = [
        (near * c, near * s),
        (far * c + half * s, far * s - half * c),
        (far * c - half * s, far * s + half * c),
    ]
    return {
        "name": "wedge",
        "bounds": [-2.0, -2.0, 3.0, 3.0],
        "obstacles": [[list(p) for p in wedge]],
        "object": {"length": 0.3, "width": 0.15},
        "comm_range": 1.0,
        "robots": [[0.0, 0.0, 0.0], [-0.8, 0.0, 0.0], [-1.5, 0.5, 0.0]],
        "goal": 2,
        "start": 0,
        "sensing": {"scan": {"beams": beams}},
    }


def test_a_wedge_tip_between_two_beams_is_refused_and_the_same_wedge_seen_by_more_beams_is_not() -> None:
    world = swept(wedge_data(36))
    bad = unresolved(world)
    assert [u.robot for u in bad] == [0]
    assert math.dist(bad[0].where, WEDGE_TIP) < 0.05  # at the tip
    line = refusal(world)
    assert line is not None and line.startswith("the swept model") and "robot 0's scan" in line
    assert refusal(swept(wedge_data(720))) is None
    # the paper model's plans rest on the exact obstacle distance, not on the scan: nothing to refuse
    assert refusal(World(parse_scenario(wedge_data(36)))) is None


def test_a_door_that_closes_is_judged_as_it_will_be() -> None:
    """The wedge as a door, open at the start and closed by an event: refused for the closed state."""
    data = wedge_data(36)
    data["doors"] = [{"name": "wedge", "polygon": data.pop("obstacles")[0], "closed": False}]
    world = swept(data)
    assert unresolved(world) == []
    data["events"] = [{"action": "close_door", "door": "wedge", "round": 5}]
    world = swept(data)
    assert [u.robot for u in scenario_unresolved(world)] == [0]
    assert not world.door_closed("wedge")  # judged on a copy: the world is left as it was


@pytest.mark.parametrize("name", shipped_scenarios())
def test_every_shipped_world_is_resolved_for_the_swept_model(name: str) -> None:
    assert scenario_unresolved(swept(load_scenario(name).to_json())) == []


@settings(max_examples=200, deadline=None)
@given(
    st.tuples(st.floats(-2, 2), st.floats(-2, 2)),
    st.tuples(st.floats(-2, 2), st.floats(-2, 2)),
    st.floats(0.01, 0.5),
)
def test_the_cone_distance_is_shapelys_distance_to_the_hull(
    p: tuple[float, float], y: tuple[float, float], b: float
) -> None:
    got = float(_cone_distances(np.array([p]), np.array([y]), b)[0, 0])
    hull = shapely.convex_hull(shapely.union(Point(0, 0).buffer(b, quad_segs=256), Point(y)))
    want = hull.distance(Point(p))
    # the buffered disk is a polygon inside the circle: at most b (1 - cos(pi / 1024)) closer
    assert want - 1e-5 * b - 1e-9 <= got <= want + 1e-9


def test_the_scans_noise_is_truncated_at_three_sigma() -> None:
    data = load_scenario("fig8_doors").to_json()
    data["sensing"] = {"scan": {"noise": 0.05, "seed": 3}}
    world = swept(data)
    true, noisy = world.true_scans(), world.sensed_scans()
    scan = world.scan
    assert scan is not None
    err = np.array([np.subtract(noisy[i], true[i]) for i in true])
    hit = np.array([np.less(true[i], scan.max_range) for i in true])
    assert np.abs(err[hit]).max() <= 3 * 0.05 + 1e-12
    assert np.abs(err[hit]).max() > 2.5 * 0.05  # the tails are there, cut at 3 sigma


def _wedge_scenario(tmp_path: Path) -> Path:
    data = wedge_data(36)
    data["cost"] = {"model": "swept"}
    path = tmp_path / "wedge.json"
    path.write_text(json.dumps(data))
    return path


def test_run_refuses_an_unresolved_world_in_one_line_and_runs_it_with_allow(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scenario = _wedge_scenario(tmp_path)
    assert refusal(World(parse_scenario(json.loads(scenario.read_text())))) is not None
    out = tmp_path / "out"
    assert cli(["run", str(scenario), "--transport", "memory", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("swarmpath: error: the swept model") and "robot " in err[0]
    assert not (out / "result.json").exists()
    assert (
        cli(["run", str(scenario), "--transport", "memory", "--out", str(out), "--allow-unresolvable"]) == 0
    )
    assert "swarmpath: WARNING: the swept model" in capsys.readouterr().err
    assert (out / "result.json").exists()
