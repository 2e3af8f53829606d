"""A run where robots speak alone senses the default range scan (deploy/launch/witness_scan.py), so that
a U robot's false claim of S is refuted by its neighbours' own readings (docs/security.md, "Class and
theta_d witnessed"): the issue's attack on fig8_doors as shipped, in memory through `swarmpath run`."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import pytest

from deploy.cli import main
from deploy.launch.run import _speaks_alone
from deploy.launch.witness_scan import witness_scan
from sim_world.scenario import load_scenario, parse_scenario
from sim_world.sensing import default_scan

U_ROBOT = 31  # fig8_doors: 0.064 m from a wall
CLAIM = 1.1804848929310978  # its cheapest neighbour's reference cost


def test_a_scan_is_added_only_where_a_robot_speaks_alone_and_the_file_names_none() -> None:
    plain = load_scenario("fig8_doors")
    assert witness_scan(plain, alone=False) == (plain, None)
    scanned, note = witness_scan(plain, alone=True)
    assert scanned.scan == default_scan(plain.comm_range, plain.obj)
    assert note is not None and "robots speak alone" in note and '"scan": false' in note
    assert dataclasses.replace(scanned, scan=None) == plain  # nothing else changes
    off = parse_scenario(plain.to_json() | {"sensing": {"scan": False}})
    assert witness_scan(off, alone=True) == (off, None)
    own = parse_scenario(plain.to_json() | {"sensing": {"scan": {"beams": 12}}})
    assert witness_scan(own, alone=True) == (own, None)
    swept = plain.with_model("swept")
    assert witness_scan(swept, alone=True) == (swept, None)


@pytest.mark.parametrize(
    ("per_process", "rogue", "alone"),
    [(1, False, True), (None, False, False), (50, False, False), (None, True, True), (50, True, True)],
)
def test_who_speaks_alone(per_process: int | None, rogue: bool, alone: bool) -> None:
    data = load_scenario("fig8_doors").to_json()
    if rogue:
        data["events"] = [{"action": "rogue", "id": U_ROBOT, "claim_cost": CLAIM}]
    args = argparse.Namespace(transport="zenoh", agents_per_process=per_process)
    assert _speaks_alone(args, parse_scenario(data)) is alone
    if not rogue:
        assert _speaks_alone(argparse.Namespace(transport="memory"), parse_scenario(data)) is False


def _lie(
    tmp_path: Path, sensing: dict[str, object] | None, capsys: pytest.CaptureFixture[str]
) -> tuple[dict, str]:
    data = load_scenario("fig8_doors").to_json()
    if sensing is not None:
        data["sensing"] = sensing
    data["events"] = [
        {"action": "rogue", "id": U_ROBOT, "claim_cost": CLAIM, "claim_class": "S"},
        {"action": "rogue_stop", "id": U_ROBOT},
    ]
    path = tmp_path / "lie.json"
    path.write_text(json.dumps(data))
    out = tmp_path / "out"
    main(["run", str(path), "--transport", "memory", "--out", str(out)])
    return json.loads((out / "result.json").read_text()), capsys.readouterr().out


def test_a_u_robots_claim_of_s_on_fig8_as_shipped_is_refused_by_every_neighbour(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    result, printed = _lie(tmp_path, None, capsys)
    assert "sensing the default range scan" in printed
    lied = result["events"][0]
    assert all(hop != U_ROBOT for i, _, hop in lied["snapshot"] if i != U_ROBOT)
    assert U_ROBOT not in result["path"]
    assert result["totals"]["bad_reasons"]["class_witness"] > 0


def test_without_the_scan_the_lie_draws_routes_through_the_u_robot(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The limit docs/security.md states: a file that turns the scan off leaves the nearest point alone
    as witness, and most of robot 31's neighbours cannot refute it."""
    result, printed = _lie(tmp_path, {"scan": False}, capsys)
    assert "sensing the default range scan" not in printed
    lied = result["events"][0]
    assert any(hop == U_ROBOT for i, _, hop in lied["snapshot"] if i != U_ROBOT)
