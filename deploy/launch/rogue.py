"""The launcher's side of rogue events over Zenoh (sim_world/events.py Rogue, RogueStop).

A rogue robot lies with its own credentials, so it must have credentials of its own: a robot that the
scenario turns rogue is laid out alone in its process (identity `robot-<id>`, its own signing key)
whatever the layout packs around it. When the monitor fires `rogue` it kills the robot's agent and
says so on a line; the launcher then starts the liar (agent/run/liar.py) with that robot's credentials,
and the liar takes the robot's keys once its agent's liveliness token is gone. On `rogue_stop` the
monitor has killed the liar and the world has removed the robot; the launcher makes sure its process
is gone.

`swarmpath inject --run DIR rogue N C [--for S]` does the same by hand against a running swarm
(inject_rogue): it kills N's agent, runs the liar with N's credentials from the run's folder until
--for S has passed or it is stopped, then stops it and has the world remove N. It refuses a robot
that shares its process with others: their credentials are the process's, not the robot's.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from collections.abc import Callable, Collection, Iterable
from typing import IO, TYPE_CHECKING

from deploy.launch.credentials import ROSTER_FILE, RunCredentials, agent_cn, read_run
from deploy.launch.supervisor import LaunchError, Supervisor, python_argv
from sim_world import rogue_claims
from sim_world.checks import ScenarioError
from sim_world.events import Event, Rogue, RogueStop

if TYPE_CHECKING:
    from agent.protocol.keys import Keys
    from agent.zenoh.hub import Hub
    from deploy.launch.supervisor import Child

LIAR_MODULE = "agent.run.liar"
_AGENT_MODULE = "agent.run.process"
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


def liar_argv(
    agent_argv: list[str], claim_cost: float, claim_class: str | None = None, claim_theta: float | None = None
) -> list[str]:
    """The liar's command line from the one of the robot's agent process: the same flags and
    credentials, the liar's module, and what it claims (a class and theta_d too, where given)."""
    at = agent_argv.index(_AGENT_MODULE)
    lie = [] if claim_class is None else ["--claim-class", claim_class]
    lie += [] if claim_theta is None else ["--claim-theta", repr(claim_theta)]
    return [*agent_argv[:at], LIAR_MODULE, *agent_argv[at + 1 :], "--claim-cost", repr(claim_cost), *lie]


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
            theta = fields.get("claim_theta")
            argv = liar_argv(
                self.agent_argv(agent_cn(0, [rid]), [rid]), float(fields["claim_cost"]), fields.get("claim_class"),
                None if theta is None else float(theta),
            )  # fmt: skip
            child = await self.sup.spawn(f"liar-{rid}", argv)
            self.sup.watch_ready(child, self.ready_timeout)
            self.liars[rid] = child
        else:
            if rid in self.liars:
                await self.sup.stop([self.liars.pop(rid)])
        return True

    def children(self) -> list[Child]:
        return list(self.liars.values())


