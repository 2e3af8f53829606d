"""network.png in the style of the paper's Fig. 5/6 and transport.gif (the object moving along the path),
drawn from a recorded result and its scenario."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np

matplotlib.use("Agg")  # no screen on robots' computers or CI
import matplotlib.pyplot as plt
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Polygon, Rectangle
from PIL import Image, ImageColor, ImageDraw

from sim_world.carry import clearances, footprints, obstacles
from sim_world.modes import SHARED_FILE
from sim_world.result import write_atomically
from sim_world.scenario import Scenario

CLASS_COLOUR = {"S": "#2ca02c", "SM": "#9a9a9a", "U": "white"}
OBJECT_COLOUR, HIT_COLOUR = "#ff7f0e", "red"
FOOTPRINTS = 30  # about this many footprints along a path in network.png
FRAMES = 60  # at most this many frames in transport.gif
_STILL_COLOURS = 61  # palette entries for the still scene; three more for the object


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
    # A sparse swarm (a few robots along corridors) would get huge markers from the area alone: the
    # distance between neighbours bounds them too (worked out for small swarms only, where it matters).
    spacing = math.sqrt(width * height / max(len(robots), 1))
    xy = np.array([(r["x"], r["y"]) for r in robots.values()], dtype=float).reshape(-1, 2)
    if 1 < len(xy) <= 1000:
        gaps = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
        np.fill_diagonal(gaps, np.inf)
        spacing = min(spacing, 1.2 * float(np.median(gaps.min(axis=1))))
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
    poses, hit = _carried(result, scenario)
    if len(poses):
        every = max(1, len(poses) // FOOTPRINTS)
        # colliding poses drawn three times as densely as the rest, so that no collision goes unseen
        show = np.zeros(len(poses), dtype=bool)
        show[::every] = show[-1] = True
        show |= hit & (np.arange(len(poses)) % max(1, every // 3) == 0)
        show[np.flatnonzero(hit & ~np.roll(hit, 1))] = True  # where each run of collisions begins
        for corners, bad in zip(footprints(poses[show], scenario.obj), hit[show]):
            ax.add_patch(
                Polygon(corners, closed=True, fill=False, lw=0.8 if bad else 0.5, zorder=7 if bad else 4,
                        ec=HIT_COLOUR if bad else OBJECT_COLOUR, alpha=0.9 if bad else 0.7)
            )  # fmt: skip
    for rid, colour in ((result.get("start"), "red"), (result.get("goal"), "#1f5fd6")):
        if rid in robots:
            ax.add_patch(
                Circle((robots[rid]["x"], robots[rid]["y"]), 1.5 * radius, fc=colour, ec="black", zorder=6)
            )
    params = result.get("cost_params", {})
    carry = result.get("carry") or {}
    ax.set_title(
        title
        or f"{result['scenario']}{_model_note(result, '   model=')}   alpha={params.get('alpha')}   "
        f"psi={result['psi']:.3f}   gamma={result['path_gamma']:.2f}   rounds={result['rounds']}"
        + ("" if path else "   (no path)")
        + ("   object collides" if carry.get("poses") and not carry.get("collision_free") else ""),
        fontsize=10,
    )
    _frame(ax, scenario)
    handles = [
        Line2D([], [], marker="o", ls="", mfc=CLASS_COLOUR["S"], mec="black", label="S"),
        Line2D([], [], marker="o", ls="", mfc=CLASS_COLOUR["SM"], mec="black", label="SM (red: theta_d)"),
        Line2D([], [], marker="o", ls="", mfc="white", mec="black", label="U"),
        Line2D([], [], marker="o", ls="", mfc="red", mec="black", ms=9, label="start"),
        Line2D([], [], marker="o", ls="", mfc="#1f5fd6", mec="black", ms=9, label="goal"),
        Line2D([], [], color="#1f5fd6", lw=2.5, label="planned path"),
        Line2D([], [], marker="s", ls="", mfc="none", mec=OBJECT_COLOUR, label="object (red: collides)"),
    ]
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    fig.tight_layout()
    try:
        return write_atomically(out, lambda f: fig.savefig(f, format="png", dpi=130), SHARED_FILE)
    finally:
        plt.close(fig)


def _model_note(result: dict[str, Any], prefix: str) -> str:
    """prefix + the cost model of a run that is not the paper's (whose pictures stay as they were)."""
    model = result.get("cost_params", {}).get("model", "paper")
    return "" if model == "paper" else f"{prefix}{model}"


