"""result.json's text: orjson's, indented by two spaces, and the launcher's key spliced onto it.

The json module encodes an indented text in Python (its C encoder has no indent), and a run writes its
result.json twice (the monitor, then the launcher with the phases; 40 MB at 100,000 robots, every
neighbour id on its own line): seconds at 100,000 robots, where orjson takes a tenth of one.
What a JSON reader sees is json.dumps's value, except where JSON itself has no number: NaN and the
infinities are null. Keys that are not strings are written as their text, as json.dumps writes them;
a value neither knows (an object, an integer wider than 64 bits) is a TypeError.
"""

from __future__ import annotations

from typing import Any

import orjson

_OPTIONS = orjson.OPT_INDENT_2 | orjson.OPT_NON_STR_KEYS | orjson.OPT_SERIALIZE_NUMPY


def dumps_indented(value: Any) -> bytes:
    """value as indented JSON text (UTF-8)."""
    return orjson.dumps(value, option=_OPTIONS)


def with_last_key(text: bytes, key: str, value: Any) -> bytes:
    """dumps_indented({**d, key: value}) from text = dumps_indented(d), d a dict without `key` (not
    empty): the text spliced, not d encoded again (the launcher adds the phases to a 40 MB result)."""
    if not (text.startswith(b"{") and text.endswith(b"\n}")):
        raise ValueError("not the text of a dict that has items")
    # one level deeper: a JSON text holds no raw newline but those between its items
    inner = dumps_indented(value).replace(b"\n", b"\n  ")
    return text[:-2] + b",\n  " + orjson.dumps(key) + b": " + inner + b"\n}"
