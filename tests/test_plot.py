"""network.png stays a few artists however big the swarm (one per robot took minutes at 100,000), and a
world too big to show its object at scale gets a zoomed view."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import pytest
from matplotlib.figure import Figure

from sim_world.carry import keyframes_to_poses
from sim_world.generated_worlds import generated_scenario
from sim_world.plot import draw_network
from sim_world.reference.columns.paper import plan_columns
from sim_world.reference.paper import paper_keyframes
from sim_world.result import follow_path
from sim_world.scenario import parse_scenario
from sim_world.world import World


def _result(n: int) -> tuple[dict[str, Any], World]:
    """A result.json of the reference tree of a generated world (what a converged run writes)."""
    world = World(parse_scenario(generated_scenario(n, seed=2)))
    scn = world.scenario
    ref = plan_columns(world, scn.obj, scn.cost, scn.goal)
    poses = world.poses()
    start = next(i for i, r in sorted(ref.robots.items()) if r.cost and r.cost > 3.0)
    robots = [
        {"id": i, "x": poses[i][0], "y": poses[i][1], "class": r.cls.value, "theta_d": r.theta_d,
         "next_hop": r.next_hop}
        for i, r in ref.robots.items()
    ]  # fmt: skip
    path = follow_path({i: r.next_hop for i, r in ref.robots.items()}, start, scn.goal)
    carry = keyframes_to_poses(paper_keyframes(world, path)).tolist()
    result = {
        "scenario": scn.name, "robots": robots, "path": path, "start": start, "goal": scn.goal,
        "psi": 1.0, "path_gamma": 2.0, "rounds": 9, "cost_params": {"alpha": 1.0},
        "carry": {"poses": carry, "collision_free": True}, "doors": {},
    }  # fmt: skip
    return result, world


def _drawn(result: dict[str, Any], world: World, out: Path, monkeypatch: pytest.MonkeyPatch) -> Figure:
    figures: list[Figure] = []
    monkeypatch.setattr(plt, "close", figures.append)  # keep the figure draw_network is done with
    draw_network(result, world.scenario, out)
    monkeypatch.undo()
    (fig,) = figures
    plt.close(fig)
    assert out.stat().st_size > 10_000
    return fig


def test_the_picture_has_as_many_artists_for_3000_robots_as_for_300(tmp_path, monkeypatch):
    worlds = [_result(300), _result(3000)]
    small, big = (_drawn(r, w, tmp_path / f"{k}.png", monkeypatch) for k, (r, w) in enumerate(worlds))
    count = [len(f.axes[0].get_children()) - len(f.axes[0].patches) for f in (small, big)]
    assert count[0] == count[1]
    for fig in (small, big):  # the arena, start, goal; the obstacles, however many, are one collection
        assert len(fig.axes[0].patches) == 1 + 2
    assert len(small.axes) == len(big.axes) == 1  # both show the object at scale


def test_a_world_too_big_for_its_object_gets_a_zoomed_view(tmp_path, monkeypatch):
    fig = _drawn(*_result(10_000), tmp_path / "huge.png", monkeypatch)
    (zoom,) = fig.axes[0].child_axes
    assert zoom.get_title() == "zoomed (red frame)"
    assert zoom.collections  # the robots near the object, and its footprints
