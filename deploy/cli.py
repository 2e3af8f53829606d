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


def _add_certs(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "certs",
        help="make the CA and one certificate per router, robot, world and monitor of an inventory",
        description="Write DIR/ca.crt, DIR/ca.key and DIR/<name>.crt/.key for every identity of the "
        "inventory (router-<host>, robot-<id>, agents-<host>-<k>, world, monitor). Existing files that "
        "still match are kept and missing ones issued; a mismatch is an error unless --force, which "
        "re-creates everything, the CA included. See deploy/README.md.",
    )
    p.add_argument("--inventory", type=Path, required=True, metavar="FILE", help="inventory TOML file")
    p.add_argument("--out", type=Path, metavar="DIR", help="output directory (default: security.cert_dir)")
    p.add_argument("--force", action="store_true", help="re-create the CA and every certificate")
    p.add_argument("--days", type=int, default=825, help="validity of the certificates (default: 825)")
    p.set_defaults(func=_cmd_certs)


def _cmd_certs(args: argparse.Namespace) -> int:
    from deploy.certs import certs_command

    return certs_command(args)


def _add_sweep(sub: argparse._SubParsersAction) -> None:
    """`swarmpath sweep alpha|degree`: the paper's experiments (arguments and logic: deploy.sweep_args)."""
    from deploy.sweep_args import add_sweep_parser

    add_sweep_parser(sub)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="swarmpath",
        description="Distributed path planning for collective transport: a robot swarm builds a "
        "shortest-path tree toward a goal robot.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_run(sub)
    _add_scenarios(sub)
    _add_certs(sub)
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
