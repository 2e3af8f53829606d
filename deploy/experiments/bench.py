"""Benchmarks that print numbers.

    python -m deploy.bench zenoh [--sizes 1000,3000,10000] [--per-robot 100,300] [--floor PATH]
    python -m deploy.bench whole [--sizes 1000,3000,10000,100000] [--per-robot 300] [--repeat 1]
    python -m deploy.bench memory [--sizes 1000,10000] [--model paper|swept]
    python -m deploy.bench core [--neighbors 12]
    python -m deploy.bench quality [--worlds fig5_simple,...] [--seconds 10] [--planner bitstar|rrtstar]
    python -m deploy.bench flood [--robots 30] [--no-limits] [--window 4]

(`python -m deploy.experiments.bench` is the same program.)

zenoh runs each size end to end over Zenoh on loopback with the packing `swarmpath run` chooses
(deploy/launch/layout.py), and the --per-robot sizes with one agent process per robot; see its --help
for the columns. Each memory size runs in a fresh interpreter so its peak memory is its own. Worlds are
generated (seeded, sim_world.generated_worlds): a square field at ~4 robots/m^2 with scattered square
obstacles, the range set for a mean degree ~12.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from agent.flags import add_model_arg, positive_seconds
from deploy.experiments.bench_whole import HELP as WHOLE_HELP

# The floor lives beside the checkout (../shared/bench/floor.py), never inside it: it is not the product.
DEFAULT_FLOOR = Path(__file__).resolve().parents[2].parent / "shared" / "bench" / "floor.py"

ZENOH_HELP = """\
One row per run: robots, agent processes, then
  rounds, depth   the last round in which a robot changed, and the reference tree's hop depth
  final [s]       from the start until the last report with a change reached the monitor
  conv. [s]       result.json wall_s: until the monitor decided convergence (quiet rounds later)
  floor [s]       the floor's final time on the same world (--floor), in as many processes as the run
                  (at most one per core), and the ratio conv. / floor
  start-up [s]    from launch until every agent process was ready
  CPU [us]        agent processes' CPU time from the start to convergence, per robot and round run
                  (rounds + the monitor's quiet rounds)
  peak [MB]       sum of the peak RSS of every process (agents, router, world, monitor): an upper bound
  PSS [MB]        their proportional set size at convergence, agents alone then all together
  reference       whether every robot matched the centralized reference
"""


def _runs(text: str, *, per_robot: bool = False) -> list[tuple[int, int | None]]:
    """'1000,3000:2' -> [(1000, None), (3000, 1500)]: robots and robots per process of each run (None:
    the default packing); per_robot: plain sizes only, one process per robot."""
    runs: list[tuple[int, int | None]] = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        n, _, procs = part.partition(":")
        if not n.isdigit() or int(n) < 1 or (procs and (per_robot or not procs.isdigit() or int(procs) < 1)):
            expected = "robots, e.g. 300" if per_robot else "robots or robots:processes, e.g. 3000:2"
            raise ValueError(f"bad run {part!r}: expected {expected}")
        robots = int(n)
        runs.append((robots, 1 if per_robot else (math.ceil(robots / int(procs)) if procs else None)))
    return runs


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m deploy.bench", description=__doc__)
    sub = parser.add_subparsers(dest="what", required=True)
    p = sub.add_parser(
        "memory",
        help="in-memory planner: wall time of the rounds (plan) and of the judge, CPU, peak memory per size",
    )
    p.add_argument("--sizes", default="1000,10000", help="comma-separated robot counts")
    add_model_arg(p, "the cost model (default: paper)", "paper")
    p = sub.add_parser("reconverge", help="rounds to reconverge after doors close, robots die or arrive")
    p.add_argument("--trace", action="store_true", help="print the start robot's cost round by round")
    one = sub.add_parser("_memory-one")  # internal: one size in this interpreter, JSON on stdout
    one.add_argument("n", type=int)
    add_model_arg(one, "the cost model", "paper")
    p = sub.add_parser(
        "zenoh-reconverge", help="the same over Zenoh, real processes: door closed, 20%% killed"
    )
    p.add_argument("--agents-per-process", type=int, default=30, metavar="K", help="robots per process")
    c = sub.add_parser(
        "core", help="microseconds per node.step, per synchronizer message and round, per report on both ends"
    )
    c.add_argument("--neighbors", type=int, default=12, help="neighbours of the benchmarked robot")
    z = sub.add_parser(
        "zenoh",
        help="over Zenoh, real processes: default packing, one process per robot, the floor beside",
        description=ZENOH_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    z.add_argument(
        "--sizes",
        default="1000,3000,10000",
        help="robots of the packed runs, comma-separated (100000 allowed): N is packed as `swarmpath run` "
        "packs it (--agents-per-process auto), N:P into P agent processes (default 1000,3000,10000)",
    )
    z.add_argument(
        "--per-robot",
        default="100,300",
        help="robots of the runs with one agent process per robot, run first; '' for none (default 100,300)",
    )
    z.add_argument(
        "--floor",
        type=Path,
        default=DEFAULT_FLOOR,
        metavar="PATH",
        help="the floor program, run on each world with this interpreter if it has numpy, scipy, shapely "
        "and zenoh (default ../shared/bench/floor.py beside the checkout; skipped if missing)",
    )
    z.add_argument("--no-floor", action="store_true", help="do not run the floor")
    z.add_argument(
        "--max-wait",
        type=positive_seconds,
        default=300.0,
        metavar="S",
        help="after the start, before a run gives up [s] (default 300)",
    )
    z.add_argument(
        "--ready-timeout",
        type=positive_seconds,
        default=300.0,
        metavar="S",
        help="for each process to say it is ready [s] (default 300)",
    )
    z.add_argument("--out", type=Path, default=Path("out/bench"), help="scenarios, results and logs")
    w = sub.add_parser(
        "whole",
        help="issue 27's table: the whole `swarmpath run --verify` beside the floor's whole command, in turn",
        description=WHOLE_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    w.add_argument(
        "--sizes", default="1000,3000,10000,100000", help="robots of the packed runs, comma-separated"
    )
    w.add_argument(
        "--per-robot", default="300", help="robots of the one-process-per-robot runs ('' for none)"
    )
    w.add_argument("--repeat", type=int, default=1, help="runs of each size, floor and swarmpath in turn")
    w.add_argument(
        "--floor-dir", type=Path, default=DEFAULT_FLOOR.parent, metavar="DIR",
        help="where floor.py and floor_lone.py are (default ../shared/bench beside the checkout)",
    )  # fmt: skip
    w.add_argument(
        "--timeout", type=positive_seconds, default=900.0, metavar="S", help="per process [s] (default 900)"
    )
    w.add_argument("--out", type=Path, default=Path("out/bench-whole"), help="worlds, results and logs")
    q = sub.add_parser(
        "quality",
        help="path lengths per shipped world: paper, swept, smoothed, the lower bound and OMPL's (needs ompl)",
        description="For each world, the length of the object centre's path planned by the paper model, by "
        "the swept model, that one smoothed by its robots, the continuous lower bound and OMPL's BIT* or "
        "RRT* on SE(2) with the true box, each checked on ground truth; the table explains its columns. "
        "Needs the optional extra `quality` (ompl): without it, says how to install it and exits 2.",
    )
    q.add_argument("--worlds", help="comma-separated shipped scenario names (default: every shipped one)")
    q.add_argument("--seconds", type=positive_seconds, default=10.0, help="OMPL's budget per world [s]")
    q.add_argument("--planner", choices=("bitstar", "rrtstar"), default="bitstar", help="OMPL's planner")
    f = sub.add_parser(
        "flood",
        help="honest rounds per second before, while and after one robot's state key is flooded",
        description="A generated world over Zenoh (robots 0-5 alone, the rest in one packed process): the "
        "swarm's rounds per second for --window seconds, then while two clients put robot 3's state key as "
        "fast as they can, then after; one JSON line. The router has the rate limits of every run's router "
        "unless --no-limits.",
    )
    f.add_argument("--robots", type=int, default=30, help="robots in the generated world (default 30)")
    f.add_argument("--no-limits", action="store_true", help="the router without its rate limits")
    f.add_argument("--window", type=positive_seconds, default=4.0, help="seconds per measurement [s]")
    args = parser.parse_args(argv)
    if args.what == "flood":
        from deploy.experiments.bench_flood import bench_flood

        if args.robots <= 6:
            parser.error("--robots must be more than 6 (robots 0-5 are the ones alone)")
        return bench_flood(args.robots, not args.no_limits, args.window)
    if args.what == "quality":
        from deploy.experiments.quality import bench_quality

        return bench_quality(args.worlds, args.seconds, args.planner)
    if args.what == "zenoh":
        try:
            runs = _runs(args.per_robot, per_robot=True) + _runs(args.sizes)
        except ValueError as exc:
            parser.error(str(exc))
        from deploy.experiments.bench_zenoh import ZenohBench, bench_zenoh

        floor = None if args.no_floor else args.floor
        return bench_zenoh(runs, ZenohBench(args.out, floor, args.max_wait, args.ready_timeout))
    if args.what == "whole":
        from deploy.experiments.bench_whole import bench_whole

        try:
            sizes = [int(x) for x in args.sizes.split(",") if x.strip()]
            lone = [int(x) for x in args.per_robot.split(",") if x.strip()]
        except ValueError:
            parser.error("--sizes and --per-robot take comma-separated whole numbers of robots")
        if any(n < 2 for n in sizes + lone) or args.repeat < 1:
            parser.error("sizes need at least 2 robots, --repeat at least 1")
        return bench_whole(sizes, lone, args.floor_dir, args.out, args.repeat, args.timeout)
    if args.what == "core":
        from deploy.experiments.bench_core import bench_core

        bench_core(args.neighbors)
    elif args.what == "memory":
        from deploy.experiments.bench_memory import bench_memory

        bench_memory([int(s) for s in args.sizes.split(",")], args.model)
    elif args.what == "reconverge":
        from deploy.experiments.bench_memory import bench_reconverge

        bench_reconverge(args.trace)
    elif args.what == "zenoh-reconverge":
        from deploy.experiments.bench_zenoh import bench_zenoh_reconverge

        bench_zenoh_reconverge(args.agents_per_process)
    else:
        from deploy.experiments.bench_memory import one_memory

        print(json.dumps(one_memory(args.n, args.model)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
