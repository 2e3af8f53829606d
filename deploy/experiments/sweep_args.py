"""Argument types and the command behind `swarmpath sweep`; light to import (the CLI builds its parser)."""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Any

from agent.flags import add_model_arg, non_negative_int, positive_int

EXIT_USAGE = 2


def default_jobs() -> int:
    return max(1, os.cpu_count() or 1)


def _finite(text: str, what: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number for {what}, got {text!r}") from None
    if not math.isfinite(x):
        raise argparse.ArgumentTypeError(f"expected a finite number for {what}, got {text!r}")
    return x


def _non_negative(text: str, what: str) -> float:
    x = _finite(text.strip(), what)
    if x < 0:
        raise argparse.ArgumentTypeError(f"{what} must be >= 0, got {text.strip()!r}")
    return x


def _non_negative_values(text: str, what: str) -> list[float]:
    """'0,0.5,1' -> [0.0, 0.5, 1.0]: sorted, duplicates dropped."""
    items = [t for t in text.split(",")]
    if not text.strip() or any(not t.strip() for t in items):
        raise argparse.ArgumentTypeError(f"expected comma-separated {what} values like 0,0.5,1, got {text!r}")
    return sorted({_non_negative(t, what) for t in items})


def alpha_value(text: str) -> float:
    return _non_negative(text, "alpha")


def alpha_values(text: str) -> list[float]:
    return _non_negative_values(text, "alpha")


def tau_values(text: str) -> list[float]:
    return _non_negative_values(text, "tau")


def degree_values(text: str) -> list[float]:
    """'3:20' -> 3, 4, ..., 20 (inclusive); '3:20:2' -> 3, 5, ..., 19; '4,8,12' as listed (sorted)."""
    text = text.strip()
    if ":" in text:
        parts = text.split(":")
        if len(parts) not in (2, 3) or any(not p.strip() for p in parts):
            raise argparse.ArgumentTypeError(f"expected LO:HI or LO:HI:STEP, got {text!r}")
        lo, hi = _finite(parts[0], "LO"), _finite(parts[1], "HI")
        step = _finite(parts[2], "STEP") if len(parts) == 3 else 1.0
        if step <= 0:
            raise argparse.ArgumentTypeError(f"STEP must be > 0, got {parts[2]!r}")
        if hi < lo:
            raise argparse.ArgumentTypeError(f"expected LO <= HI, got {text!r}")
        count = math.floor((hi - lo) / step + 1e-9) + 1
        values = [round(lo + k * step, 9) for k in range(count)]
    else:
        items = text.split(",")
        if not text or any(not t.strip() for t in items):
            raise argparse.ArgumentTypeError(f"expected LO:HI or comma-separated degrees, got {text!r}")
        values = sorted({_finite(t, "a degree") for t in items})
    if values[0] <= 0:
        raise argparse.ArgumentTypeError(f"mean degrees must be > 0, got {values[0]:g}")
    return values


SWEEP_HELP = "reproduce the paper's experiments: psi and gamma vs alpha, psi vs network degree"
SWEEP_DESCRIPTION = (
    "Run many plans and write a CSV and a figure: `sweep alpha` (Fig. 7 left / Fig. 10) "
    "or `sweep degree` (Fig. 7 right). See docs/reproduction.md."
)
# Each kind of sweep: its help and description, the help of its scenario arguments, and its own
# options (flag: add_argument's keywords); the options every kind shares follow in add_sweep_parser.
KINDS: dict[str, dict[str, Any]] = {
    "alpha": {
        "help": "psi, path gamma, cost, length and SM robots on the path for each alpha (and tau)",
        "description": ("Plan once per alpha (and per tau with --tau, per random placement with --seeds "
                        "N > 1) and write DIR/alpha.csv, DIR/alpha.png (psi and gamma vs alpha, one curve "
                        "per tau) and DIR/alpha_paths.png (the routes)."),
        "scenario": "scenario file(s) or shipped name(s); several give a band",
        "options": {
            "--values": {"type": alpha_values, "default": alpha_values("0,0.5,1,2,4,8"), "metavar": "A,B,...",
                         "help": "alpha values, comma-separated (default: 0,0.5,1,2,4,8)"},
            "--seeds": {"type": positive_int, "default": 1, "metavar": "N",
                        "help": "1 (default): the scenario's own robots; N > 1: N random placements of as "
                                "many robots, start and goal kept"},
            "--robots": {"type": positive_int, "default": None, "metavar": "N",
                         "help": "with random placements: N robots each (default: the scenario's count)"},
            "--tau": {"type": tau_values, "default": None, "metavar": "T,U,...",
                      "help": "torque constants tau, comma-separated: every alpha is planned at each "
                              "(default: the scenario's own tau)"},
        },
    },
    "degree": {
        "help": "mean psi and fraction disconnected for each target mean degree of the network",
        "description": ("For each target mean degree, plan on --networks random networks and write "
                        "DIR/degree.csv (one row per network), DIR/degree_summary.csv and DIR/degree.png."),
        "scenario": "scenario file(s) or shipped name(s)",
        "options": {
            "--degrees": {"type": degree_values, "default": degree_values("3:20"), "metavar": "LO:HI",
                          "help": "target mean degrees: LO:HI[:STEP] (inclusive) or a comma list (default 3:20)"},
            "--networks": {"type": positive_int, "default": 10, "metavar": "N",
                           "help": "random networks per degree (default 10)"},
            "--vary": {"choices": ["count", "range"], "default": "count",
                       "help": "reach the degree by the robot count at the scenario's range (default, as "
                               "the paper) or by the range at the scenario's robot count"},
            "--alpha": {"type": alpha_value, "default": None,
                        "help": "alpha for every plan (default: the scenario's; the paper's Fig. 7 uses 0)"},
        },
    },
}  # fmt: skip


def add_sweep_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("sweep", help=SWEEP_HELP, description=SWEEP_DESCRIPTION)
    kinds = p.add_subparsers(dest="sweep", required=True, metavar="KIND")
    for name, kind in KINDS.items():
        q = kinds.add_parser(name, help=kind["help"], description=kind["description"])
        q.add_argument("scenario", nargs="+", help=kind["scenario"])
        for flag, keywords in kind["options"].items():
            q.add_argument(flag, **keywords)
        q.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
        q.add_argument("--seed", type=non_negative_int, default=0, help="base seed of the placements")
        q.add_argument(
            "--jobs",
            type=positive_int,
            default=default_jobs(),
            metavar="N",
            help="worker processes (default: all cores)",
        )
        q.add_argument(
            "--transport",
            choices=["memory", "zenoh"],
            default="memory",
            help="how robots talk in each plan (default: memory)",
        )
        add_model_arg(q, "cost model of every plan (default: each scenario's cost.model)")
        q.add_argument("--quiet", action="store_true", help="no progress bar")
        q.set_defaults(func=run_sweep_command)


def run_sweep_command(args: argparse.Namespace) -> int:
    from deploy.experiments.jobs import TransportUnavailable
    from deploy.experiments.sweep import print_done, sweep_alpha, sweep_degree
    from sim_world.scenario import load_scenario

    scenarios = [load_scenario(s) for s in args.scenario]  # ScenarioError: the CLI reports it, exit 2
    names = [s.name for s in scenarios]
    if len(set(names)) != len(names):
        print(f"swarmpath: error: scenario names must differ within one sweep, got {names}", file=sys.stderr)
        return EXIT_USAGE
    common = {
        "base_seed": args.seed,
        "transport": args.transport,
        "model": args.model,
        "n_jobs": args.jobs,
        "quiet": args.quiet,
    }
    try:
        if args.sweep == "alpha":
            if args.robots is not None and args.robots < 2:
                print(
                    "swarmpath: error: --robots must be at least 2 (the start and the goal)", file=sys.stderr
                )
                return EXIT_USAGE
            paths = sweep_alpha(
                scenarios,
                args.values,
                args.out,
                seeds=args.seeds,
                robots=args.robots,
                taus=args.tau,
                **common,
            )
        else:
            paths = sweep_degree(
                scenarios,
                args.degrees,
                args.out,
                networks=args.networks,
                vary=args.vary,
                alpha=args.alpha,
                **common,
            )
    except TransportUnavailable as exc:
        print(f"swarmpath: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print_done(paths)
    return 0
