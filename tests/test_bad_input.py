"""Every bad input refused the same way: scenario files, inventories and command-line flags.

Generated malformed files (wrong types at every field, huge and non-finite numbers, deep nesting, long
lists, bad events) must end in a ScenarioError or an InventoryError, quickly, with a one-line printable
message; through the CLI, in exit status 2 and one line on stderr. Nothing else: no other exception, no
hang, no memory blow-up.
"""

from __future__ import annotations

import copy
import json
import tempfile
import time
from datetime import timedelta
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.flags import MAX_ROBOTS
from deploy.cli import build_parser
from deploy.cli import main as cli_main
from deploy.hosts.inventory import Inventory, InventoryError, load_inventory, parse_inventory
from sim_world.checks import MAX_COST_FACTOR, MAX_NESTING, MAX_ROUND
from sim_world.events import CloseDoor
from sim_world.fields import printable
from sim_world.outputs import summary
from sim_world.scenario import Scenario, ScenarioError, load_scenario, parse_scenario

SQUARE = [[4.0, 4.0], [6.0, 4.0], [6.0, 6.0], [4.0, 6.0]]
DOOR = [[4.0, 7.0], [6.0, 7.0], [6.0, 7.5], [4.0, 7.5]]
PER_EXAMPLE_S = 2.0  # [s] generous under a loaded machine; a refusal takes milliseconds
GENERATED = settings(
    max_examples=120,
    deadline=timedelta(seconds=PER_EXAMPLE_S),
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    derandomize=True,
)


def scenario() -> dict[str, Any]:
    return {
        "name": "unit",
        "bounds": [0, 0, 10, 10],
        "obstacles": [SQUARE],
        "doors": [{"name": "d1", "polygon": DOOR, "closed": False}],
        "object": {"length": 0.8, "width": 0.4},
        "comm_range": 1.5,
        "robots": [[1, 1, 0], [2, 1, 0.5], [3, 1, -1.0]],
        "goal": 0,
        "start": 2,
        "cost": {"alpha": 2.0, "force": 1.0, "torque": 0.5, "metric": "hops"},
        "events": [
            {"action": "close_door", "door": "d1", "round": 5},
            {"action": "set_loss", "probability": 0.1},
            {"action": "remove_robots", "ids": [1], "round": 7},
            {"action": "add_robots", "robots": [[8, 8, 0]], "round": 7},
        ],
    }


def inventory() -> dict[str, Any]:
    return {
        "swarm": "lab",
        "robot_count": 6,
        "security": {"mode": "tcp"},
        "zenoh": {"lease_ms": 2000},
        "world": {"host": "a"},
        "monitor": {"host": "a"},
        "hosts": [
            {"name": "a", "address": "127.0.0.1", "listen": ["tcp/127.0.0.1:7447"]},
            {"name": "b", "address": "127.0.0.2", "connect": ["a"], "robots": "0-3", "agents_per_process": 2},
            {"name": "r4", "address": "127.0.0.4", "router": False, "connect": ["b", "a"], "robot": 4},
            {"name": "r5", "address": "127.0.0.5", "router": False, "connect": ["a"], "robots": [5]},
        ],
    }


def _paths(value: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every field path in a document (keys and list indices), the document's own () included."""
    out = [prefix]
    if isinstance(value, dict):
        for k, v in value.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(value, list):
        for k, v in enumerate(value):
            out += _paths(v, (*prefix, k))
    return out


def _set(doc: Any, path: tuple[Any, ...], value: Any) -> Any:
    if not path:
        return value
    target = doc
    for k in path[:-1]:
        target = target[k]
    target[path[-1]] = value
    return doc


def _nested(depth: int) -> list[Any]:
    out: list[Any] = []
    for _ in range(depth - 1):
        out = [out]
    return out


LONG_LIST = [0] * (MAX_ROBOTS + 1)  # built once: past every list limit

# Wrong types, huge and non-finite numbers, control characters, deep nesting, long lists.
bad_values = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-3, 12),
    st.integers(min_value=MAX_ROBOTS + 1),
    st.integers(max_value=-(10**6)),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e308, -1e308, 1e300, 1e18, 1e9, float("nan"), float("inf"), 2.5, 10**400, -(10**400)]),
    st.text(max_size=12),
    st.sampled_from(["x\x1b[31m", "a\nb", "\x00", "close_door", "0-999999999", " "]),
    st.builds(_nested, st.integers(MAX_NESTING + 1, 300)),  # deeper: test_json_nested_100000_deep
    st.just(LONG_LIST),
    st.lists(st.one_of(st.integers(-2, 20), st.floats(), st.text(max_size=3)), max_size=5),
    st.dictionaries(st.text(max_size=6), st.integers(-2, 5), max_size=3),
    st.sampled_from([["close_door"], {"action": "close_door"}, [[1, 2, 3]], [1, 2, 3]]),
)

