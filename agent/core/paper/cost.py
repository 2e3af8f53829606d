"""Edge cost w(u, v) of moving the object from robot u to its neighbour v (eq. 2, Table 1, note 4)."""

from __future__ import annotations

import math
from collections.abc import Callable

from agent.core.geometry import delta
from agent.core.types import CostParams, Metric, SafetyClass

# Orientation differences below this are the float noise of turning angles between robots' frames
# (two robots along one straight wall): they count as no rotation at all, so such paths cost exactly
# what the geometry says.
ANGLE_NOISE = 1e-9  # [rad]

# Enum members as module constants: looking one up on its class is a slow attribute lookup.
_S, _U, _HOPS = SafetyClass.S, SafetyClass.U, Metric.HOPS
_HALF_PI = math.pi / 2.0

# w(u, v) from (u's class, u's theta_d, v's class, v's theta_d in u's frame, the range [m], the
# parameters): Table 1 (edge_cost), or another model over robots' classes (agent/core/paper/model.py)
EdgeCost = Callable[[SafetyClass, float | None, SafetyClass, float | None, float, CostParams], float | None]


def edge_cost(
    u_cls: SafetyClass,
    u_theta_d: float | None,
    v_cls: SafetyClass,
    v_theta_d: float | None,
    range_m: float,
    params: CostParams,
) -> float | None:
    """w(u, v), or None when the edge is not traversable (either end U).

    Both orientations are in the same frame (u's, in the agent). The table is directed: w(u, v) and
    w(v, u) differ between S and SM.
    """
    if u_cls is _U or v_cls is _U:
        return None
    d = 1.0 if params.metric is _HOPS else range_m  # d(u, v): the range [m], or 1 per hop
    F, tau, alpha = params.force, params.torque, params.alpha
    if v_cls is _S:  # S->S and SM->S: free rotation, no control penalty
        return F * d
    if u_cls is _S:  # S->SM: the object's heading at u is unknown, assume the worst case
        return alpha * F * d + tau * _HALF_PI
    assert u_theta_d is not None and v_theta_d is not None, "an SM robot always has theta_d"
    theta_delta = delta(u_theta_d, v_theta_d)
    if theta_delta < ANGLE_NOISE:
        theta_delta = 0.0
    return alpha * F * d + tau * theta_delta
