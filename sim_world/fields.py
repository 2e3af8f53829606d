"""Helpers for validating hand-written files (scenarios, inventories) with messages that name the field."""

from __future__ import annotations

import difflib
import json
from typing import Any


def describe(value: Any) -> str:
    """A short rendering of a bad value for an error message."""
    try:
        text = json.dumps(value, allow_nan=True, default=str)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def check_keys(
    value: dict[str, Any], path: str, allowed: set[str], required: set[str], error: type[Exception]
) -> None:
    """Raise error(field path, message) for an unknown key (with a did-you-mean) or a missing one."""
    for key in value:
        if key not in allowed:
            hint = difflib.get_close_matches(str(key), sorted(allowed), n=1)
            also = f"; did you mean '{hint[0]}'?" if hint else ""
            raise error(
                join(path, str(key)), f"unknown field (expected one of: {', '.join(sorted(allowed))}){also}"
            )
    for key in sorted(required):
        if key not in value:
            raise error(join(path, key), "missing required field")
