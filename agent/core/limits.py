"""The bounds shared by the decoders of agent/ and the scenario format of sim_world/checks.py.

Defined once here, below both (sim_world may import agent, agent never imports sim_world), so that a
mission, a reading or a state message the decoders take is one a scenario could have produced.
docs/scenario-format.md ("Limits") and docs/protocol.md list them.
"""

from __future__ import annotations

import math

MAX_ROBOTS = 100_000  # robots in one swarm, and every id ever used: robot ids are 0..MAX_ROBOTS - 1
MAX_DISTANCE = 1e7  # [m] comm_range (so every sensed range), the object's length and width
MAX_COST_FACTOR = 1e6  # alpha, force, torque
MAX_BEAMS = 3600  # beams of a range scan: a tenth of a degree apart
# A round number in a report or report batch (int32, as a batch's columns carry it): 2.1e9 rounds, 25
# days at a thousand rounds a second; state messages carry rounds as counters that wrap (agent/core/wire.py)
MAX_ROUND = 2**31 - 1

# The costliest edge the limits allow: S->SM, alpha * F * d + tau * pi/2 (agent/core/paper/cost.py), and a
# path visits each robot at most once.
MAX_EDGE_COST = MAX_COST_FACTOR * MAX_COST_FACTOR * MAX_DISTANCE + MAX_COST_FACTOR * math.pi / 2
MAX_PATH_COST = (MAX_ROBOTS - 1) * MAX_EDGE_COST  # about 1e24

# The largest cost a state message may carry. Well above every real path (MAX_PATH_COST), so that a
# cost still counting up through stale routes (the plain rule, a region cut off from the goal) is not
# refused for a long while; small enough that any sum of a few of them stays far from inf.
MAX_COST = 1e30
