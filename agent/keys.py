"""Every Zenoh key expression swarmpath uses, built in one place (docs/protocol.md describes them).

All keys live under `swarmpath/<swarm>/`, so several swarms can share one router. Robot ids are decimal.
"""

from __future__ import annotations

import re

ROOT = "swarmpath"
_SWARM_NAME = re.compile(r"[A-Za-z0-9_-]+")
DEFAULT_SWARM = "default"


class Keys:
    """The key expressions of one swarm."""

    def __init__(self, swarm: str = DEFAULT_SWARM) -> None:
        if not _SWARM_NAME.fullmatch(swarm):
            raise ValueError(f"swarm name must match [A-Za-z0-9_-]+, got {swarm!r}")
        self.swarm = swarm
        self.base = f"{ROOT}/{swarm}"

    # --- written by agents ---------------------------------------------------------------------------
    def state(self, rid: int) -> str:
        """The per-round state message (agent/core/wire.py, <= 24 bytes)."""
        return f"{self.base}/state/{rid}"

    def report(self, rid: int) -> str:
        """The agent's report for observers (msgpack map)."""
        return f"{self.base}/report/{rid}"

    def alive(self, rid: int) -> str:
        """Liveliness token of a running agent."""
        return f"{self.base}/alive/{rid}"

    @property
    def report_all(self) -> str:
        return f"{self.base}/report/*"

    @property
    def alive_all(self) -> str:
        return f"{self.base}/alive/*"

    # --- served by the world service -----------------------------------------------------------------
    def sense(self, rid: int) -> str:
        """Queryable and push channel of robot rid's sensor reading, in its own frame."""
        return f"{self.base}/world/sense/{rid}"

    @property
    def sense_all(self) -> str:
        return f"{self.base}/world/sense/*"

    @property
    def mission(self) -> str:
        return f"{self.base}/world/mission"

    @property
    def truth(self) -> str:
        """Ground truth: for observers (the monitor) only, never for agents."""
        return f"{self.base}/world/truth"

    @property
    def start(self) -> str:
        """Queryable and push channel of the swarm's run state (started or not)."""
        return f"{self.base}/world/start"

    @property
    def events(self) -> str:
        """The world publishes here after every change (door, robot added or removed, start)."""
        return f"{self.base}/world/events"

    def admin(self, op: str) -> str:
        """World administration requests: start, door, add, remove."""
        return f"{self.base}/world/admin/{op}"

    @property
    def admin_all(self) -> str:
        return f"{self.base}/world/admin/*"

    # --- fault-injection hook ------------------------------------------------------------------------
    def control(self, rid: int) -> str:
        """Per-agent control: message loss, extra delay, stop (docs/protocol.md)."""
        return f"{self.base}/control/{rid}"


def robot_id(key: str) -> int:
    """The robot id at the end of a per-robot key such as swarmpath/s/state/12."""
    tail = key.rsplit("/", 1)[-1]
    if not tail.isdigit():
        raise ValueError(f"no robot id at the end of {key!r}")
    return int(tail)
