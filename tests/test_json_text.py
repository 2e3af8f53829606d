"""sim_world/json_text.py: result.json's text reads back as json.dumps's value (where JSON has a
number for it), and a key spliced onto it is the text of the dict with that key."""

from __future__ import annotations

import enum
import json
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_world.json_text import dumps_indented, with_last_key

scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**63), 2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
)
values = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=5),
        st.lists(st.integers(-5, 10**6), max_size=6),
        st.lists(inner, max_size=3).map(tuple),
        st.dictionaries(st.text(max_size=5), inner, max_size=5),
    ),
    max_leaves=40,
)


def _as_json_reads_it(value):
    """json.dumps's value read back, with null for a number JSON has not (NaN, the infinities)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, (list, tuple)):
        return [_as_json_reads_it(x) for x in value]
    if isinstance(value, dict):
        return {json.loads(json.dumps({k: 0})).popitem()[0]: _as_json_reads_it(x) for k, x in value.items()}
    return value


@settings(max_examples=300, deadline=None)
@given(value=values)
def test_random_values_read_back_as_json_reads_them(value):
    assert json.loads(dumps_indented(value)) == _as_json_reads_it(value)


class Colour(enum.IntEnum):
    RED = 1


def test_numpy_enums_and_keys_that_are_not_strings_read_back_as_json_dumps_writes_them():
    odd = [
        {"a": np.float64(0.1), "b": [Colour.RED, True]},
        {1: "int key", 2.5: [1, 2]},
        ['é\u2028\n"\\', -0.0, 10**18],
        {"nested": [[], {}, [[1, 2], [3.5]], (1, (2, 3))]},
    ]
    for value in odd:
        assert json.loads(dumps_indented(value)) == json.loads(json.dumps(value))
    assert json.loads(dumps_indented([math.inf, -math.inf, math.nan])) == [None, None, None]
    assert json.loads(dumps_indented({"n": np.int64(7), "a": np.arange(3)})) == {"n": 7, "a": [0, 1, 2]}


def test_a_result_of_a_shipped_world_reads_back_whole():
    from deploy.launch.memory.lockstep import run_memory
    from sim_world.scenario import load_scenario
    from sim_world.world import World

    world = World(load_scenario("fig8_doors"))
    outcome = run_memory(world, world.scenario.mission)
    result = outcome.result(world)
    assert json.loads(dumps_indented(result)) == json.loads(json.dumps(result))


@settings(max_examples=60, deadline=None)
@given(st.dictionaries(st.text(max_size=4), values, min_size=1), values)
def test_a_key_spliced_on_is_the_text_of_the_dict_with_it(d, value):
    d.pop("phases", None)
    if not d:
        d = {"a": 1}
    assert with_last_key(dumps_indented(d), "phases", value) == dumps_indented({**d, "phases": value})
