"""Where a run senses a range scan its scenario did not ask for: wherever a robot speaks alone.

The paper's models take a neighbour's class and theta_d on its word unless the receiver's own readings
refute them (agent/core/paper/witness.py). Without a scan those readings are one nearest point, and a
U robot's false claim of S passes at most of its neighbours: it draws routes, and the carried box,
through a place the box does not fit (docs/security.md, "Class and theta_d witnessed"). With the
default scan every neighbour of each U robot of fig8_doors refutes it. A robot speaking alone on its own
key (a one-robot process, a rogue event's liar) is the one the swarm must not take on its word; the rows
of a packed process are its signer's, so a swarm with no robot alone keeps its start-up as it was (at
100,000 robots the scan is the world's costliest reading: docs/performance.md). So a run with a
robot alone senses the default scan where the scenario's `sensing` names none, and says so in one line;
a scenario's `"scan": false` keeps it without. Honest claims are never refuted, with a scan or without,
so the tree is the same either way.
"""

from __future__ import annotations

import dataclasses

from agent.core.models import plan_model
from sim_world.scenario import Scenario
from sim_world.sensing import default_scan

__all__ = ["witness_scan"]


def witness_scan(scenario: Scenario, alone: bool) -> tuple[Scenario, str | None]:
    """The scenario as a run plans it where robots speak alone (`alone`), and the line saying why it
    senses a scan (None where nothing changed)."""
    if (
        not alone
        or scenario.scan is not None
        or scenario.scan_named
        or plan_model(scenario.cost.model).needs_scan
    ):
        return scenario, None
    scan = default_scan(scenario.comm_range, scenario.obj)
    note = (
        f"robots speak alone: sensing the default range scan ({scan.beams} beams to {scan.max_range:.3f} m), "
        f'so that their neighbours witness the classes they claim; "sensing": {{"scan": false}} in the '
        f"scenario turns it off (docs/security.md)"
    )
    return dataclasses.replace(scenario, scan=scan), note
