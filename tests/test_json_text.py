"""sim_world/json_text.py dumps_indented is json.dumps(value, indent=1), text for text."""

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
    st.integers(-(2**70), 2**70),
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


@settings(max_examples=300, deadline=None)
@given(value=values)
def test_the_text_of_random_values_is_json_dumps(value):
    assert dumps_indented(value) == json.dumps(value, indent=1)


class Colour(enum.IntEnum):
    RED = 1


def test_what_it_does_not_know_json_dumps_does():
    odd = [
        {"a": np.float64(0.1), "b": [Colour.RED, True]},
        {1: "int key", None: 2, 2.5: [1, 2]},
        ['é\u2028\n"\\', -0.0, math.inf, -math.inf, math.nan, 10**40],
        {"nested": [[], {}, [[1, 2], [3.5]], (1, (2, 3))]},
    ]
    for value in odd:
        assert dumps_indented(value) == json.dumps(value, indent=1)


def test_a_result_of_a_shipped_world_is_written_as_json_dumps_writes_it():
    from deploy.launch.memory.lockstep import run_memory
    from sim_world.scenario import load_scenario
    from sim_world.world import World

    world = World(load_scenario("fig8_doors"))
    outcome = run_memory(world, world.scenario.mission)
    result = outcome.result(world)
    assert dumps_indented(result) == json.dumps(result, indent=1)


@settings(max_examples=60, deadline=None)
@given(st.dictionaries(st.text(max_size=4), values, min_size=1), values)
def test_a_key_spliced_on_is_the_text_of_the_dict_with_it(d, value):
    d.pop("phases", None)
    if not d:
        d = {"a": 1}
    assert with_last_key(dumps_indented(d), "phases", value) == json.dumps({**d, "phases": value}, indent=1)