SCENARIO_PATHS = _paths(scenario())
INVENTORY_PATHS = _paths(inventory())


def _refused_cleanly(exc: Exception) -> None:
    text = str(exc)
    assert text and "\n" not in text and printable(text) == text


@GENERATED
@given(path=st.sampled_from(SCENARIO_PATHS), value=bad_values)
def test_a_malformed_scenario_is_a_scenario_error(path, value):
    doc = _set(copy.deepcopy(scenario()), path, value)
    start = time.monotonic()
    try:
        parsed = parse_scenario(doc)
    except ScenarioError as exc:
        _refused_cleanly(exc)
    else:
        assert isinstance(parsed, Scenario)  # some substitutions are valid (a name of "x", a count of 3)
    assert time.monotonic() - start < PER_EXAMPLE_S


bad_events = st.fixed_dictionaries(
    {"action": st.one_of(st.sampled_from(["close_door", "open_door", "remove_robots", "add_robots", "set_loss"]), bad_values)},
    optional={
        "round": bad_values,
        "door": bad_values,
        "ids": bad_values,
        "robots": bad_values,
        "probability": bad_values,
        "extra": bad_values,
    },
)  # fmt: skip


@GENERATED
@given(events=st.lists(bad_events, min_size=1, max_size=4))
def test_bad_events_are_scenario_errors(events):
    doc = scenario()
    doc["events"] = events
    try:
        parse_scenario(doc)
    except ScenarioError as exc:
        _refused_cleanly(exc)


@GENERATED
@given(path=st.sampled_from(INVENTORY_PATHS), value=bad_values)
def test_a_malformed_inventory_is_an_inventory_error(path, value):
    doc = _set(copy.deepcopy(inventory()), path, value)
    start = time.monotonic()
    try:
        parsed = parse_inventory(doc, where="inv.toml", base=Path("/srv"))
    except InventoryError as exc:
        _refused_cleanly(exc)
    else:
        assert isinstance(parsed, Inventory)
    assert time.monotonic() - start < PER_EXAMPLE_S


def test_a_value_nested_5000_deep_anywhere_is_refused():
    deep = _nested(5000)
    for path in SCENARIO_PATHS:
        with pytest.raises(ScenarioError) as info:
            parse_scenario(_set(copy.deepcopy(scenario()), path, deep))
        _refused_cleanly(info.value)
    for path in INVENTORY_PATHS:
        with pytest.raises(InventoryError) as info:
            parse_inventory(_set(copy.deepcopy(inventory()), path, deep), base=Path("/srv"))
        _refused_cleanly(info.value)


@GENERATED
@given(content=st.one_of(st.binary(max_size=200), st.text(max_size=200), st.just("1" * 5000)))
def test_any_bytes_in_a_file_are_a_scenario_error_or_a_scenario(content):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "f.json"
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content, encoding="utf-8", errors="surrogatepass")
        with pytest.raises(ScenarioError) as info:
            load_scenario(path)
        _refused_cleanly(info.value)


def test_the_base_documents_are_valid():
    assert isinstance(parse_scenario(scenario()), Scenario)
    assert isinstance(parse_inventory(inventory(), base=Path("/srv")), Inventory)


# --- each case that broke, through the real command (in-process) ------------------------------------------


def _with(**changes: Any) -> dict[str, Any]:
    doc = scenario()
    for dotted, value in changes.items():
        keys = [int(k) if k.isdigit() else k for k in dotted.split("__")]
        _set(doc, tuple(keys), value)
    return doc


CLI_CASES = [
    (_with(bounds=[-1e300, -1e300, 1e300, 1e300]), "bounds[0]: expected a number |x| <= 1e+06, got -1e+300"),
    (_with(cost__force=1e308), "cost.force: expected a number at most 1e+06, got 1e+308"),
    (_with(cost__alpha=MAX_COST_FACTOR * 2), "cost.alpha: expected a number at most 1e+06"),
    (_with(events__0__action=["close_door"]), "events[0].action: expected one of"),
    (
        _with(robots={"count": 10**9, "seed": 1}),
        "robots.count: expected an integer <= 100000, got 1000000000",
    ),
    (_with(events__0__round=10**18), f"events[0].round: expected an integer <= {MAX_ROUND}"),
    (_with(comm_range=1e300), "comm_range: expected a number at most 1e+07, got 1e+300"),
    (_with(robots=[[1, 1, 0]] * (MAX_ROBOTS + 1)), "robots: expected at most 100000 [x, y, heading]"),
    (
        _with(
            bounds=[0, 0, 1, 1],
            obstacles=[],
            doors=[],
            events=[],
            comm_range=5,
            robots={"count": 5000, "seed": 1},
        ),
        "comm_range: expected at most 5000000 pairs of robots within comm_range, got 12497500",
    ),
    (_with(events__2__ids=[10**12]), "events[2].ids[0]: expected a robot id < 100000"),
    (_with(name=_nested(100)), "expected lists and objects nested at most 16 deep"),
    (_with(doors=[{"name": "a\x1b[2J", "polygon": DOOR}] * 2), "duplicate door name 'a\\x1b[2J'"),
    (_with(transport={"speed": 0}), "transport.speed: expected a positive number, got 0"),
    (_with(transport={"speed": 1e9}), "transport.speed: expected at most 1.41421 m per round"),
    (_with(transport={"speed": 0.1, "start_round": -3}), "transport.start_round: expected an integer >= 0"),
    (_with(transport={"speed": 0.1, "make_way": 3}), "transport.make_way: expected true or false, got 3"),
    (
        _with(transport={"speed": 0.1}, object={"length": 20, "width": 11}),
        "transport: the object (20 x 11 m) does not fit in the 10 x 10 m arena",
    ),
]


