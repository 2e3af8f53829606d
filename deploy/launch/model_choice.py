"""Which cost model a `swarmpath run` plans with: decided here, once, from the flags and the scenario.

`--model NAME` wins; else the scenario's `cost.model`. A run that carries the object (`--carry`) where
neither names a model plans with the registry's CARRY_MODEL: the paper model's plan does not check the
rectangle the box covers on its way between two robots, so the object it guides stops where that move
would touch (docs/transport.md, "Measured"). A carrying run also keeps each next hop CARRY_NEXT_HOP_EVERY
rounds (the paper's damping, `planner.next_hop_every`; docs/self-stabilization.md) where the file does not
set it and the model damps: moving robots make next hops flap, and the object follows them. Without
`--carry` nothing changes: the paper model stays the default, its reproduction as it was.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from agent.core.models import CARRY_MODEL, plan_model
from sim_world.scenario import Scenario

__all__ = ["CARRY_MODEL", "CARRY_NEXT_HOP_EVERY", "ModelChoice", "choose_model", "planned"]

CARRY_NEXT_HOP_EVERY = 3  # [rounds] the paper switched next hops every three rounds (reading note 11)


@dataclass(frozen=True)
class ModelChoice:
    model: str  # the registered cost model the run plans with (agent/core/models.py)
    note: str | None = None  # one line for the user where the run chose it for them


def choose_model(scenario: Scenario, flag: str | None, carry: bool) -> ModelChoice:
    """The model of a run of `scenario` with `--model flag` (None: not given) and `--carry` or not."""
    if flag is not None:
        return ModelChoice(flag)
    if not carry or scenario.model_named:
        return ModelChoice(scenario.cost.model)
    if scenario.next_hop_every > 1 and not plan_model(CARRY_MODEL).damped_next_hop:
        # a damping the carry model lacks: the file asks for its own model
        return ModelChoice(
            scenario.cost.model,
            f"--carry: planning with the {scenario.cost.model} model, whose planner.next_hop_every "
            f"({scenario.next_hop_every}) the scenario sets; its plan does not check the rectangle the box "
            f"covers between two robots, so the object may stop where such a move would touch",
        )
    return ModelChoice(
        CARRY_MODEL,
        f"--carry: planning with the {CARRY_MODEL} model (the scenario names no cost.model): the paper "
        f"model's plan does not check the rectangle the box covers between two robots, and its object stops "
        f"where such a move would touch; --model paper carries it along the paper model's tree",
    )


def planned(scenario: Scenario, flag: str | None, carry: bool) -> tuple[Scenario, ModelChoice]:
    """The scenario as the run plans it (with the chosen model) and the choice."""
    choice = choose_model(scenario, flag, carry)
    if choice.model != scenario.cost.model:
        scenario = scenario.with_model(choice.model)
    if carry and not scenario.damping_named and plan_model(choice.model).damped_next_hop:
        scenario = dataclasses.replace(scenario, next_hop_every=CARRY_NEXT_HOP_EVERY)
        damped = (
            f"--carry: each robot keeps its next hop {CARRY_NEXT_HOP_EVERY} rounds (the paper's damping; the "
            f"scenario's planner.next_hop_every sets it, 1 for none)"
        )
        choice = dataclasses.replace(
            choice, note=damped if choice.note is None else f"{choice.note}\n{damped}"
        )
    return scenario, choice
