"""Cost models from outside the package: the environment variable SWARMPATH_MODELS names their modules
(comma-separated), imported at the first model lookup of every process (agent/core/models.py), children
included since they inherit it. agent/core reads no environment: this module gives it the names.

Imported by agent/protocol/messages.py, which every process uses before it meets a model's name (a mission, a
scenario, a report), and by the --model flag.
"""

from __future__ import annotations

import os

from agent.core.models import set_plugin_source

VARIABLE = "SWARMPATH_MODELS"


def from_environment() -> tuple[str, ...]:
    """The modules SWARMPATH_MODELS names."""
    return tuple(m.strip() for m in os.environ.get(VARIABLE, "").split(",") if m.strip())


set_plugin_source(from_environment)
