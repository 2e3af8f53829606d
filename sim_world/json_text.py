"""json.dumps(value, indent=1), the same text, in less time for a result of 100,000 robots.

With an indent, the json module encodes in Python, a generator per list and dict (its C encoder has no
indent), and a run writes its result.json twice (the monitor, then the launcher with the phases; 36 MB
at 100,000 robots, every neighbour id on its own line). Here a list of plain ints is one join, and a
dict or a list one join of its items' texts. Anything this does not know as json.dumps does (a
subclass of int, float or str, a key that is not a str, a value json would reject) hands the whole
value to json.dumps; tests/test_json_text.py requires the same text as json.dumps on random values and
on a result.
"""

from __future__ import annotations

import json
import math
from typing import Any

_string = json.encoder.encode_basestring_ascii  # json's own, in C


class _Unusual(Exception):
    """A value json.dumps would encode in its own way (or refuse): it does the whole."""


def dumps_indented(value: Any) -> str:
    """json.dumps(value, indent=1)."""
    try:
        return _text(value, "\n")
    except (_Unusual, RecursionError):
        return json.dumps(value, indent=1)


def _float(o: float) -> str:
    if math.isfinite(o):
        return float.__repr__(o)
    return "NaN" if math.isnan(o) else ("Infinity" if o > 0 else "-Infinity")


# json.dumps's text of each plain scalar, by its exact type (a subclass is _Unusual)
_SCALARS: dict[type, Any] = {
    str: _string,
    int: int.__repr__,
    float: _float,
    bool: lambda o: "true" if o else "false",
    type(None): lambda o: "null",
}


def _container(o: Any, nl: str) -> str:
    """o's text, a list or a dict; nl is a newline and the indent of o's own line."""
    t = type(o)
    inner = nl + " "
    if t is list or t is tuple:
        if not o:
            return "[]"
        if all(type(x) is int for x in o):
            return "[" + inner + ("," + inner).join(map(int.__repr__, o)) + nl + "]"
        return "[" + inner + ("," + inner).join([_text(x, inner) for x in o]) + nl + "]"
    if t is dict:
        if not o:
            return "{}"
        items = []
        for key, x in o.items():
            if type(key) is not str:
                raise _Unusual
            items.append(_string(key) + ": " + _text(x, inner))
        return "{" + inner + ("," + inner).join(items) + nl + "}"
    raise _Unusual


def _text(o: Any, nl: str) -> str:
    scalar = _SCALARS.get(type(o))
    text: str = scalar(o) if scalar is not None else _container(o, nl)
    return text


def with_last_key(text: str, key: str, value: Any) -> str:
    """dumps_indented({**d, key: value}) from text = dumps_indented(d), d a dict without `key` (not
    empty): the text spliced, not d encoded again (the launcher adds the phases to a 36 MB result)."""
    if not (text.startswith("{") and text.endswith("\n}")):
        raise ValueError("not the text of a dict that has items")
    try:
        return text[:-2] + ",\n " + _string(key) + ": " + _text(value, "\n ") + "\n}"
    except (_Unusual, RecursionError):
        raise ValueError(f"{key}: a value json.dumps encodes in its own way") from None
