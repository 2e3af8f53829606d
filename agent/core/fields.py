"""The field checks shared by the map forms of agent/protocol/messages.py and the scenario format of sim_world/.

Defined here, below both (sim_world may import agent, agent never imports sim_world), so that the scenario
format checks a number as the decoders do without reaching into the payload module. MessageError, the error
of every payload decoder, is here because FieldError is one.
"""

from __future__ import annotations

import math
import sys
from typing import Any, Literal


class MessageError(ValueError):
    pass


class FieldError(MessageError):
    """A field of a map form that does not validate: its path, what was expected and what came. Each
    format renders `value` its own way; `got`, when given, is the offending value already as text."""

    def __init__(self, field: str, expected: str, value: Any, got: str | None = None) -> None:
        detail = f"expected {expected}, got {got if got is not None else repr(value)}"
        super().__init__(f"{field}: {detail}" if field else detail)
        self.field = field  # "" when the problem is the map as a whole
        self.expected = expected
        self.value = value
        self.got = got


def number_field(
    value: Any,
    field: str,
    sign: Literal["any", "positive", "non-negative"] = "any",
    at_most: float | None = None,
) -> float:
    """A finite number (a bool is not one), > 0 or >= 0 if `sign` says so, <= at_most if given;
    raises FieldError."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise FieldError(field, "a number", value)
    if isinstance(value, int) and not -sys.float_info.max <= value <= sys.float_info.max:
        # JSON's integers have no bound: one past float's range has no finite float (nor a short repr)
        raise FieldError(field, "a finite number", value, got=f"an integer of {value.bit_length()} bits")
    if not math.isfinite(value):
        raise FieldError(field, "a finite number", value)
    if sign == "positive" and value <= 0:
        raise FieldError(field, "a positive number", value)
    if sign == "non-negative" and value < 0:
        raise FieldError(field, "a number >= 0", value)
    if at_most is not None and value > at_most:
        raise FieldError(field, f"a number at most {at_most:g}", value)
    return float(value)
