"""A rogue event's lie about its class and theta_d (sim_world/events.py Rogue, docs/security.md "Class
and theta_d witnessed"): the scenario format's optional `claim_class` ("S" or "SM") and, with "SM"
and only then, `claim_theta` [rad] in the rogue's own frame, 0 <= claim_theta < pi."""

from __future__ import annotations

import math
from typing import Any

from agent.core.types import SafetyClass
from sim_world.checks import ScenarioError, non_negative
from sim_world.fields import describe

FIELDS = frozenset({"claim_class", "claim_theta"})


def parse_claims(item: dict[str, Any], where: str) -> dict[str, Any]:
    """The Rogue fields of a scenario file's event `item` (none when it lies about its cost only)."""
    out: dict[str, Any] = {}
    cls_name = item.get("claim_class")
    if cls_name is not None:
        if cls_name not in ("S", "SM"):
            raise ScenarioError(f"{where}.claim_class", f'expected "S" or "SM", got {describe(cls_name)}')
        out["claim_class"] = SafetyClass(cls_name)
    if ("claim_theta" in item) != (cls_name == "SM"):
        raise ScenarioError(f"{where}.claim_theta", 'given with claim_class "SM" and only then')
    if cls_name == "SM":
        theta = out["claim_theta"] = non_negative(item["claim_theta"], f"{where}.claim_theta", math.pi)
        if theta >= math.pi:
            raise ScenarioError(f"{where}.claim_theta", f"expected 0 <= claim_theta < pi, got {theta:g}")
    return out


def claims_json(claim_class: SafetyClass | None, claim_theta: float | None) -> dict[str, Any]:
    out: dict[str, Any] = {} if claim_class is None else {"claim_class": claim_class.value}
    return out if claim_theta is None else {**out, "claim_theta": claim_theta}


def describe_claims(claim_class: SafetyClass | None, claim_theta: float | None) -> str:
    """ ", class SM, theta_d 0.3 rad" (empty for a lie about the cost only)."""
    lie = "" if claim_class is None else f", class {claim_class.value}"
    return lie if claim_theta is None else f"{lie}, theta_d {claim_theta:g} rad"
