"""Helpers for validating hand-written files (scenarios, inventories) with messages that name the field.

FieldPathError is the error of both formats (ScenarioError, InventoryError); Checks holds the primitive
checks (value and field path in, value out) once, parameterised by the format's error class and its word
for a mapping ("an object" in JSON, "a table" in TOML).
"""

from __future__ import annotations

import difflib
import itertools
import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any


def printable(text: str) -> str:
    """`text` with control and other non-printable characters escaped as repr() does (a newline becomes
    \\n, an ESC \\x1b), so a user's string cannot move the cursor, recolour the terminal or add a line."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


class FieldPathError(ValueError):
    """A file that does not follow its format; the message starts with the field path and is printable."""

    def __init__(self, path: str, message: str | None = None) -> None:
        if message is None:  # Error("whole message") also works
            path, message = "", path
        super().__init__(printable(f"{path}: {message}" if path else message))
        self.path = path  # e.g. "robots[3]"; "" when the problem is the whole document
        self.detail = message


def describe(value: Any) -> str:
    """A short rendering of a bad value for an error message."""
    if nesting_depth(value, 20) > 20:  # rendering it would recurse as deep as it nests
        return ("[" if isinstance(value, list) else "{") * 20 + "..."
    try:
        text = json.dumps(value, allow_nan=True, default=str)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


_SCALARS = frozenset({int, float, str, bool, type(None)})  # a JSON document's, never a container


def nesting_depth(value: Any, limit: int) -> int:
    """How deep lists and mappings nest in `value` (a scalar is 0, [] is 1), counted without recursion
    and only up to limit + 1: a hostile document cannot exhaust the stack or be walked at length.
    Level by level: each level's containers in one pass (100,000 robots' poses are one level)."""
    depth = 0
    level: list[Any] = [value]
    while True:
        containers = [x for x in level if type(x) not in _SCALARS and isinstance(x, (list, Mapping))]
        if not containers:
            return depth
        depth += 1
        if depth > limit:
            return depth
        level = list(
            itertools.chain.from_iterable(c.values() if isinstance(c, Mapping) else c for c in containers)
        )


def check_keys(
    value: dict[str, Any], path: str, allowed: set[str], required: set[str], error: type[FieldPathError]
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


@dataclass(frozen=True)
class Checks:
    """The primitive checks of one format: each raises `error` naming the path and what was expected."""

    error: type[FieldPathError]
    mapping: str  # what a mapping is called in the format: "an object", "a table"

    def mapping_with(self, value: Any, path: str, allowed: set[str], required: set[str]) -> dict[str, Any]:
        if not isinstance(value, dict):
            raise self.error(path, f"expected {self.mapping}, got {describe(value)}")
        check_keys(value, path, allowed, required, self.error)
        return value

    def string(self, value: Any, path: str, max_length: int | None = None) -> str:
        if not isinstance(value, str) or not value.strip():
            raise self.error(path, f"expected a non-empty string, got {describe(value)}")
        if max_length is not None and len(value) > max_length:
            raise self.error(
                path, f"expected a string of at most {max_length} characters, got {len(value)} characters"
            )
        return value

    def boolean(self, value: Any, path: str) -> bool:
        if not isinstance(value, bool):
            raise self.error(path, f"expected true or false, got {describe(value)}")
        return value

    def integer(self, value: Any, path: str, lo: int | None = None, hi: int | None = None) -> int:
        """An integer (a bool is not one), >= lo and <= hi when given; the message names the bound missed."""
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(path, f"expected an integer, got {describe(value)}")
        if lo is not None and value < lo:
            raise self.error(path, f"expected an integer >= {lo}, got {short_int(value)}")
        if hi is not None and value > hi:
            raise self.error(path, f"expected an integer <= {hi}, got {short_int(value)}")
        return value

    def list_of(self, value: Any, path: str, what: str, max_length: int | None = None) -> list[Any]:
        if not isinstance(value, list):
            raise self.error(path, f"expected a list of {what}, got {describe(value)}")
        if max_length is not None and len(value) > max_length:
            raise self.error(path, f"expected at most {max_length} {what}, got {len(value)}")
        return value


def short_int(n: int) -> str:
    # a 4000-digit integer is a legal value; its full text is not a useful message (nor always printable)
    if abs(n) < 10**30:
        return str(n)
    return f"{'-' if n < 0 else ''}about 10^{int(n.bit_length() * 0.30103)}"
