"""A third cost model, made in tests/ alone: the proof that agent/core/models.py is a seam.

"toy-squared" plans over the paper's robots, classes and messages, but an edge costs the square of its
range (U ends excluded, as in Table 1): many short hops beat a few long ones, a tree that neither
Table 1 nor the hop metric gives. It registers itself on import; a swarmpath process learns of it from
SWARMPATH_MODELS=toy_model with this folder on PYTHONPATH (tests/test_toy_model.py).
"""

from __future__ import annotations

from agent.core.columns import U_CODE, Bools, Floats
from agent.core.models import register
from agent.core.paper.batch import Frame
from agent.core.paper.columns import Messages
from agent.core.paper.model import EdgeModel
from agent.core.types import CostParams, SafetyClass

NAME = "toy-squared"


def squared(
    u_cls: SafetyClass,
    u_theta: float | None,
    v_cls: SafetyClass,
    v_theta: float | None,
    range_m: float,
    params: CostParams,
) -> float | None:
    if u_cls is SafetyClass.U or v_cls is SafetyClass.U:
        return None
    return params.force * range_m * range_m


def squared_columns(f: Frame, m: Messages, p: CostParams) -> tuple[Floats, Bools]:
    exists: Bools = (f.cls[f.owner] != U_CODE) & (m.cls != U_CODE)
    w: Floats = p.force * f.range * f.range
    return w, exists


TOY = register(
    EdgeModel(
        NAME,
        "robots, an edge costing its range squared (a test's model)",
        squared,
        "toy_model:squared_columns",
    )
)