@pytest.mark.parametrize(("doc", "expected"), CLI_CASES)
def test_each_reported_case_exits_2_with_one_line(doc, expected, tmp_path, capsys):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    code = cli_main(["run", str(path), "--out", str(tmp_path / "out"), "--transport", "memory"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("swarmpath: error: bad.json: "), err
    assert expected in err
    assert "\x1b" not in err and not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "text", ["[" * 100_000 + "]" * 100_000, '{"name": ' + "[" * 100_000 + "]" * 100_000 + "}"]
)
def test_json_nested_100000_deep_is_refused(text, tmp_path, capsys):
    path = tmp_path / "deep.json"
    path.write_text(text)
    assert cli_main(["run", str(path), "--out", str(tmp_path / "o"), "--transport", "memory"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("swarmpath: error: ") and err.count("\n") == 1
    assert err.endswith(f"deep.json: invalid JSON: lists and objects nested deeper than {MAX_NESTING}\n")


def test_a_file_too_big_is_refused_before_it_is_read(tmp_path, monkeypatch):
    import sim_world.scenario

    monkeypatch.setattr(sim_world.scenario, "MAX_FILE_BYTES", 100)
    path = tmp_path / "big.json"
    path.write_text(json.dumps(scenario()))
    with pytest.raises(ScenarioError, match="expected a file of at most 100 bytes"):
        load_scenario(path)


def test_a_control_character_in_the_file_name_is_escaped(tmp_path, capsys):
    path = tmp_path / "a\x1b[31m\n.json"
    path.write_text(json.dumps(_with(cost__force=1e308)))
    assert cli_main(["run", str(path), "--out", str(tmp_path / "o"), "--transport", "memory"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("swarmpath: error: a\\x1b[31m\\n.json: cost.force") and err.count("\n") == 1


def test_names_are_printed_escaped_in_progress_and_summary_lines():
    assert CloseDoor("west\x1b[0m").describe() == "close door west\\x1b[0m"
    line = summary(
        {"scenario": "evil\x07\n", "status": "converged", "reason": None, "converged": True, "rounds": 3, "robots": [],
         "path": [], "messages": 0, "bytes": 0, "wall_s": 0.0}
    )  # fmt: skip
    assert line.startswith("evil\\x07\\n: converged") and "\n" not in line
    failed = summary({"scenario": "evil\x07", "status": "failed", "reason": "agents-1\x1b exited"})
    assert failed == "evil\\x07: FAILED: agents-1\\x1b exited"
    assert printable("plain name") == "plain name"


# --- inventories through the file reader ------------------------------------------------------------------


INVENTORY_TEXT = """
swarm = "lab"
security = {{ mode = "tcp" }}
[[hosts]]
name = "a"
address = "127.0.0.1"
robots = {robots}
"""


@pytest.mark.parametrize(
    ("robots", "expected"),
    [
        ('"0-999999999"', 'hosts[0].robots: expected robot ids < 100000, got "0-999999999"'),
        ("1e9", "hosts[0].robots: expected a robot id"),
        ("[" * 30 + "]" * 30, "expected arrays and tables nested at most 16 deep"),
        ("[" * 100_000 + "]" * 100_000, "invalid TOML: arrays and tables nested deeper than 16"),
    ],
)
def test_inventory_files_are_bounded(robots, expected, tmp_path):
    path = tmp_path / "inv.toml"
    path.write_text(INVENTORY_TEXT.format(robots=robots))
    start = time.monotonic()
    with pytest.raises(InventoryError) as info:
        load_inventory(path)
    assert time.monotonic() - start < PER_EXAMPLE_S
    assert expected.replace('"', "'") in str(info.value).replace('"', "'")
    _refused_cleanly(info.value)


@pytest.mark.parametrize(
    ("field", "value", "expected"),
    [
        ("robot_count", 10**9, "robot_count: expected an integer <= 100000"),
        ("zenoh.lease_ms", 10**40, "zenoh.lease_ms: expected an integer <= 3600000, got about 10^40"),
        ("hosts.1.agents_per_process", 10**6, "agents_per_process: expected an integer <= 100000"),
    ],
)
def test_inventory_numbers_are_bounded(field, value, expected):
    doc = inventory()
    _set(doc, tuple(int(k) if k.isdigit() else k for k in field.split(".")), value)
    with pytest.raises(InventoryError, match=expected.replace("^", r"\^")):
        parse_inventory(doc, base=Path("/srv"))


# --- flags ------------------------------------------------------------------------------------------------

RUN = ["run", "fig5_simple", "--out", "o"]


@pytest.mark.parametrize(
    ("argv", "flag"),
    [
        ([*RUN, "--agents-per-process", "0"], "--agents-per-process"),
        ([*RUN, "--agents-per-process", "-3"], "--agents-per-process"),
        ([*RUN, "--period", "nan"], "--period"),
        ([*RUN, "--timeout", "nan"], "--timeout"),
        ([*RUN, "--repeat", "nan"], "--repeat"),
        ([*RUN, "--repeat", "-1"], "--repeat"),
        ([*RUN, "--repeat", "inf"], "--repeat"),
        ([*RUN, "--max-wait", "nan"], "--max-wait"),
        ([*RUN, "--max-rounds", "0"], "--max-rounds"),
        (["agents", "--ids", "0-99999999999"], "--ids"),
        (["agents", "--ids", "0-3", "--agents-per-process", "0"], "--agents-per-process"),
        (["agent", "--id", "-1"], "--id"),
        (["monitor", "--max-wait", "-1"], "--max-wait"),
        (["monitor", "--start-timeout", "nan"], "--start-timeout"),
        (["certs", "--inventory", "x", "--days", "0"], "--days"),
        (["host", "--inventory", "x", "--name", "a", "--period", "inf"], "--period"),
        (["host", "--inventory", "x", "--name", "a", "--max-wait", "0"], "--max-wait"),
        (["record", "--out", "x", "--duration", "nan"], "--duration"),
        (["inject", "loss", "nan"], "P"),
        (["inject", "loss", "0.5", "--seed", "-1"], "--seed"),
        (["inject", "add", "nan", "0", "0"], "x"),
        (["inject", "kill", "-1"], "ID"),
        (["inject", "kill", "1", "--wait", "inf"], "--wait"),
        (["inject", "delay", "inf"], "MS"),
        (["inject", "object", "0", "0.1"], "LENGTH"),
        (["inject", "object", "0.3", "nan"], "WIDTH"),
        (["sweep", "alpha", "fig5_simple", "--out", "o", "--jobs", "0"], "--jobs"),
    ],
)
def test_a_bad_flag_is_a_usage_error(argv, flag, capsys):
    with pytest.raises(SystemExit) as info:
        build_parser().parse_args(argv)
    assert info.value.code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"argument {flag}" in last and "expected" in last or "bad id range" in last, last


@pytest.mark.parametrize(
    "claims, says",
    [
        (
            {"claim_class": None, "claim_theta": 0.3},
            "--claim-theta: given with --claim-class SM and only then",
        ),
        (
            {"claim_class": "S", "claim_theta": 0.3},
            "--claim-theta: given with --claim-class SM and only then",
        ),
        (
            {"claim_class": "SM", "claim_theta": None},
            "--claim-theta: given with --claim-class SM and only then",
        ),
        ({"claim_class": "SM", "claim_theta": 4.0}, "--claim-theta: expected a number at most"),
    ],
)
def test_inject_rogues_lie_about_class_and_theta_is_checked_before_anything_starts(claims, says, capsys):
    """`inject rogue N C --claim-class/--claim-theta`: the scenario file's rules, one line, exit 2."""
    import argparse

    from deploy.launch.rogue import _inject_rogue_command

    assert _inject_rogue_command(argparse.Namespace(**claims)) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"inject: {says}") and "\n" not in err, err


@pytest.mark.parametrize("path", [("comm_range",), ("robots", 0, 0), ("object", "length")])
def test_an_integer_past_floats_range_is_one_line_not_an_overflow(path):
    """JSON's integers have no bound: 10**400 has no float, and used to raise OverflowError."""
    for huge in (10**400, -(10**400)):
        doc = _set(copy.deepcopy(scenario()), path, huge)
        with pytest.raises(ScenarioError) as err:
            parse_scenario(doc)
        _refused_cleanly(err.value)
        assert "expected a finite number" in str(err.value)