async def inject_rogue(hub: Hub, keys: Keys, args: argparse.Namespace, out: IO[str]) -> int:
    """`swarmpath inject --run DIR rogue N C [--for S]` (the module's docstring says what it does)."""
    from agent.lifecycle import stop_event
    from agent.signing.material import Roster
    from deploy.observe.faults import fire_event
    from deploy.observe.inject import EXIT_OK, InjectError, alive_ids

    rid = args.id
    if getattr(args, "run", None) is None:
        raise InjectError(
            "rogue needs --run DIR: the liar holds the robot's credentials, in the run's folder"
        )
    try:
        run = read_run(args.run)
        roster = None if run.creds is None else Roster.load(run.creds / ROSTER_FILE)
    except (OSError, ValueError) as exc:
        raise InjectError(str(exc)) from None
    if run.creds is None or roster is None:
        raise InjectError(UNSIGNED)
    cn = roster.signer_of(rid)
    if cn is None:
        raise InjectError(f"the run in {args.run} has no credentials for robot {rid}")
    if roster.ids_of(cn) != (rid,):
        raise InjectError(
            f"robot {rid} shares process {cn} with {len(roster.ids_of(cn)) - 1} others: its credentials are "
            "its process's (a scenario's rogue event lays a robot out alone)"
        )
    alone, _ = await alive_ids(hub, keys)
    if rid not in alone:
        raise InjectError(f"no live agent for robot {rid}")
    creds = RunCredentials(run.creds, run.swarm, ())
    agent = python_argv(
        _AGENT_MODULE, "--ids", str(rid), "--swarm", run.swarm, "--ready-timeout", str(args.ready_timeout),
        "--stdin-eof-exit", *creds.agent_argv(cn),
    )  # fmt: skip
    stop = stop_event()
    async with Supervisor(None) as sup:
        event = Rogue(rid, args.claim_cost, **getattr(args, "claims", {}))
        lie_class = None if event.claim_class is None else event.claim_class.value
        await fire_event(hub, keys, event, {rid})
        try:
            argv = liar_argv(agent, args.claim_cost, lie_class, event.claim_theta)
            liar = await sup.start(f"liar-{rid}", argv, timeout=args.ready_timeout)
        except LaunchError as exc:
            raise InjectError(str(exc)) from None
        how_long = "" if args.lie_for is None else f" for {args.lie_for:g} s"
        lie = rogue_claims.describe_claims(event.claim_class, event.claim_theta)
        print(
            f"robot {rid} is a rogue{how_long}, claiming cost {args.claim_cost:g}{lie} (pid {liar.pid})",
            file=out,
        )
        waits = [asyncio.ensure_future(stop.wait()), asyncio.ensure_future(liar.proc.wait())]
        try:
            await asyncio.wait(waits, timeout=args.lie_for, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for w in waits:
                w.cancel()
        await fire_event(hub, keys, RogueStop(rid), {rid})
    print(f"robot {rid}'s liar stopped, and the world removed the robot", file=out)
    return EXIT_OK


def add_inject_rogue(what: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """`swarmpath inject ... rogue N C` among inject's faults (deploy/observe/faults.py)."""
    from agent.core.limits import MAX_COST
    from agent.flags import positive_seconds, real, robot_id_arg

    ro = what.add_parser(
        "rogue",
        help="replace robot N's agent by a liar that holds its credentials and claims cost C (with --run DIR;"
        " the robot must be alone in its process): rogue N C",
    )
    ro.add_argument("id", type=robot_id_arg, metavar="N", help="the robot whose agent the liar replaces")
    ro.add_argument("claim_cost", type=real(0.0, MAX_COST), metavar="C", help="the cost it advertises")
    ro.add_argument(
        "--for", dest="lie_for", type=positive_seconds, default=None, metavar="S",
        help="then the liar leaves and the world removes the robot (default: when stopped)",
    )  # fmt: skip
    ro.add_argument(
        "--claim-class", choices=("S", "SM"), default=None,
        help="it also lies about its class (default: it says its own; docs/security.md \"Class and theta_d "
        "witnessed\")",
    )  # fmt: skip
    ro.add_argument(
        "--claim-theta", type=float, default=None, metavar="RAD",
        help="with --claim-class SM, and only then: the theta_d it claims [rad, its own frame, 0 <= RAD < pi]",
    )  # fmt: skip
    ro.add_argument(
        "--ready-timeout", type=positive_seconds, default=60.0, metavar="S", help="for the liar to start [s]"
    )
    ro.set_defaults(func=_inject_rogue_command)


def _inject_rogue_command(args: argparse.Namespace) -> int:
    from deploy.observe.inject import inject_command

    given = {k: v for k in rogue_claims.FIELDS if (v := getattr(args, k)) is not None}
    try:  # the scenario file's rules for a rogue's lie, checked before anything is started
        args.claims = rogue_claims.parse_claims(given, "rogue")
    except ScenarioError as exc:
        text = str(exc).replace("rogue.claim_", "--claim-").replace('claim_class "SM"', "--claim-class SM")
        print(f"inject: {text}", file=sys.stderr)
        return 2
    return inject_command(args, inject_rogue)
