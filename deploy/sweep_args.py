"""Argument types and the command behind `swarmpath sweep`; light to import (the CLI builds its parser)."""

from __future__ import annotations

import argparse
import math
import os
import sys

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


def alpha_value(text: str) -> float:
    x = _finite(text.strip(), "alpha")
    if x < 0:
        raise argparse.ArgumentTypeError(f"alpha must be >= 0, got {text.strip()!r}")
    return x


def alpha_values(text: str) -> list[float]:
    """'0,0.5,1' -> [0.0, 0.5, 1.0]: sorted, duplicates dropped."""
    items = [t for t in text.split(",")]
    if not text.strip() or any(not t.strip() for t in items):
        raise argparse.ArgumentTypeError(f"expected comma-separated alpha values like 0,0.5,1, got {text!r}")
    return sorted({alpha_value(t) for t in items})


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


def positive_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return n


def non_negative_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return n


def run_sweep_command(args: argparse.Namespace) -> int:
    from deploy.sweep import TransportUnavailable, print_done, sweep_alpha, sweep_degree
    from sim_world.scenario import load_scenario

    scenarios = [load_scenario(s) for s in args.scenario]  # ScenarioError: the CLI reports it, exit 2
    names = [s.name for s in scenarios]
    if len(set(names)) != len(names):
        print(f"swarmpath: error: scenario names must differ within one sweep, got {names}", file=sys.stderr)
        return EXIT_USAGE
    common = {"base_seed": args.seed, "transport": args.transport, "n_jobs": args.jobs, "quiet": args.quiet}
    try:
        if args.sweep == "alpha":
            paths = sweep_alpha(scenarios, args.values, args.out, seeds=args.seeds, **common)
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
