"""Fig. 8 before and after: the door world's path before and after a door closes, with the carried box.

`python -m deploy.experiments.before_after OUT.png [SCENARIO]` (default fig8_doors) plans in memory,
fires the scenario's first door event and lets the same swarm settle again (the self-stabilisation the
paper's Fig. 8 shows), and draws both paths with the object's footprints on ground truth
(sim_world/carry.py), red where the box touches an obstacle: the paper model in the top row, the swept
model (cost.model "swept") below.
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import numpy.typing as npt
from matplotlib.axes import Axes
from matplotlib.lines import Line2D
from matplotlib.patches import Polygon

from deploy.experiments.sweep_plot import (
    CLASS_COLOUR,
    PSI_COLOUR,
    draw_world,
    robot_handles,
    save_with_legend,
)
from deploy.launch.memory.lockstep import run_memory
from sim_world.carry import clearances, footprints, obstacles
from sim_world.events import DoorEvent
from sim_world.plot import HIT_COLOUR, OBJECT_COLOUR
from sim_world.scenario import Scenario, load_scenario
from sim_world.world import World

FOOTPRINT_EVERY = 0.06  # [m] of path between drawn footprints, and every collision


@dataclass(frozen=True)
class Panel:
    """One planned path in one state of the doors, ready to draw."""

    title: str
    scenario: Scenario  # with the doors as they are in this panel
    robots: dict[int, tuple[float, float, str]]  # id: x, y, class
    path: list[int]  # robot ids, start to goal
    poses: npt.NDArray[np.float64]  # the carried object's poses (x, y, theta)


def _door_event(scenario: Scenario) -> DoorEvent:
    for event in scenario.events:
        if isinstance(event, DoorEvent):
            return event
    raise ValueError(f"{scenario.name} has no door event to show a before and after of")


def _with_door(scenario: Scenario, name: str, closed: bool) -> Scenario:
    doors = tuple(replace(d, closed=closed) if d.name == name else d for d in scenario.doors)
    return replace(scenario, doors=doors, events=())


def _summary(path: Sequence[int], poses: npt.NDArray[np.float64], world: World) -> str:
    if not path:
        return "no path"
    pts = [world.pose(i)[:2] for i in path]
    length = sum(math.dist(a, b) for a, b in itertools.pairwise(pts))
    clear = clearances(poses, world.scenario.obj, world.obstacle_geometry(), world.bounds)
    fit = "collision-free" if bool(np.all(clear > 0.0)) else "the box collides"
    return f"{len(path)} robots, {length:.2f} m, {fit} (min clearance {float(clear.min()):.3f} m)"


def _closed(scenario: Scenario, name: str) -> bool:
    return next(d.closed for d in scenario.doors if d.name == name)


def panels(scenario: Scenario, model: str) -> list[Panel]:
    """The swarm's path in `model` before the scenario's first door event and after it settled again."""
    scenario = scenario.with_model(model)
    event = _door_event(scenario)
    out = []
    for when, events in (("before", ()), ("after", (event,))):
        world = World(replace(scenario, events=()))
        result = run_memory(world, scenario.mission, events=events).result(world)
        closed = event.closed if events else _closed(scenario, event.door)
        robots = {r["id"]: (r["x"], r["y"], r["class"] or "U") for r in result["robots"]}
        poses = np.asarray(result["carry"]["poses"], dtype=float).reshape(-1, 3)
        doors = f"{event.door} door {'closed' if closed else 'open'}"
        if events:
            record = result["events"][0]
            doors += (
                f" in round {record['fired_round']}, settled again by round {record['reconverged_round']}"
            )
        title = f"{model} model, {when}: {doors}\n{_summary(result['path'], poses, world)}"
        out.append(Panel(title, _with_door(scenario, event.door, closed), robots, result["path"], poses))
    return out


def _draw_panel(ax: Axes, panel: Panel) -> None:
    scn = panel.scenario
    draw_world(ax, scn, open_doors=True)
    size = 14.0 * 100 / max(len(panel.robots), 1) ** 0.5
    for cls in ("U", "SM", "S"):
        pts = np.array([(x, y) for x, y, k in panel.robots.values() if k == cls]).reshape(-1, 2)
        ax.scatter(pts[:, 0], pts[:, 1], s=size, c=CLASS_COLOUR[cls], edgecolors="black", lw=0.3, zorder=3)
    if panel.path:
        xy = np.array([panel.robots[i][:2] for i in panel.path])
        ax.plot(xy[:, 0], xy[:, 1], color=PSI_COLOUR, lw=2.0, zorder=5)
        for rid, colour in ((panel.path[0], "red"), (panel.path[-1], PSI_COLOUR)):
            x, y, _ = panel.robots[rid]
            ax.scatter([x], [y], s=3 * size, c=colour, edgecolors="black", zorder=6)
    poses = panel.poses
    if len(poses):
        geometry = obstacles(scn, {})
        hit = clearances(poses, scn.obj, geometry, scn.bounds) <= 0.0
        travelled = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(poses[:, :2], axis=0).T))])
        show = np.diff(np.floor(travelled / FOOTPRINT_EVERY), prepend=-1.0) > 0
        show[-1] = True
        show |= hit
        for corners, bad in zip(footprints(poses[show], scn.obj), hit[show], strict=True):
            ax.add_patch(
                Polygon(corners, closed=True, fill=False, lw=0.8 if bad else 0.5, zorder=7 if bad else 4,
                        ec=HIT_COLOUR if bad else OBJECT_COLOUR, alpha=0.9 if bad else 0.7)
            )  # fmt: skip
    ax.set_title(panel.title, fontsize=9)


def draw_before_after(panels: Sequence[Panel], out: Path) -> Path:
    """Two panels per row (before, after), a row per model."""
    rows = math.ceil(len(panels) / 2)
    scn = panels[0].scenario
    aspect = (scn.bounds[3] - scn.bounds[1]) / (scn.bounds[2] - scn.bounds[0])
    fig, axes = plt.subplots(rows, 2, figsize=(11.0, rows * (5.5 * aspect + 0.9) + 0.5), squeeze=False)
    for ax, panel in zip(axes.flat, panels, strict=False):
        _draw_panel(ax, panel)
    handles = [
        *robot_handles(),
        Line2D([], [], color=PSI_COLOUR, lw=2.0, label="planned path (start red, goal blue)"),
        Line2D([], [], marker="s", ls="", mfc="none", mec=OBJECT_COLOUR, label="the box's footprints"),
        Line2D([], [], marker="s", ls="", mfc="none", mec=HIT_COLOUR, label="footprints that collide"),
        Line2D([], [], color="#8b4513", lw=4, label="closed door (dashed: open)"),
    ]
    return save_with_legend(fig, handles, out, fontsize=8, dpi=120)


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m deploy.experiments.before_after", description=__doc__.split("\n")[0]
    )
    p.add_argument("out", type=Path, help="the PNG to write")
    p.add_argument("scenario", nargs="?", default="fig8_doors", help="a scenario with a door event")
    args = p.parse_args(argv)
    scenario = load_scenario(args.scenario)
    drawn = panels(scenario, "paper") + panels(scenario, "swept")
    for panel in drawn:
        print(panel.title.replace("\n", ": "))
    print(f"wrote {draw_before_after(drawn, args.out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
