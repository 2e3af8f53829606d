"""What a run leaves behind, for every launcher and the monitor alike: result.json and network.png
(finish), the one-line summary, and the check against the reference planner (verify).

Importing this module loads the plotting library: a monitor does so before the swarm starts, not
while a busy swarm waits for it.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any, TextIO

from agent.core.types import CostParams
from sim_world.events import event_from_record
from sim_world.fields import printable
from sim_world.reference.truth import Planned, truth_of
from sim_world.result import ANIMATION_NAME, FAILED, PICTURE_NAME, write_result
from sim_world.world import World


def finish(
    result: dict[str, Any], world: World, out_dir: Path, timings: dict[str, float] | None = None
) -> tuple[Path, Path]:
    """Write out_dir/result.json, out_dir/network.png and (with a path) out_dir/transport.gif; returns
    the first two's paths. `timings` gets the pictures' wall time [s] under "pictures"."""
    from sim_world.plot import draw_network, draw_transport  # matplotlib: only where pictures are drawn

    path = write_result(out_dir, result)
    t0 = time.perf_counter()
    png = draw_network(result, world.scenario, out_dir / PICTURE_NAME)
    draw_transport(result, world.scenario, out_dir / ANIMATION_NAME)
    if timings is not None:
        timings["pictures"] = time.perf_counter() - t0
    return path, png


def summary(result: dict[str, Any]) -> str:
    if result["status"] == FAILED:
        return f"{printable(result['scenario'])}: FAILED: {printable(result['reason'] or '')}"
    path = result["path"]
    model = result.get("cost_params", {}).get("model", CostParams.model)
    return (
        f"{printable(result['scenario'])}: {'converged' if result['converged'] else 'NOT converged'} "
        f"in {result['rounds']} rounds, {len(result['robots'])} robots"
        + ("" if model == CostParams.model else f", {printable(str(model))} model")
        + "; "
        + (
            f"path of {len(path)} robots, cost {result['path_cost']:.3f}, length {result['path_length']:.3f} m, "
            f"psi {result['psi']:.3f}, gamma {result['path_gamma']:.2f}"
            if path
            else "no path from start to goal"
        )
        + f"; {result['messages']} messages, {result['bytes']} bytes, {result['wall_s']:.2f} s"
        + (f"; {result['reason']}" if result["reason"] else "")
    )


def verify(
    result: dict[str, Any],
    world: World,
    out: TextIO | None = None,
    *,
    reference: Planned | None = None,
) -> bool:
    """Print how the run compares with the reference planner of its cost model (its Truth's
    `problems`; `reference` if the caller planned it on this world already); True when every robot
    agrees."""
    out = out or sys.stdout
    problems, ref = truth_of(world.scenario.cost).problems(result, world, reference)
    # Without events the tree is built from nothing, one hop per round; events are timed per event,
    # and robots making way for a carried object change the world as events do.
    moved = bool((result.get("carried") or {}).get("moves"))
    depth_ok = bool(result.get("events")) or moved or result["rounds"] <= ref.hop_depth + 2
    if problems:
        print(f"verify: {len(problems)} mismatches with the reference planner:", file=out)
        for p in problems[:20]:
            print(f"  {p}", file=out)
    else:
        print(f"verify: all {len(ref.robots)} robots match the reference planner", file=out)
    print(f"verify: rounds {result['rounds']}, reference tree hop depth {ref.hop_depth}", file=out)
    for ev in result.get("events", []):
        print(
            f"verify: event {event_from_record(ev).describe()} at round {ev['fired_round']}: settled after "
            f"{ev['reconverged_round'] - ev['fired_round']} rounds",
            file=out,
        )
    return not problems and depth_ok
