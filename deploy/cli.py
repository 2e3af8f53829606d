"""The `swarmpath` command: one sub-command per job, each a thin argparse layer over a module."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sim_world.scenario import ScenarioError

EXIT_USAGE = 2  # bad input from the user: a message, no traceback


def _add_run(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="plan on a scenario and write DIR/result.json and DIR/network.png",
        description="Plan a path on SCENARIO (a JSON file or the name of a shipped scenario) and write "
        "DIR/result.json and DIR/network.png. With --verify the run is compared robot by robot with the "
        "centralized reference planner, and a mismatch makes the exit status 1.",
    )
    p.add_argument("scenario", help="scenario file, or a shipped name (see `swarmpath scenarios`)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    p.add_argument(
        "--transport", choices=["memory"], default="memory", help="how robots talk (default: memory)"
    )
    p.add_argument("--verify", action="store_true", help="compare every robot with the reference planner")
    p.add_argument("--max-rounds", type=int, default=None, help="give up after this many rounds")
    p.set_defaults(func=_cmd_run)


def _cmd_run(args: argparse.Namespace) -> int:
    from deploy.run import run_command

    return run_command(args)


def _add_scenarios(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scenarios", help="list the shipped scenarios")
    p.set_defaults(func=_cmd_scenarios)


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from sim_world.scenario import load_scenario, shipped_scenarios

    for name in shipped_scenarios():
        s = load_scenario(name)
        print(f"{name:28s} {len(s.robots):5d} robots  r={s.comm_range:g} m  {s.name}")
    return 0


def _add_sweep(sub: argparse._SubParsersAction) -> None:
    """`swarmpath sweep alpha|degree`: the paper's experiments; the logic is in deploy.sweep."""
    from deploy import sweep_args as a

    p = sub.add_parser(
        "sweep",
        help="reproduce the paper's experiments: psi and gamma vs alpha, psi vs network degree",
        description="Run many plans and write a CSV and a figure: `sweep alpha` (Fig. 7 left / Fig. 10) "
        "or `sweep degree` (Fig. 7 right). See docs/reproduction.md.",
    )
    kinds = p.add_subparsers(dest="sweep", required=True, metavar="KIND")
    alpha = kinds.add_parser(
        "alpha",
        help="psi, path gamma, cost, length and SM robots on the path for each alpha",
        description="Plan once per alpha (and per random placement with --seeds N > 1) and write "
        "DIR/alpha.csv, DIR/alpha.png (psi and gamma vs alpha) and DIR/alpha_paths.png (the routes).",
    )
    alpha.add_argument("scenario", nargs="+", help="scenario file(s) or shipped name(s); several give a band")
    alpha.add_argument(
        "--values",
        type=a.alpha_values,
        default=a.alpha_values("0,0.5,1,2,4,8"),
        metavar="A,B,...",
        help="alpha values, comma-separated (default: 0,0.5,1,2,4,8)",
    )
    alpha.add_argument("--seeds", type=a.positive_int, default=1, metavar="N",
                       help="1 (default): the scenario's own robots; N > 1: N random placements of as many "
                       "robots, start and goal kept")  # fmt: skip
    degree = kinds.add_parser(
        "degree",
        help="mean psi and fraction disconnected for each target mean degree of the network",
        description="For each target mean degree, plan on --networks random networks and write "
        "DIR/degree.csv (one row per network), DIR/degree_summary.csv and DIR/degree.png.",
    )
    degree.add_argument("scenario", nargs="+", help="scenario file(s) or shipped name(s)")
    degree.add_argument(
        "--degrees",
        type=a.degree_values,
        default=a.degree_values("3:20"),
        metavar="LO:HI",
        help="target mean degrees: LO:HI[:STEP] (inclusive) or a comma list (default 3:20)",
    )
    degree.add_argument(
        "--networks",
        type=a.positive_int,
        default=10,
        metavar="N",
        help="random networks per degree (default 10)",
    )
    degree.add_argument(
        "--vary",
        choices=["count", "range"],
        default="count",
        help="reach the degree by the robot count at the scenario's range (default, as "
        "the paper) or by the range at the scenario's robot count",
    )
    degree.add_argument(
        "--alpha",
        type=a.alpha_value,
        default=None,
        help="alpha for every plan (default: the scenario's; the paper's Fig. 7 uses 0)",
    )
    for q in (alpha, degree):
        q.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
        q.add_argument("--seed", type=a.non_negative_int, default=0, help="base seed of the placements")
        q.add_argument(
            "--jobs",
            type=a.positive_int,
            default=a.default_jobs(),
            metavar="N",
            help="worker processes (default: all cores)",
        )
        q.add_argument(
            "--transport",
            choices=["memory", "zenoh"],
            default="memory",
            help="how robots talk in each plan (default: memory)",
        )
        q.add_argument("--quiet", action="store_true", help="no progress bar")
        q.set_defaults(func=_cmd_sweep)  # fmt: skip


def _cmd_sweep(args: argparse.Namespace) -> int:
    from deploy.sweep_args import run_sweep_command

    return run_sweep_command(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="swarmpath",
        description="Distributed path planning for collective transport: a robot swarm builds a "
        "shortest-path tree toward a goal robot.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_run(sub)
    _add_scenarios(sub)
    _add_sweep(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ScenarioError as exc:
        print(f"swarmpath: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("swarmpath: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
