"""The arguments of the world service's own admin operations (loss, fired), checked: AdminError (one
line, sent back in the error reply) for anything else."""

from __future__ import annotations

from typing import Any


class AdminError(ValueError):
    """A world/admin request the service refuses (its message goes back in the error reply)."""


def loss_setting(args: dict[str, Any]) -> dict[str, Any]:
    """The world/admin/loss arguments as the setting the service keeps: {"probability", "seed"?}."""
    p, seed = args.get("probability"), args.get("seed")
    if isinstance(p, bool) or not isinstance(p, (int, float)) or not 0.0 <= p <= 1.0:
        raise AdminError(f"loss: field 'probability' must be a number in [0, 1], got {p!r}")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
        raise AdminError(f"loss: field 'seed' must be an integer, got {seed!r}")
    return {"probability": float(p), **({} if seed is None else {"seed": seed})}


def fired_args(args: dict[str, Any], expected: int) -> tuple[int, int]:
    """The world/admin/fired arguments: (index, round). The index must be the next event's, so an
    event is recorded at most once however many monitors try."""
    index, rnd = _natural(args, "index"), _natural(args, "round")
    if index != expected:
        raise AdminError(f"fired: event {index} is not the next one (event {expected} is)")
    return index, rnd


def _natural(args: dict[str, Any], name: str) -> int:
    value = args.get(name)
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise AdminError(f"fired: field {name!r} must be an integer >= 0, got {value!r}")
    return value
