"""The sweep figures, drawn from the recorded CSV / JSON files a sweep writes (never from inside a plan).

alpha.png   Fig. 7 (left) / Fig. 10: psi (blue, left axis) and path gamma (red, right axis) against alpha,
            mean and a band of one standard deviation over the environments and seeds in the CSV; with
            several taus in the CSV, psi above and gamma below, one curve (and band) per tau.
alpha_paths.png   Fig. 6 / Fig. 9: one panel per distinct route, labelled with the alphas that take it.
degree.png  Fig. 7 (right): mean psi against the network's mean degree, and the fraction of networks in
            which start and goal are disconnected.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import numpy.typing as npt
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Polygon, Rectangle

from sim_world.scenario import Scenario

PSI_COLOUR = "#1f5fd6"
GAMMA_COLOUR = "#d62728"
CLASS_COLOUR = {"S": "#2ca02c", "SM": "#9a9a9a", "U": "white"}
PATH_COLUMNS = 3  # panels per row of alpha_paths.png

Floats = npt.NDArray[np.float64]


def _read(path: Path) -> list[dict[str, str]]:
    import csv

    with Path(path).open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _num(text: str) -> float:
    return math.nan if text in ("", "nan") else float(text)


def _stats(rows: list[dict[str, str]], column: str, xs: list[float]) -> tuple[Floats, Floats]:
    mean: list[float] = []
    std: list[float] = []
    for x in xs:
        vals = np.array([_num(r[column]) for r in rows if float(r["alpha"]) == x])
        vals = vals[np.isfinite(vals)]
        mean.append(vals.mean() if len(vals) else math.nan)
        std.append(vals.std() if len(vals) else math.nan)
    return np.array(mean), np.array(std)


def _band(
    ax: Axes,
    xs: Sequence[float] | Floats,
    mean: Floats,
    std: Floats,
    colour: str,
    label: str,
    ls: str = "-",
    marker: str = "o",
) -> None:
    ax.plot(xs, mean, color=colour, ls=ls, marker=marker, lw=2, ms=5, label=label)
    if np.nanmax(std, initial=0.0) > 0:
        ax.fill_between(xs, mean - std, mean + std, color=colour, alpha=0.18, lw=0)


def _what(everything: list[dict[str, str]], rows: list[dict[str, str]]) -> str:
    """The title: the scenarios, and what the band is over."""
    names = sorted({r["scenario"] for r in everything})
    samples = len({(r["scenario"], r["seed"]) for r in rows})
    total = len({(r["scenario"], r["seed"]) for r in everything})
    unit = "environments" if all(r["seed"] == "-1" for r in everything) else "networks"  # -1: own robots
    band = f"band: 1 std over {samples} {unit}" if samples > 1 else "one network"
    if samples < total:
        band += f"; {total - samples} disconnected left out"
    return f"{', '.join(names)}: psi and gamma vs alpha ({band})"


def _alpha_ticks(ax: Axes, xs: list[float]) -> None:
    if len(xs) <= 8:  # few values: tick each; many: matplotlib's ticks, the markers show the values
        ax.set_xticks(xs)
        ax.set_xticklabels([f"{x:g}" for x in xs])


def _save(fig: Figure, out: Path) -> Path:
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return out


def draw_alpha(csv_path: Path, out: Path) -> Path:
    everything = _read(csv_path)
    # A network whose start and goal are disconnected has no path at any alpha: it says nothing about alpha
    rows = [r for r in everything if r["connected"] == "1"]
    xs = sorted({float(r["alpha"]) for r in everything})
    taus = sorted({r.get("tau", "") for r in everything}, key=_num)  # "": a CSV from before the column
    if len(taus) > 1:
        return _draw_alpha_by_tau(everything, rows, xs, taus, out)
    psi, psi_sd = _stats(rows, "psi", xs)
    psi_c, psi_c_sd = _stats(rows, "psi_continuous", xs)
    gam, gam_sd = _stats(rows, "path_gamma", xs)

    fig, ax = plt.subplots(figsize=(8.0, 4.6))
    _band(ax, xs, psi, psi_sd, PSI_COLOUR, "psi (vs the robots' own shortest path)")
    if np.isfinite(psi_c).any():
        _band(ax, xs, psi_c, psi_c_sd, PSI_COLOUR, "psi (vs the continuous disk path)", ls="--", marker="s")
    if xs and xs[0] < 1 < xs[-1]:  # the paper takes alpha >= 1; below, SM moves are cheaper than S ones
        ax.axvspan(xs[0], 1.0, color="#888888", alpha=0.08, lw=0)
        ax.text((xs[0] + 1.0) / 2, 0.03, "alpha < 1:\nSM moves\ndiscounted", ha="center", va="bottom",
                fontsize=7, color="#555555")  # fmt: skip
    ax.set_xlabel("alpha (minor translation control multiplier)")
    ax.set_ylabel("path efficiency psi", color=PSI_COLOUR)
    ax.tick_params(axis="y", colors=PSI_COLOUR)
    top = max(1.05, float(np.nanmax(psi_c + np.nan_to_num(psi_c_sd), initial=0.0)) + 0.03)
    ax.set_ylim(0, top)
    _alpha_ticks(ax, xs)
    ax.grid(alpha=0.3)
    ax2 = ax.twinx()
    _band(ax2, xs, gam, gam_sd, GAMMA_COLOUR, "path gamma (mean safety factor)", marker="^")
    if rows and "path_gamma_min" in rows[0]:
        gmin, _ = _stats(rows, "path_gamma_min", xs)
        ax2.plot(
            xs, gmin, color=GAMMA_COLOUR, ls=":", marker="v", ms=4, lw=1.5, label="min gamma on the path"
        )
    ax2.set_ylabel("safety factor gamma", color=GAMMA_COLOUR)
    ax2.tick_params(axis="y", colors=GAMMA_COLOUR)
    ax2.set_ylim(0, float(np.nanmax(gam + np.nan_to_num(gam_sd), initial=1.0)) * 1.15)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="lower right", fontsize=8, framealpha=0.9)
    ax.set_title(_what(everything, rows), fontsize=10)
    return _save(fig, out)


def _draw_alpha_by_tau(
    everything: list[dict[str, str]], rows: list[dict[str, str]], xs: list[float], taus: list[str], out: Path
) -> Path:
    """psi (top) and mean path gamma (bottom) against alpha, one curve per tau, darker for larger tau."""
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(8.0, 7.0), sharex=True)
    shades = plt.get_cmap("viridis")(np.linspace(0.0, 0.85, len(taus)))
    for tau, shade in zip(taus, shades, strict=True):
        colour = matplotlib.colors.to_hex(shade)
        sub = [r for r in rows if r["tau"] == tau]
        psi, psi_sd = _stats(sub, "psi", xs)
        gam, gam_sd = _stats(sub, "path_gamma", xs)
        _band(ax, xs, psi, psi_sd, colour, f"tau = {_num(tau):g}")
        _band(ax2, xs, gam, gam_sd, colour, f"tau = {_num(tau):g}", marker="^")
    ax.set_ylabel("path efficiency psi")
    ax.set_ylim(0, 1.05)
    ax2.set_ylabel("path gamma (mean safety factor)")
    ax2.set_ylim(bottom=0)
    ax2.set_xlabel("alpha (minor translation control multiplier)")
    _alpha_ticks(ax2, xs)
    for a in (ax, ax2):
        a.grid(alpha=0.3)
        a.legend(loc="lower right", fontsize=8, framealpha=0.9)
    ax.set_title(_what(everything, rows).replace("vs alpha", "vs alpha for each tau"), fontsize=10)
    return _save(fig, out)


def draw_world(ax: Axes, scenario: Scenario, *, open_doors: bool = False) -> None:
    """The arena, its obstacles and its closed doors (and, with open_doors, the open ones dashed)."""
    xmin, ymin, xmax, ymax = scenario.bounds
    ax.add_patch(Rectangle((xmin, ymin), xmax - xmin, ymax - ymin, fill=False, lw=2, ec="black"))
    for poly in scenario.obstacles:
        ax.add_patch(Polygon(poly, closed=True, fc="black", ec="black"))
    for door in scenario.doors:
        if door.closed:
            ax.add_patch(Polygon(door.polygon, closed=True, fc="#8b4513", ec="#8b4513"))
        elif open_doors:
            ax.add_patch(Polygon(door.polygon, closed=True, fill=False, ec="#8b4513", ls="--", lw=1))
    pad = 0.02 * max(xmax - xmin, ymax - ymin)
    ax.set_xlim(xmin - pad, xmax + pad)
    ax.set_ylim(ymin - pad, ymax + pad)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def _alpha_label(alphas: list[float]) -> str:
    if len(alphas) == 1:
        return f"alpha = {alphas[0]:g}"
    if len(alphas) == 2:
        return f"alpha = {alphas[0]:g}, {alphas[1]:g}"
    return f"alpha = {alphas[0]:g} ... {alphas[-1]:g}"


def draw_alpha_paths(paths_json: Path, scenarios: Sequence[Scenario], out: Path) -> Path:
    """One row per scenario (and tau), one panel per distinct route (consecutive alphas with the same
    path)."""
    data = json.loads(Path(paths_json).read_text())
    by_name = {s.name: s for s in scenarios}
    several_taus = len({(e.get("tau")) for e in data["scenarios"]}) > 1
    table = []
    for entry in data["scenarios"]:
        groups: list[tuple[list[float], dict[str, Any]]] = []
        for run in entry["runs"]:
            if groups and groups[-1][1]["path"] == run["path"]:
                groups[-1][0].append(run["alpha"])
            else:
                groups.append(([run["alpha"]], run))
        label = f", tau = {entry['tau']:g}" if several_taus else ""
        table.append((by_name[entry["scenario"]], label, groups, entry.get("continuous_path")))
    cols = min(PATH_COLUMNS, max((len(g) for _, _, g, _ in table), default=1))
    layout = []  # (scenario, its tau label, its groups in this figure row, continuous path)
    for scn, label, groups, cont in table:
        for k in range(0, max(len(groups), 1), cols):
            layout.append((scn, label, groups[k : k + cols], cont))
    panel_w = 4.2  # [in]
    aspects = [(s.bounds[3] - s.bounds[1]) / (s.bounds[2] - s.bounds[0]) for s, _, _, _ in layout] or [1.0]
    fig, axes = plt.subplots(
        len(layout),
        cols,
        figsize=(panel_w * cols, sum(panel_w * a + 0.9 for a in aspects) + 0.5),
        squeeze=False,
        gridspec_kw={"height_ratios": aspects},
    )
    for r, (scn, label, groups, cont) in enumerate(layout):
        xmin, ymin, xmax, ymax = scn.bounds
        for c in range(cols):
            ax = axes[r][c]
            if c >= len(groups):
                ax.axis("off")
                continue
            alphas, run = groups[c]
            draw_world(ax, scn)
            robots = run["robots"]
            # marker diameter ~ 0.4 of the mean robot spacing, in points of this panel
            spacing = math.sqrt((xmax - xmin) * (ymax - ymin) / max(len(robots), 1))  # [m]
            size = (0.35 * spacing * panel_w * 72 / (xmax - xmin)) ** 2
            for cls in ("U", "SM", "S"):
                pts = [(x, y) for x, y, k in robots if k == cls]
                if pts:
                    ax.scatter(*zip(*pts), s=size, c=CLASS_COLOUR[cls], edgecolors="black", linewidths=0.3)
            if cont:
                ax.plot(*zip(*cont), color="#ff7f0e", lw=1.2, ls="--", zorder=4)
            path = run["path"]
            if path:
                ax.plot([robots[i][0] for i in path], [robots[i][1] for i in path], color=PSI_COLOUR, lw=2.2)
                ax.scatter([robots[path[0]][0]], [robots[path[0]][1]], s=2.5 * size, c="red", edgecolors="black",
                           zorder=6)  # fmt: skip
                ax.scatter([robots[path[-1]][0]], [robots[path[-1]][1]], s=2.5 * size, c=PSI_COLOUR,
                           edgecolors="black", zorder=6)  # fmt: skip
                sm = sum(1 for i in path if robots[i][2] == "SM")
                text = f"psi {run['psi']:.3f}   gamma {run['path_gamma']:.2f}   {sm} SM robots"
            else:
                text = "no path"
            ax.set_title(f"{scn.name}: {_alpha_label(alphas)}{label}\n{text}", fontsize=10)
    handles = [
        *robot_handles(),
        Line2D([], [], marker="o", ls="", mfc="red", mec="black", ms=8, label="start"),
        Line2D([], [], marker="o", ls="", mfc=PSI_COLOUR, mec="black", ms=8, label="goal"),
        Line2D([], [], color=PSI_COLOUR, lw=2.2, label="planned path"),
        Line2D([], [], color="#ff7f0e", lw=1.2, ls="--", label="continuous disk path (reference)"),
    ]
    return save_with_legend(fig, handles, out, fontsize=9, dpi=110)


def robot_handles() -> list[Line2D]:
    """Legend entries of the three safety classes, as the panels draw them."""
    return [
        Line2D([], [], marker="o", ls="", mfc=CLASS_COLOUR[c], mec="black", label=f"{c} robot")
        for c in ("S", "SM", "U")
    ]


def save_with_legend(fig: Figure, handles: list[Line2D], out: Path, *, fontsize: float, dpi: int) -> Path:
    """A figure of panels with one legend below them all."""
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=fontsize, frameon=False)
    fig.tight_layout(rect=(0, 0.5 / fig.get_size_inches()[1], 1, 1))
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out


def draw_degree(summary_csv: Path, out: Path) -> Path:
    rows = _read(summary_csv)
    names = sorted({r["scenario"] for r in rows})
    fig, ax = plt.subplots(figsize=(7.5, 4.6))
    ax2 = ax.twinx()
    for name in names:
        sub = sorted((r for r in rows if r["scenario"] == name), key=lambda r: float(r["target_degree"]))
        x = np.array([float(r["mean_degree"]) for r in sub])  # realized, averaged over the networks
        suffix = f" [{name}]" if len(names) > 1 else ""
        psi = np.array([_num(r["psi_mean"]) for r in sub])
        psi_sd = np.array([_num(r["psi_std"]) for r in sub])
        _band(ax, x, psi, psi_sd, PSI_COLOUR, "mean psi (vs own graph; 0 if disconnected)" + suffix)
        psi_c = np.array([_num(r["psi_continuous_mean"]) for r in sub])
        if np.isfinite(psi_c).any():
            ax.plot(x, psi_c, color=PSI_COLOUR, ls="--", marker="s", ms=4, lw=1.6,
                    label="mean psi (vs continuous disk path)" + suffix)  # fmt: skip
        disc = np.array([_num(r["disconnected_fraction"]) for r in sub])
        ax2.plot(x, disc, color="#444444", ls=":", marker="x", lw=1.6, label="fraction disconnected" + suffix)
        networks = sub[0]["networks"] if sub else "?"
    ax.axhline(0.9, color=PSI_COLOUR, lw=0.8, ls=(0, (1, 3)))
    for d, text in ((5, "paper: disconnected below 5"), (12, "paper: psi near 1 above 12")):
        ax.axvline(d, color="#888888", lw=0.8, ls="-.")
        ax.text(d, 1.075, text, fontsize=7, color="#555555", ha="center", va="center",
                bbox={"fc": "white", "ec": "none", "pad": 1})  # fmt: skip
    ax.set_xlabel("mean degree of the network (neighbours per robot, mean over the networks)")
    ax.set_ylabel("path efficiency psi", color=PSI_COLOUR)
    ax.tick_params(axis="y", colors=PSI_COLOUR)
    ax.set_ylim(0, 1.12)
    ax.grid(alpha=0.3)
    ax2.set_ylabel("fraction of networks disconnected", color="#444444")
    ax2.set_ylim(0, 1.12)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="lower right", bbox_to_anchor=(1.0, 0.06), fontsize=8, framealpha=0.9)
    ax.set_title(
        f"{', '.join(names)}: psi vs mean degree ({networks} networks per degree, band 1 std)", fontsize=10
    )
    return _save(fig, out)
