"""argparse types for the numeric flags of every command: finite, in range, refused with a usage error.

A flag type raises argparse.ArgumentTypeError, so a bad value ends the command with exit status 2 and
one line naming the flag and what was expected ("argument --period: expected a finite number >= 0,
got 'nan'"), before anything starts. deploy/ uses these too (agent/ imports nothing from deploy/).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

from agent.core.limits import MAX_ROBOTS  # sim_world/checks.py and deploy/ share it

MAX_SECONDS = 1e6  # [s] about 11 days: any wait, period or timeout beyond it is a typo


def real(lo: float | None = None, hi: float | None = None, *, above: bool = False) -> Callable[[str], float]:
    """The type of a finite number >= lo (> lo when `above`) and <= hi, each bound when given."""
    parts = [f"{'>' if above else '>='} {lo:g}"] if lo is not None else []
    parts += [f"<= {hi:g}"] if hi is not None else []
    want = "a finite number" + (f" {' and '.join(parts)}" if parts else "")

    def parse(text: str) -> float:
        try:
            x = float(text)
        except ValueError:
            x = math.nan
        too_low = lo is not None and (x <= lo if above else x < lo)
        if not math.isfinite(x) or too_low or (hi is not None and x > hi):
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}")
        return x

    return parse


def integer(lo: int | None = None, hi: int | None = None) -> Callable[[str], int]:
    """The type of an integer >= lo and <= hi, each bound when given."""
    parts = [f">= {lo}"] if lo is not None else []
    parts += [f"<= {hi}"] if hi is not None else []
    want = "an integer" + (f" {' and '.join(parts)}" if parts else "")
    if lo == 1 and hi is None:
        want = "a positive integer"

    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}") from None
        if (lo is not None and n < lo) or (hi is not None and n > hi):
            raise argparse.ArgumentTypeError(f"expected {want}, got {text!r}")
        return n

    return parse


seconds = real(0.0, MAX_SECONDS)  # [s] a period, a timeout, a wait (0 allowed)
positive_seconds = real(0.0, MAX_SECONDS, above=True)  # [s] a deadline
finite = real()  # a coordinate or an angle; the world checks where it must lie
positive_int = integer(1)
non_negative_int = integer(0)
robot_id_arg = integer(0, MAX_ROBOTS - 1)


def add_model_arg(parser: argparse.ArgumentParser, what: str, default: str | None = None) -> None:
    """--model NAME: one of the registered cost models (agent/core/models.py), each listed with its
    one-line summary; `what` says what it sets."""
    import agent.plugins  # noqa: F401 - the models of SWARMPATH_MODELS are choices too
    from agent.core.models import model_names, plan_model

    names = model_names()
    listed = "; ".join(f"{n}: {plan_model(n).summary}" for n in names)
    parser.add_argument("--model", choices=names, default=default, help=f"{what} ({listed})")
