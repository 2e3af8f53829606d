"""The swept model's state message over every robot of a world: its size on the wire, once settled.

    python -m deploy.experiments.swept.message_sizes fig11a_rotation_penalty --generated 1000

Each world (a scenario by name or file, or sim_world/generated_worlds.py generated_with_path(N)) is
planned in the swept model by the in-memory runner until it settles, and each robot's last message is
encoded as a robot sends it (agent/core/swept/wire.py). It prints a line per world: robots, beams,
the message's least, median and largest size in bytes, and whether the swarm planned the reference.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from collections.abc import Sequence

from agent.core.swept.node import SweptMessage, SweptReport
from agent.core.swept.place import wire_scan
from agent.core.swept.wire import encode
from deploy.launch.memory.lockstep import planning_readings, run_memory
from sim_world.generated_worlds import generated_with_path
from sim_world.scenario import Scenario, ScenarioError, load_scenario, parse_scenario
from sim_world.world import World


def settled_sizes(scn: Scenario) -> tuple[list[int], bool]:
    """[bytes] every robot's last swept message once the swarm settled (by robot id), and whether it
    settled on the reference. A message is its robot's report with its reading's beams as it sends them."""
    scn = scn.with_model("swept")
    world = World(scn)
    out = run_memory(world, scn.mission)
    readings = planning_readings(world)
    sizes = []
    for rid in sorted(out.reports):
        r: SweptReport = out.reports[rid]
        hops = tuple(0 if h is None else h for h in r.hops)
        msg = SweptMessage(r.round, r.costs, hops, r.seq, r.request, wire_scan(readings[rid].scan))
        sizes.append(len(encode(msg)))
    return sizes, out.converged and not out.mismatches


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m deploy.experiments.swept.message_sizes", description=__doc__.split("\n")[0]
    )
    p.add_argument("scenarios", nargs="*", help="shipped scenario names or scenario files")
    p.add_argument(
        "--generated",
        type=int,
        action="append",
        default=[],
        metavar="N",
        help="a generated world of N robots",
    )
    args = p.parse_args(argv)
    if not args.scenarios and not args.generated:
        p.error("name a scenario or --generated N")
    if any(not 2 <= n <= 100_000 for n in args.generated):
        p.error("--generated takes 2..100000 robots")
    try:
        worlds = [(name, load_scenario(name)) for name in args.scenarios]
    except ScenarioError as exc:
        print(f"message_sizes: {exc}", file=sys.stderr)
        return 2
    worlds += [(f"generated-{n}", parse_scenario(generated_with_path(n))) for n in args.generated]
    for name, scn in worlds:
        sizes, planned = settled_sizes(scn)
        beams = scn.with_model("swept").scan
        print(
            f"{name}: {len(sizes)} robots, {0 if beams is None else beams.beams} beams: message"
            f" {min(sizes)} / {statistics.median(sizes):g} / {max(sizes)} bytes (least / median / largest),"
            f" {'the reference' if planned else 'NOT the reference'}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
