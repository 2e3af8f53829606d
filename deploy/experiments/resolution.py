"""How many random sharp worlds the scans resolve, and whether any admitted move touches an obstacle.

    python -m deploy.experiments.resolution --worlds 200

Each world (sim_world/sharp_worlds.py: rectangles, thin walls, wedges and sharp triangles, random
beams and noise) is judged (sim_world/resolution.py) and its whole tree, as the robots plan it from what
they sensed, is carried on ground truth (sim_world/reference/swept.py carry_tree). It prints a line per world and
then the totals: accepted and refused worlds, tree moves carried, and moves that touch an obstacle.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter

from sim_world.reference.swept import carry_tree
from sim_world.resolution import scenario_unresolved
from sim_world.scenario import parse_scenario
from sim_world.sharp_worlds import sharp_world
from sim_world.world import World


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m deploy.experiments.resolution", description=__doc__.split("\n")[0]
    )
    p.add_argument("--worlds", type=int, default=100, help="how many worlds (default 100)")
    p.add_argument("--first", type=int, default=0, help="the first world's seed (default 0)")
    args = p.parse_args(argv)
    if args.worlds < 1 or args.first < 0:
        p.error("--worlds must be at least 1 and --first at least 0")
    worlds: Counter[str] = Counter()
    moves: Counter[str] = Counter()
    colliding: Counter[str] = Counter()
    start = time.perf_counter()
    for seed in range(args.first, args.first + args.worlds):
        world = World(parse_scenario(sharp_world(seed, "swept")))
        verdict = "refused" if scenario_unresolved(world) else "accepted"
        tree = carry_tree(world)
        worlds[verdict] += 1
        moves[verdict] += tree.moves
        colliding[verdict] += len(tree.colliding)
        scan = world.scan
        assert scan is not None
        print(
            f"world {seed}: {verdict}, {scan.beams} beams, noise {scan.noise:g} m: {tree.moves} tree moves,"
            f" {len(tree.colliding)} touch an obstacle",
            flush=True,
        )
    for verdict in ("accepted", "refused"):
        print(
            f"{verdict}: {worlds[verdict]} of {args.worlds} worlds, {moves[verdict]} tree moves carried,"
            f" {colliding[verdict]} touch an obstacle"
        )
    print(f"in {time.perf_counter() - start:.1f} s")
    return 1 if colliding["accepted"] else 0


if __name__ == "__main__":
    sys.exit(main())
