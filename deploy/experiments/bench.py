"""Benchmarks that print numbers.

    python -m deploy.experiments.bench memory [--sizes 1000,10000]
    python -m deploy.experiments.bench zenoh [--per-robot 100,300] [--packed 1000,3000,3000:2] [--processes 4]
    python -m deploy.experiments.bench core [--neighbors 12]

zenoh prints "final": when the last report with a change reached the monitor (the tree stood from
then on), and "converge": when the monitor decided it, QUIET_ROUNDS rounds of silence later.

Each size runs in a fresh interpreter so its peak memory is its own. Worlds are generated (seeded,
sim_world.generated_worlds): a square field at ~4 robots/m^2 with scattered square obstacles, the range
set for a mean degree ~12.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _runs(text: str, processes: int) -> list[tuple[int, int]]:
    """'1000,3000:2' -> [(1000, processes), (3000, 2)]: robots and agent processes of each run."""
    runs = []
    for part in filter(None, (p.strip() for p in text.split(","))):
        n, _, procs = part.partition(":")
        if not n.isdigit() or int(n) < 1 or (procs and (not procs.isdigit() or int(procs) < 1)):
            raise ValueError(f"bad run {part!r}: expected robots or robots:processes, e.g. 3000:2")
        runs.append((int(n), int(procs) if procs else processes))
    if processes < 1:
        raise ValueError("--processes must be >= 1")
    return runs


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m deploy.experiments.bench", description=__doc__)
    sub = parser.add_subparsers(dest="what", required=True)
    p = sub.add_parser("memory", help="in-memory planner: wall time and peak memory per swarm size")
    p.add_argument("--sizes", default="1000,10000", help="comma-separated robot counts")
    p = sub.add_parser("reconverge", help="rounds to reconverge after doors close, robots die or arrive")
    p.add_argument("--trace", action="store_true", help="print the start robot's cost round by round")
    one = sub.add_parser("_memory-one")  # internal: one size in this interpreter, JSON on stdout
    one.add_argument("n", type=int)
    p = sub.add_parser(
        "zenoh-reconverge", help="the same over Zenoh, real processes: door closed, 20%% killed"
    )
    p.add_argument("--agents-per-process", type=int, default=30, metavar="K", help="robots per process")
    c = sub.add_parser(
        "core", help="microseconds per node.step, per synchronizer message and round, per report on both ends"
    )
    c.add_argument("--neighbors", type=int, default=12, help="neighbours of the benchmarked robot")
    z = sub.add_parser("zenoh", help="over Zenoh: one process per robot, and packed agents")
    z.add_argument("--per-robot", default="100,300", help="sizes run with one process per robot")
    z.add_argument(
        "--packed",
        default="1000,3000,3000:2",
        help="sizes run packed, N (into --processes processes) or N:P (into P processes); 3,000 robots "
        "run both ways by default: 4 processes as the target names, 2 as there are 2 cores here",
    )
    z.add_argument("--processes", type=int, default=4, help="agent processes of a packed run (default 4)")
    z.add_argument("--out", type=Path, default=Path("out/bench"), help="scenarios, results and logs")
    args = parser.parse_args(argv)
    if args.what == "zenoh":
        try:
            per_robot = [n for n, _ in _runs(args.per_robot, 1)]
            packed = _runs(args.packed, args.processes)
        except ValueError as exc:
            parser.error(str(exc))
        from deploy.experiments.bench_zenoh import bench_zenoh

        return bench_zenoh(per_robot, packed, args.out)
    if args.what == "core":
        from deploy.experiments.bench_core import bench_core

        bench_core(args.neighbors)
    elif args.what == "memory":
        from deploy.experiments.bench_memory import bench_memory

        bench_memory([int(s) for s in args.sizes.split(",")])
    elif args.what == "reconverge":
        from deploy.experiments.bench_memory import bench_reconverge

        bench_reconverge(args.trace)
    elif args.what == "zenoh-reconverge":
        from deploy.experiments.bench_zenoh import bench_zenoh_reconverge

        bench_zenoh_reconverge(args.agents_per_process)
    else:
        from deploy.experiments.bench_memory import one_memory

        print(json.dumps(one_memory(args.n)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