def _frame(ax: Axes, scenario: Scenario) -> None:
    xmin, ymin, xmax, ymax = scenario.bounds
    width, height = xmax - xmin, ymax - ymin
    ax.set_xlim(xmin - 0.02 * width, xmax + 0.02 * width)
    ax.set_ylim(ymin - 0.02 * height, ymax + 0.02 * height)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def _carried(result: dict[str, Any], scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """The result's object poses (rows x, y, theta) and which of them collide, checked again against
    the scenario's obstacles with the doors as the result has them."""
    poses = np.asarray((result.get("carry") or {}).get("poses") or [], dtype=float).reshape(-1, 3)
    geometry = obstacles(scenario, result.get("doors", {}))
    return poses, clearances(poses, scenario.obj, geometry, scenario.bounds) <= 0.0


def draw_transport(result: dict[str, Any], scenario: Scenario, out: Path) -> Path | None:
    """transport.gif: the object moving along the result's path, red where it collides; None (and no
    file) without a path.

    matplotlib draws the still scene once; each frame is that picture with the object's footprint
    drawn on by Pillow, which also writes the GIF: redrawing the whole figure per frame (matplotlib's
    animation writers) costs a run many times what network.png does.
    """
    poses, hit = _carried(result, scenario)
    if len(poses) == 0:
        return None
    xmin, ymin, xmax, ymax = scenario.bounds
    fig, ax = plt.subplots(figsize=(6.0, max(2.5, 6.0 * (ymax - ymin) / (xmax - xmin))), dpi=70)
    try:
        ax.add_patch(Rectangle((xmin, ymin), xmax - xmin, ymax - ymin, fill=False, lw=2, ec="black"))
        closed = result.get("doors", {})
        for poly in [
            *scenario.obstacles,
            *(d.polygon for d in scenario.doors if closed.get(d.name, d.closed)),
        ]:
            ax.add_patch(Polygon(poly, closed=True, fc="black", ec="black"))
        robots = {r["id"]: r for r in result["robots"]}
        path = [robots[i] for i in result.get("path") or [] if i in robots]
        ax.plot(
            [r["x"] for r in robots.values()], [r["y"] for r in robots.values()], ".", color="#bbbbbb", ms=2
        )
        ax.plot([r["x"] for r in path], [r["y"] for r in path], color="#1f5fd6", lw=1.5)
        ax.set_title(
            f"{result['scenario']}: the object along the path{_model_note(result, ', model ')}", fontsize=9
        )
        _frame(ax, scenario)
        canvas = fig.canvas
        assert isinstance(canvas, FigureCanvasAgg)  # matplotlib.use("Agg") above
        canvas.draw()  # type: ignore[no-untyped-call]  # the Agg canvas is not annotated
        still = Image.fromarray(np.asarray(canvas.buffer_rgba())).convert("RGB")  # type: ignore[no-untyped-call]
        # data coordinates to pixels, whose y axis points down
        px = ax.transData.transform(footprints(poses, scenario.obj).reshape(-1, 2)).reshape(-1, 4, 2)
        px[..., 1] = still.height - px[..., 1]
    finally:
        plt.close(fig)
    # One palette for every frame, the still's colours plus the object's, so that no frame needs
    # quantizing again (that is most of the time of writing a GIF).
    scene = still.quantize(colors=_STILL_COLOURS)
    palette = (scene.getpalette() or [])[: 3 * _STILL_COLOURS]
    for rgb in (OBJECT_COLOUR, HIT_COLOUR, "black"):
        palette += list(ImageColor.getrgb(rgb)[:3])
    scene.putpalette(palette)
    fill, hit_fill, ink = _STILL_COLOURS, _STILL_COLOURS + 1, _STILL_COLOURS + 2
    frames = []
    for k in np.unique(np.linspace(0, len(poses) - 1, min(FRAMES, len(poses))).round().astype(int)).tolist():
        image = scene.copy()
        draw = ImageDraw.Draw(image)
        draw.polygon([tuple(c) for c in px[k].tolist()], fill=hit_fill if hit[k] else fill, outline=ink)
        draw.text((6, 4), f"pose {k + 1} of {len(poses)}" + ("  collides" if hit[k] else ""), fill=ink)
        frames.append(image)
    return write_atomically(
        out,
        lambda f: frames[0].save(
            f, format="GIF", save_all=True, append_images=frames[1:], duration=80, loop=0
        ),
        SHARED_FILE,
    )
