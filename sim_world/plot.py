"""network.png in the style of the paper's Fig. 5/6, drawn from a recorded result and its scenario."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # no screen on robots' computers or CI
import matplotlib.pyplot as plt
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Polygon, Rectangle

from sim_world.result import write_atomically
from sim_world.scenario import Scenario

CLASS_COLOUR = {"S": "#2ca02c", "SM": "#9a9a9a", "U": "white"}


def draw_network(result: dict[str, Any], scenario: Scenario, out: Path, title: str | None = None) -> Path:
    xmin, ymin, xmax, ymax = scenario.bounds
    width = xmax - xmin
    height = ymax - ymin
    fig_w = 9.0
    fig, ax = plt.subplots(figsize=(fig_w, max(3.0, fig_w * height / width) + 0.6))
    ax.add_patch(Rectangle((xmin, ymin), width, height, fill=False, lw=3, ec="black"))
    for poly in scenario.obstacles:
        ax.add_patch(Polygon(poly, closed=True, fc="black", ec="black"))
    closed = result.get("doors", {})
    for door in scenario.doors:
        if closed.get(door.name, door.closed):
            ax.add_patch(Polygon(door.polygon, closed=True, fc="#8b4513", ec="#8b4513", hatch="//"))
        else:
            ax.add_patch(Polygon(door.polygon, closed=True, fill=False, ec="#8b4513", ls="--", lw=1))
        cx = sum(p[0] for p in door.polygon) / len(door.polygon)
        cy = sum(p[1] for p in door.polygon) / len(door.polygon)
        ax.annotate(door.name, (cx, cy), fontsize=7, color="#8b4513", ha="center", va="center")

    robots = {r["id"]: r for r in result["robots"]}
    # Robot markers scale with the spacing of the swarm so dense and sparse worlds both read well.
    spacing = math.sqrt(width * height / max(len(robots), 1))
    radius = 0.18 * spacing
    tick = 0.45 * spacing
    for r in robots.values():  # the tree, faint
        nh = r["next_hop"]
        if nh is not None and nh in robots:
            ax.plot([r["x"], robots[nh]["x"]], [r["y"], robots[nh]["y"]], color="#c6dbef", lw=0.6, zorder=1)
    for r in robots.values():
        colour = CLASS_COLOUR.get(r["class"] or "U", "white")
        ax.add_patch(Circle((r["x"], r["y"]), radius, fc=colour, ec="black", lw=0.4, zorder=3))
        if r["class"] == "SM" and r["theta_d"] is not None:
            dx, dy = tick * math.cos(r["theta_d"]) / 2, tick * math.sin(r["theta_d"]) / 2
            ax.plot([r["x"] - dx, r["x"] + dx], [r["y"] - dy, r["y"] + dy], color="red", lw=0.9, zorder=4)
    path = result.get("path") or []
    if path:
        ax.plot(
            [robots[i]["x"] for i in path], [robots[i]["y"] for i in path], color="#1f5fd6", lw=2.5, zorder=5
        )
    for rid, colour in ((result.get("start"), "red"), (result.get("goal"), "#1f5fd6")):
        if rid in robots:
            ax.add_patch(
                Circle((robots[rid]["x"], robots[rid]["y"]), 2.2 * radius, fc=colour, ec="black", zorder=6)
            )
    params = result.get("cost_params", {})
    ax.set_title(
        title
        or f"{result['scenario']}   alpha={params.get('alpha')}   "
        f"psi={result['psi']:.3f}   gamma={result['path_gamma']:.2f}   rounds={result['rounds']}"
        + ("" if path else "   (no path)"),
        fontsize=10,
    )
    ax.set_xlim(xmin - 0.02 * width, xmax + 0.02 * width)
    ax.set_ylim(ymin - 0.02 * height, ymax + 0.02 * height)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    handles = [
        Line2D([], [], marker="o", ls="", mfc=CLASS_COLOUR["S"], mec="black", label="S"),
        Line2D([], [], marker="o", ls="", mfc=CLASS_COLOUR["SM"], mec="black", label="SM (red: theta_d)"),
        Line2D([], [], marker="o", ls="", mfc="white", mec="black", label="U"),
        Line2D([], [], marker="o", ls="", mfc="red", mec="black", ms=9, label="start"),
        Line2D([], [], marker="o", ls="", mfc="#1f5fd6", mec="black", ms=9, label="goal"),
        Line2D([], [], color="#1f5fd6", lw=2.5, label="planned path"),
    ]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    fig.tight_layout()
    try:
        return write_atomically(out, lambda f: fig.savefig(f, format="png", dpi=130))
    finally:
        plt.close(fig)
