"""Which cost model `swarmpath run` plans with (deploy/launch/model_choice.py), from the parsed options:
--model wins, then the scenario's cost.model; --carry where neither names one plans with the swept
model and says so in one line; --carry damps next hops (3 rounds) where the file does not set it, and
says so in one line; without --carry the paper model stays the default, undamped."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from agent.core.models import plan_model
from deploy.cli import build_parser
from deploy.cli import main as cli_main
from deploy.launch.model_choice import CARRY_MODEL, CARRY_NEXT_HOP_EVERY, planned
from sim_world.scenario import load_scenario


def _written(tmp_path: Path, **changes: object) -> str:
    doc = json.loads(Path(_shipped("fig8_doors")).read_text())
    doc.update(changes)
    path = tmp_path / "scenario.json"
    path.write_text(json.dumps(doc))
    return str(path)


def _shipped(name: str) -> str:
    from sim_world.scenario import SCENARIO_DIR

    return str(SCENARIO_DIR / f"{name}.json")


def _choice(argv: list[str]) -> tuple[str, str | None, bool]:
    """The model, the note and whether the model changed, for `swarmpath run ARGV --out x`."""
    model, note, changed, _every = _planned(argv)
    return model, note, changed


def _planned(argv: list[str]) -> tuple[str, str | None, bool, int]:
    """... and the planner's next_hop_every."""
    args = build_parser().parse_args(["run", *argv, "--out", "x"])
    given = load_scenario(args.scenario)
    scenario, choice = planned(given, args.model, args.carry)
    assert scenario.cost.model == choice.model
    return choice.model, choice.note, scenario.cost.model != given.cost.model, scenario.next_hop_every


DAMPED = f"each robot keeps its next hop {CARRY_NEXT_HOP_EVERY} rounds"


def test_carry_plans_with_the_swept_model_where_nothing_names_one() -> None:
    model, note, changed, every = _planned(["fig8_doors", "--carry"])
    assert model == CARRY_MODEL == "swept" and changed and every == CARRY_NEXT_HOP_EVERY == 3
    assert note is not None and note.count("\n") == 1 and "--model paper" in note
    choice, damped = note.split("\n")
    assert "swept" in choice and DAMPED in damped


@pytest.mark.parametrize(
    ("argv", "model"),
    [
        (["fig8_doors"], "paper"),  # the paper model's reproduction: as it was
        (["fig8_doors", "--model", "paper", "--carry"], "paper"),
        (["fig8_doors", "--model", "swept"], "swept"),
        (["fig8_doors", "--model", "swept", "--carry"], "swept"),
    ],
)
def test_the_flag_or_no_carry_keeps_the_model_and_says_nothing(argv: list[str], model: str) -> None:
    got, note, _changed, every = _planned(argv)
    assert got == model
    if "--carry" in argv:  # the flag's model, damped, in one line
        assert every == CARRY_NEXT_HOP_EVERY and note is not None and "\n" not in note and DAMPED in note
    else:
        assert (every, note) == (1, None)


def test_the_scenarios_own_damping_wins_under_carry_none_included(tmp_path: Path) -> None:
    for every in (1, 2):
        path = _written(tmp_path, planner={"next_hop_every": every})
        model, note, _changed, got = _planned([path, "--carry"])
        assert (model, got) == (CARRY_MODEL, every) and note is not None and DAMPED not in note


@pytest.mark.parametrize("named", ["paper", "swept"])
def test_a_scenario_that_names_its_model_keeps_it_under_carry(tmp_path: Path, named: str) -> None:
    cost = {"alpha": 1.0, "force": 1.0, "torque": 0.0, "metric": "euclidean", "model": named}
    path = _written(tmp_path, cost=cost)
    model, note, changed = _choice([path, "--carry"])
    assert (model, changed) == (named, False) and note is not None and "\n" not in note and DAMPED in note
    assert _choice([path, "--carry", "--model", "paper"])[0] == "paper"


def test_damping_in_the_scenario_goes_to_the_carry_model_where_it_has_damping(
    tmp_path: Path, monkeypatch
) -> None:
    path = _written(tmp_path, planner={"next_hop_every": 3})
    model, note, changed = _choice([path, "--carry"])
    assert (model, changed) == (CARRY_MODEL, True)  # its bins keep their next hops too
    monkeypatch.setattr(plan_model(CARRY_MODEL), "damped_next_hop", False)  # a carry model without it
    model, note, changed = _choice([path, "--carry"])
    assert (model, changed) == ("paper", False)
    assert note is not None and "next_hop_every" in note and "\n" not in note


def test_run_prints_the_choice_in_one_line_before_it_refuses(tmp_path: Path, capsys) -> None:
    """The run takes the choice from the same place: its line is printed even when the run is then
    refused (here a box larger than the arena), and nothing is written."""
    path = _written(tmp_path, object={"length": 9.0, "width": 0.2})
    out = tmp_path / "out"
    assert cli_main(["run", path, "--carry", "--transport", "memory", "--out", str(out)]) == 2
    printed = capsys.readouterr()
    assert printed.out.count("\n") == 2 and "planning with the swept model" in printed.out
    assert DAMPED in printed.out.splitlines()[1]
    assert printed.err.count("\n") == 1 and not out.exists()
    argv = ["run", path, "--carry", "--model", "paper", "--transport", "memory", "--out", str(out)]
    assert cli_main(argv) == 2
    printed = capsys.readouterr().out
    assert printed.count("\n") == 1 and DAMPED in printed  # the model is the flag's: only the damping
