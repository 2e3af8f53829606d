"""The launcher's side of rogue events over Zenoh (sim_world/events.py Rogue, RogueStop).

A rogue robot lies with its own credentials, so it must have credentials of its own: a robot that the
scenario turns rogue is laid out alone in its process (identity `robot-<id>`, its own signing key)
whatever the layout packs around it. When the monitor fires `rogue` it kills the robot's agent and
says so on a line; the launcher then starts the liar (agent/liar.py) with that robot's credentials,
and the liar takes the robot's keys once its agent's liveliness token is gone. On `rogue_stop` the
monitor has killed the liar and the world has removed the robot; the launcher makes sure its process
is gone.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Collection, Iterable
from typing import TYPE_CHECKING

from deploy.launch.credentials import agent_cn
from sim_world.events import Event, Rogue, RogueStop

if TYPE_CHECKING:
    from deploy.launch.supervisor import Child, Supervisor

LIAR_MODULE = "agent.liar"
_AGENT_MODULE = "agent.agent_process"
UNSIGNED = (
    "rogue events need the run's credentials (the liar holds its robot's signing key): leave out --insecure"
)


def rogue_ids(events: Iterable[Event]) -> set[int]:
    """The robots that the events turn rogue."""
    return {e.id for e in events if isinstance(e, Rogue)}


def apart(groups: list[list[int]], alone: Collection[int]) -> list[list[int]]:
    """The process groups with each robot of `alone` taken out into a group of its own, right after the
    group it was in (the other groups keep their order)."""
    out: list[list[int]] = []
    for group in groups:
        rest = [i for i in group if i not in alone]
        if rest:
            out.append(rest)
        out.extend([i] for i in group if i in alone)
    return out


def liar_argv(agent_argv: list[str], claim_cost: float) -> list[str]:
    """The liar's command line from the one of the robot's agent process: the same flags and
    credentials, the liar's module, and what it claims."""
    at = agent_argv.index(_AGENT_MODULE)
    return [*agent_argv[:at], LIAR_MODULE, *agent_argv[at + 1 :], "--claim-cost", repr(claim_cost)]


class Rogues:
    """The liars a launcher runs, started and stopped on the monitor's `rogue` and `rogue_stop` lines.

    `agent_argv(cn, ids)` is the launcher's command line of an agent process of identity cn."""

    LINES = (Rogue.action, RogueStop.action)

    def __init__(
        self, sup: Supervisor, agent_argv: Callable[[str, list[int]], list[str]], ready_timeout: float
    ) -> None:
        self.sup = sup
        self.agent_argv = agent_argv
        self.ready_timeout = ready_timeout
        self.liars: dict[int, Child] = {}

    async def on_line(self, kind: str, data: str) -> bool:
        """Handle one of the monitor's lines; False if it is none of ours."""
        if kind not in self.LINES:
            return False
        fields = json.loads(data)
        rid = int(fields["id"])
        if kind == Rogue.action:
            argv = liar_argv(self.agent_argv(agent_cn(0, [rid]), [rid]), float(fields["claim_cost"]))
            child = await self.sup.spawn(f"liar-{rid}", argv)
            self.sup.watch_ready(child, self.ready_timeout)
            self.liars[rid] = child
        else:
            if rid in self.liars:
                await self.sup.stop([self.liars.pop(rid)])
        return True

    def children(self) -> list[Child]:
        return list(self.liars.values())
