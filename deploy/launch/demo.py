"""The demo's embedded scenario: the Fig. 6-like world of fig6_complex with 200 robots placed at random.

Fewer robots than fig6_complex (339) so that one OS process per robot fits this machine, with a
longer communication range to keep the swarm connected; goal and start sit where fig6's do.
"""

from __future__ import annotations

import json
from typing import Any

from sim_world.scenario import SCENARIO_DIR

DEMO_ROBOTS = 200


def demo_scenario() -> dict[str, Any]:
    data: dict[str, Any] = json.loads((SCENARIO_DIR / "fig6_complex.json").read_text())
    data.update(
        name="demo_fig6_200",
        comm_range=1.4,  # [m]
        robots={"count": DEMO_ROBOTS, "seed": 1, "min_separation": 0.15},
        goal=184,  # the robot nearest fig6_complex's goal (11.05, 4.57)
        start=69,  # the robot nearest fig6_complex's start (1.12, 4.40)
    )
    return data
