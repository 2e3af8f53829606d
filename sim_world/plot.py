"""network.png in the style of the paper's Fig. 5/6 and transport.gif (the object moving along the path),
drawn from a recorded result and its scenario."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np

matplotlib.use("Agg")  # no screen on robots' computers or CI
import matplotlib.pyplot as plt
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection, PolyCollection
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Polygon, Rectangle
from PIL import Image, ImageColor, ImageDraw

from agent.core.types import ObjectSpec
from sim_world.carry import collides, footprints, obstacles
from sim_world.modes import SHARED_FILE
from sim_world.result import write_atomically
from sim_world.scenario import Scenario

CLASS_COLOUR = {"S": "#2ca02c", "SM": "#9a9a9a", "U": "white"}
OBJECT_COLOUR, HIT_COLOUR = "#ff7f0e", "red"
FOOTPRINTS = 30  # about this many footprints along a path in network.png
DPI = 130  # network.png's
DENSE_PX = 4.0  # a robot's marker narrower than this [px] is drawn without its outline, which would hide it
ENDS_PX = 4.0  # the start's and the goal's markers are at least this wide [px]
READABLE_PX = 12.0  # an object shorter than this [px] at the world's scale gets a zoomed view beside it
ZOOM_LENGTHS = 8  # the zoomed view's side, in object lengths
ZOOM_SIZE = 0.42  # and its size, a fraction of the world's view
FRAMES = 60  # at most this many frames in transport.gif
EXECUTED_COLOUR = "#2ca02c"  # the object's centre as it was carried
_STILL_COLOURS = 61  # palette entries for the still scene; three more for the object


def draw_network(result: dict[str, Any], scenario: Scenario, out: Path, title: str | None = None) -> Path:
    xmin, ymin, xmax, ymax = scenario.bounds
    width = xmax - xmin
    height = ymax - ymin
    fig_w = 9.0
    fig, ax = plt.subplots(figsize=(fig_w, max(3.0, fig_w * height / width) + 0.6))
    scene = _Scene.of(result, scenario, _pixels_per_metre(fig, ax, scenario))
    path = result.get("path") or []
    window = scene.window()
    if window is not None:  # the object is too small to read at the world's scale: a zoomed view too
        zoom = ax.inset_axes((1.04, 0.0, ZOOM_SIZE, ZOOM_SIZE))
        scene.draw(zoom, scenario, result, window)
        x0, y0, x1, y1 = window
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, lw=1.0, ec="#d62728", zorder=8))
        zoom.set_title("zoomed (red frame)", fontsize=8)
    scene.draw(ax, scenario, result, None)
    executed = _executed(result)
    if len(executed):
        ax.plot(executed[:, 0], executed[:, 1], color=EXECUTED_COLOUR, lw=1.5, ls="--", zorder=9)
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
    ] + (
        [Line2D([], [], color=EXECUTED_COLOUR, lw=1.5, ls="--", label="carried (executed)")]
        if len(executed)
        else []
    )
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    fig.tight_layout()
    try:
        return write_atomically(out, lambda f: fig.savefig(f, format="png", dpi=DPI), SHARED_FILE)
    finally:
        plt.close(fig)


def _pixels_per_metre(fig: Figure, ax: Axes, scenario: Scenario) -> float:
    """About how many pixels of network.png a metre of the world takes (before the layout's tightening,
    which only widens the axes)."""
    xmin, ymin, xmax, ymax = scenario.bounds
    box = ax.get_position()
    w_px, h_px = fig.get_figwidth() * box.width * DPI, fig.get_figheight() * box.height * DPI
    return min(w_px / (1.04 * (xmax - xmin)), h_px / (1.04 * (ymax - ymin)))


@dataclass
class _Scene:
    """The robots, tree, path and footprints of a result as arrays, drawn in a few collections each
    (one artist per robot is what made a big swarm's picture take minutes)."""

    xy: np.ndarray  # rows x, y of the robots
    colour: np.ndarray  # their class colours, rows RGBA
    tree: np.ndarray  # (k, 2, 2) segments robot -> next hop
    ticks: np.ndarray  # (k, 2, 2) theta_d of the SM robots, centred on them
    path: np.ndarray  # rows x, y from start to goal
    ends: list[tuple[float, float, str]]  # start and goal: x, y, colour
    poses: np.ndarray  # the object's poses along the path (x, y, theta)
    hit: np.ndarray  # which of them collide
    radius: float  # [m] a robot's marker
    dense: bool  # markers too small for an outline
    px_per_m: float
    obj: ObjectSpec

    @classmethod
    def of(cls, result: dict[str, Any], scenario: Scenario, px_per_m: float) -> _Scene:
        xmin, ymin, xmax, ymax = scenario.bounds
        robots = result["robots"]
        index = {r["id"]: k for k, r in enumerate(robots)}
        xy = np.array([(r["x"], r["y"]) for r in robots], dtype=float).reshape(-1, 2)
        # Robot markers scale with the spacing of the swarm so dense and sparse worlds both read well.
        # A sparse swarm (a few robots along corridors) would get huge markers from the area alone: the
        # distance between neighbours bounds them too (worked out for small swarms only, where it matters).
        spacing = math.sqrt((xmax - xmin) * (ymax - ymin) / max(len(robots), 1))
        if 1 < len(xy) <= 1000:
            gaps = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
            np.fill_diagonal(gaps, np.inf)
            spacing = min(spacing, 1.2 * float(np.median(gaps.min(axis=1))))
        hops = [(k, index[r["next_hop"]]) for k, r in enumerate(robots) if r["next_hop"] in index]
        pairs = np.array(hops, dtype=np.int64).reshape(-1, 2)
        sm = [
            (k, r["theta_d"]) for k, r in enumerate(robots) if r["class"] == "SM" and r["theta_d"] is not None
        ]
        at = np.array([k for k, _ in sm], dtype=np.int64)
        half = 0.45 * spacing / 2 * np.array([(math.cos(t), math.sin(t)) for _, t in sm]).reshape(-1, 2)
        poses, hit = _carried(result, scenario)
        radius = 0.18 * spacing
        return cls(
            xy=xy,
            colour=np.array([to_rgba(CLASS_COLOUR.get(r["class"] or "U", "white")) for r in robots]).reshape(
                -1, 4
            ),
            tree=np.stack([xy[pairs[:, 0]], xy[pairs[:, 1]]], axis=1),
            ticks=np.stack([xy[at] - half, xy[at] + half], axis=1),
            path=np.array([xy[index[i]] for i in result.get("path") or []], dtype=float).reshape(-1, 2),
            ends=[
                (float(xy[index[rid], 0]), float(xy[index[rid], 1]), colour)
                for rid, colour in ((result.get("start"), "red"), (result.get("goal"), "#1f5fd6"))
                if rid in index
            ],
            poses=poses,
            hit=hit,
            radius=radius,
            dense=2 * radius * px_per_m < DENSE_PX,
            px_per_m=px_per_m,
            obj=scenario.obj,
        )

    def window(self) -> tuple[float, float, float, float] | None:
        """The world's square that the zoomed view shows (about the first collision, else the start),
        None when the object reads well at the world's scale."""
        if len(self.poses) == 0 or self.obj.length * self.px_per_m >= READABLE_PX:
            return None
        x, y = self.poses[int(np.argmax(self.hit)) if self.hit.any() else 0, :2]
        half = ZOOM_LENGTHS * self.obj.length / 2
        return (float(x - half), float(y - half), float(x + half), float(y + half))

    def draw(
        self,
        ax: Axes,
        scenario: Scenario,
        result: dict[str, Any],
        window: tuple[float, float, float, float] | None,
    ) -> None:
        """The scene on ax: the whole world, or only what lies in window (as drawn at its own scale)."""
        _obstacles(ax, scenario, result)
        dense = self.dense and window is None
        near = np.ones(len(self.xy), dtype=bool)
        if window is not None:
            x0, y0, x1, y1 = window
            pad = 0.1 * (x1 - x0)
            near = (
                (self.xy[:, 0] > x0 - pad) & (self.xy[:, 0] < x1 + pad)
                & (self.xy[:, 1] > y0 - pad) & (self.xy[:, 1] < y1 + pad)
            )  # fmt: skip
        ax.add_line(
            _segments(_inside(self.tree, window), color="#9ecae1" if dense else "#c6dbef", lw=0.6, zorder=1)
        )
        # at least a pixel wide: a swarm of 100,000 robots stays visible
        radius = max(self.radius, 0.6 / self.px_per_m) if dense else self.radius
        ax.add_collection(
            EllipseCollection(
                2 * radius, 2 * radius, 0.0, units="xy", offsets=self.xy[near],
                offset_transform=ax.transData, facecolors=self.colour[near], edgecolors="black",
                linewidths=0.0 if dense else 0.4, zorder=3, rasterized=dense,
            )
        )  # fmt: skip
        ax.add_line(_segments(_inside(self.ticks, window), color="red", lw=0.9, zorder=4))
        if len(self.path):
            ax.plot(
                self.path[:, 0], self.path[:, 1], color="#1f5fd6", lw=2.5 if window is None else 1.5, zorder=5
            )
        self._footprints(ax, window)
        ends = max(1.5 * self.radius, ENDS_PX / self.px_per_m) if window is None else 1.5 * self.radius
        for x, y, colour_ in self.ends:
            ax.add_patch(Circle((x, y), ends, fc=colour_, ec="black", zorder=6))
        if window is not None:
            ax.set_xlim(window[0], window[2])
            ax.set_ylim(window[1], window[3])
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])

    def _footprints(self, ax: Axes, window: tuple[float, float, float, float] | None) -> None:
        poses, hit = self.poses, self.hit
        if window is not None:
            x0, y0, x1, y1 = window
            keep = (poses[:, 0] > x0) & (poses[:, 0] < x1) & (poses[:, 1] > y0) & (poses[:, 1] < y1)
            poses, hit = poses[keep], hit[keep]
        if len(poses) == 0:
            return
        # about FOOTPRINTS along the whole path, or as densely along the zoomed part as the small
        # worlds' pictures draw them
        count = FOOTPRINTS if window is None else 3 * ZOOM_LENGTHS // 2
        every = max(1, len(poses) // count)
        # colliding poses drawn three times as densely as the rest, so that no collision goes unseen
        show = np.zeros(len(poses), dtype=bool)
        show[::every] = show[-1] = True
        show |= hit & (np.arange(len(poses)) % max(1, every // 3) == 0)
        show[np.flatnonzero(hit & ~np.roll(hit, 1))] = True  # where each run of collisions begins
        corners = footprints(poses[show], self.obj)
        bad = hit[show]
        for part, lw, z, colour, alpha in (
            (~bad, 0.5, 4, OBJECT_COLOUR, 0.7),
            (bad, 0.8, 7, HIT_COLOUR, 0.9),
        ):
            if part.any():
                ax.add_collection(
                    PolyCollection(
                        list(corners[part]), closed=True, facecolors="none", edgecolors=colour,
                        linewidths=lw, alpha=alpha, zorder=z,
                    )
                )  # fmt: skip


def _inside(segments: np.ndarray, window: tuple[float, float, float, float] | None) -> np.ndarray:
    """The segments (k, 2, 2) with an end in window (all of them without one)."""
    if window is None or len(segments) == 0:
        return segments
    x0, y0, x1, y1 = window
    pad = 0.1 * (x1 - x0)
    x, y = segments[..., 0], segments[..., 1]
    return segments[((x > x0 - pad) & (x < x1 + pad) & (y > y0 - pad) & (y < y1 + pad)).any(axis=1)]


def _segments(segments: np.ndarray, **style: Any) -> Line2D:
    """Segments (k, 2, 2) as one line broken by NaNs: one path for Agg to stroke, where a collection
    makes a path object per segment (most of the time of drawing a big swarm's tree)."""
    xy = np.concatenate([segments, np.full((len(segments), 1, 2), np.nan)], axis=1).reshape(-1, 2)
    return Line2D(xy[:, 0], xy[:, 1], **style)


def _obstacles(ax: Axes, scenario: Scenario, result: dict[str, Any]) -> None:
    """The arena's walls, the obstacles and the doors (hatched where closed, named)."""
    xmin, ymin, xmax, ymax = scenario.bounds
    ax.add_patch(Rectangle((xmin, ymin), xmax - xmin, ymax - ymin, fill=False, lw=3, ec="black"))
    # one collection: a large world has hundreds of obstacles, and a patch each costs its bounds' update
    ax.add_collection(
        PolyCollection(list(scenario.obstacles), closed=True, facecolors="black", edgecolors="black")
    )
    closed = result.get("doors", {})
    for door in scenario.doors:
        if closed.get(door.name, door.closed):
            ax.add_patch(Polygon(door.polygon, closed=True, fc="#8b4513", ec="#8b4513", hatch="//"))
        else:
            ax.add_patch(Polygon(door.polygon, closed=True, fill=False, ec="#8b4513", ls="--", lw=1))
        cx = sum(p[0] for p in door.polygon) / len(door.polygon)
        cy = sum(p[1] for p in door.polygon) / len(door.polygon)
        ax.annotate(door.name, (cx, cy), fontsize=7, color="#8b4513", ha="center", va="center")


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


def _executed(result: dict[str, Any]) -> np.ndarray:
    """The poses (rows x, y, theta) the object took round by round where the run carried it
    (result.json's `carried`), else none."""
    rows = (result.get("carried") or {}).get("poses") or []
    return np.asarray(rows, dtype=float).reshape(-1, 4)[:, 1:]


def _carried(result: dict[str, Any], scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """The object's poses (rows x, y, theta): those it took where the run carried it, else the carry
    block's along the path; and which of them collide, checked again against the scenario's obstacles
    with the doors as the result has them."""
    poses = _executed(result)
    if not len(poses):
        poses = np.asarray((result.get("carry") or {}).get("poses") or [], dtype=float).reshape(-1, 3)
    geometry = obstacles(scenario, result.get("doors", {}))
    return poses, collides(poses, scenario.obj, geometry, scenario.bounds)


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
        what = "carried (executed)" if len(_executed(result)) else "along the path"
        ax.set_title(f"{result['scenario']}: the object {what}{_model_note(result, ', model ')}", fontsize=9)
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
