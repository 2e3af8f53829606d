"""`swarmpath host --inventory FILE --name HOST`: start, on this machine, exactly what the inventory assigns.

    swarmpath host --inventory lab.toml --name b [--out DIR]

In plan order (deploy.hosts.inventory.plan_host), each kind only once the one before said `ready`: the
host's router (listening on its inventory endpoints, linked to the routers of its `connect` hosts), the
world service, the agent processes (all at once), the monitor. Every child gets the Zenoh config the
inventory gives it (DIR/cfg/<name>.json5, a router's DIR/cfg/<name>.yaml: mTLS identity, endpoints, lease), and in a tls deployment an
agent process also its signing key and the roster (`swarmpath certs` wrote them beside the
certificates: the robots sign what they advertise); it logs to DIR/logs/<name>.log,
runs in a process group of its own and ends when this process ends (stdin pipe + --stdin-eof-exit).

One-robot agent processes (`agents_per_process = 1`) are forked from a fork server
(deploy/launch/forks.py), as `swarmpath run` forks them: one interpreter imports the agent code once.

Supervision: a router, world or agent process that exits is started again (as often as its
RestartBudget of deploy/launch/supervisor.py allows, then the host gives up and ends everything with
status 1). The fork server is not restarted: if it exits (`exit forks <status>`), its children die
with it and are started again each in its own interpreter, as they would be without it. The monitor is an
observer that exits by itself once it has written DIR/result.json; it is not restarted. SIGTERM or
SIGINT ends every child (SIGTERM to its group, SIGKILL after a grace period) and exits 0.

Prints `ready host <name>: <what>` on stdout once every child is ready, `exit <name> <status>` and
`restart <name>` as they happen, and the monitor's `result {...}` line when it has one.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import sys
import time
from collections.abc import Coroutine
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Self, TypeVar

from agent.flags import positive_seconds, seconds
from agent.run.process import AgentOptions, add_round_args
from agent.signing.material import ROSTER_NAME, SIGN_SUFFIX
from deploy.hosts.inventory import Inventory, InventoryError, Process, load_inventory, plan_host, write_config
from deploy.launch.forks import ForkServer, available, forkable
from deploy.launch.supervisor import Child, ChildFailed, RestartBudget, Supervisor, python_argv

T = TypeVar("T")

READY_TIMEOUT = {"router": 30.0, "world": 60.0, "agents": 180.0, "monitor": 60.0}  # [s]


@dataclass(frozen=True)
class HostOptions:
    out: Path
    agents: AgentOptions = field(
        default_factory=AgentOptions
    )  # the agent processes' flags (the swarm is the inventory's)
    max_wait: float = 300.0  # [s] the monitor gives up this long after the start
    start_timeout: float = 120.0  # [s] the monitor starts the swarm at the latest this long after it is up
    ready_timeout: float | None = None  # [s] each child has to say it is ready; None: READY_TIMEOUT by kind


@dataclass
class _Slot:
    """One planned process and its current child."""

    proc: Process
    argv: list[str]
    child: Child | None = None
    budget: RestartBudget = field(default_factory=RestartBudget)


def child_argv(inv: Inventory, p: Process, cfg: Path, opts: HostOptions) -> list[str]:
    """The command line of one planned process (a router's listen endpoints are repeated: --listen
    on the command line would otherwise default to loopback)."""
    swarm = ["--swarm", inv.swarm]
    common = ["--cfg", str(cfg), "--stdin-eof-exit"]
    if p.kind == "router":
        listen = [a for ep in inv.host(p.identity.host).listen for a in ("--listen", str(ep))]
        return python_argv("deploy.cli", "router", *listen, *common)
    if p.kind == "world":
        if inv.scenario is None:
            raise InventoryError("world.scenario", "the world's host needs a scenario to serve")
        return python_argv("deploy.cli", "world", _served_scenario(inv, opts.out), *swarm, *common)
    if p.kind == "agents":
        agent_flags = dataclasses.replace(opts.agents, swarm=inv.swarm).argv(list(p.robots))
        waits = ["--ready-timeout", str(opts.ready_timeout or READY_TIMEOUT["agents"])]
        return python_argv("agent.run.process", *agent_flags, *waits, *common, *_signing(inv, p))
    if p.kind == "monitor":
        return python_argv(
            "deploy.cli", "monitor", "--out", str(opts.out), *swarm, "--progress", "json",
            "--max-wait", str(opts.max_wait), "--start-timeout", str(opts.start_timeout), *common,
        )  # fmt: skip
    raise ValueError(f"unknown process kind {p.kind!r}")


WITNESS_SCENARIO = "witness-scenario.json"  # the inventory's scenario with the witness scan, in --out


def _served_scenario(inv: Inventory, out: Path) -> str:
    """The scenario the world serves: the inventory's, with the default scan where a robot speaks alone
    (a one-robot agent process on any host) and its file names none (deploy/launch/witness_scan.py),
    written to out/WITNESS_SCENARIO."""
    from deploy.launch.witness_scan import witness_scan
    from sim_world.modes import write_private
    from sim_world.scenario import load_scenario

    assert inv.scenario is not None
    alone = any(len(g) == 1 for h in inv.hosts for g in h.agent_groups())
    scenario, note = witness_scan(load_scenario(inv.scenario), alone)
    if note is None:
        return inv.scenario
    say(f"host: {note}")
    path = out / WITNESS_SCENARIO
    write_private(path, json.dumps(scenario.to_json(), indent=1))
    return str(path)


def _signing(inv: Inventory, p: Process) -> list[str]:
    """An agent process's signed mode (tls deployments): the roster and its own key from cert_dir."""
    cert_dir = inv.security.cert_dir
    if not inv.security.tls or cert_dir is None:
        return []
    roster, key = cert_dir / ROSTER_NAME, cert_dir / f"{p.identity.cn}{SIGN_SUFFIX}"
    for path in (roster, key):
        if not path.is_file():
            raise InventoryError(
                "security.cert_dir", f"no {path.name} in {cert_dir}: run `swarmpath certs` again"
            )
    return ["--roster", str(roster), "--sign-key", str(key)]


def plan_slots(inv: Inventory, name: str, opts: HostOptions) -> list[_Slot]:
    """Write every process's Zenoh config under out/cfg and build its command line."""
    cfg_dir = opts.out / "cfg"
    cfg_dir.mkdir(parents=True, exist_ok=True)
    return [_Slot(p, child_argv(inv, p, write_config(p, cfg_dir), opts)) for p in plan_host(inv, name)]


def say(text: str) -> None:
    print(text, flush=True)


class _Owned:
    """Tasks that live no longer than an `async with` block: on every exit it cancels and awaits them."""

    def __init__(self) -> None:
        self._tasks: set[asyncio.Task[Any]] = set()

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(self, *exc: object) -> None:
        for t in self._tasks:
            t.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)

    def start(self, coro: Coroutine[Any, Any, T]) -> asyncio.Task[T]:
        task = asyncio.create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return task


async def run_host(inv: Inventory, name: str, opts: HostOptions) -> int:
    from agent.lifecycle import stop_event

    stop = stop_event()
    slots = plan_slots(inv, name, opts)
    if not slots:
        say(f"host {name}: the inventory assigns nothing to this host")
        return 0

    progress_log = opts.out / "logs" / "monitor.progress"

    def on_line(child: Child, line: str) -> None:
        if child.name.startswith("monitor"):
            if line.startswith(("result ", "started ", "gave_up ")):
                say(line)
            with progress_log.open("a") as f:  # the monitor's progress lines, for whoever debugs a run
                f.write(line + "\n")

    async with Supervisor(opts.out / "logs", on_line=on_line) as sup, _Owned() as owned:
        exits: asyncio.Queue[_Slot] = asyncio.Queue()  # slots whose child has exited, in order
        forked = {
            id(s) for s in slots if s.proc.kind == "agents" and len(s.proc.robots) == 1 and forkable(s.argv)
        }
        forks = None  # its imports run while the router starts
        if len(forked) > 1 and available():
            forks = await ForkServer.spawn(sup, "forks")

            async def server_exited(server: ForkServer) -> None:
                nonlocal forks
                status = await server.child.proc.wait()
                forks = None
                say(f"exit forks {status}")

            owned.start(server_exited(forks))

        async def start(slot: _Slot, attempt: int = 0) -> None:
            log_name = slot.proc.name if not attempt else f"{slot.proc.name}.{attempt}"
            via = forks if id(slot) in forked else None
            try:
                slot.child = child = await sup.spawn(log_name, slot.argv, via=via)
            except RuntimeError:  # the server exited meanwhile: an interpreter of its own
                slot.child = child = await sup.spawn(log_name, slot.argv)

            async def exited() -> None:
                await child.proc.wait()
                exits.put_nowait(slot)

            owned.start(exited())

        async def ready(slot: _Slot) -> None:
            assert slot.child is not None
            await sup.wait_ready(slot.child, opts.ready_timeout or READY_TIMEOUT[slot.proc.kind])

        async def ready_again(slot: _Slot) -> None:
            """A restarted child's readiness, reported; not awaited, so a SIGTERM meanwhile still ends all."""
            try:
                await ready(slot)
            except ChildFailed as exc:  # it exited again: its exit is queued, and the loop restarts it
                print(f"host: {exc}", file=sys.stderr)

        async def start_all() -> None:
            for kind in ("router", "world", "agents", "monitor"):
                batch = [s for s in slots if s.proc.kind == kind]
                if kind == "agents" and forks is not None:  # it forks nothing before it is ready
                    await sup.wait_ready(forks.child, opts.ready_timeout or READY_TIMEOUT["agents"])
                async with asyncio.TaskGroup() as starting:  # fork requests on their way at once
                    for s in batch:
                        starting.create_task(start(s))
                children = [s.child for s in batch if s.child is not None]
                await sup.wait_all_ready(children, opts.ready_timeout or READY_TIMEOUT[kind])  # one message

        async def supervise() -> int:
            await start_all()
            say(f"ready host {name}: {', '.join(s.proc.name for s in slots)}")
            while True:
                slot = await exits.get()
                child = slot.child
                assert child is not None
                say(f"exit {slot.proc.name} {child.proc.returncode}")
                if slot.proc.kind == "monitor":
                    slot.child = None  # an observer that has finished its job
                    continue
                if not slot.budget.spend(time.monotonic()):
                    say(f"giving up: {slot.proc.name} exited {slot.budget}")
                    return 1
                say(f"restart {slot.proc.name}")
                await start(slot, slot.budget.total)
                owned.start(ready_again(slot))

        # SIGTERM or SIGINT, while starting or after: leaving the block ends every child, and exits 0
        running, stopped = owned.start(supervise()), owned.start(stop.wait())
        await asyncio.wait([running, stopped], return_when=asyncio.FIRST_COMPLETED)
        return running.result() if running.done() else 0


def add_host_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--inventory", type=Path, required=True, metavar="FILE", help="inventory TOML file")
    p.add_argument("--name", required=True, metavar="HOST", help="this machine's host name in the inventory")
    p.add_argument(
        "--out", type=Path, default=None, metavar="DIR", help="configs, logs, result.json (default host-NAME)"
    )
    # Hosts linked by routers re-publish twice as often as one host's agents: a healed link is crossed
    # sooner, and the partition-and-heal test was steadier so (docs/performance.md, 2026-12-15).
    add_round_args(p, repeat=0.25)
    p.add_argument(
        "--max-wait", type=positive_seconds, default=300.0, metavar="S", help="monitor: give up after [s]"
    )
    p.add_argument(
        "--start-timeout", type=seconds, default=120.0, metavar="S",
        help="monitor: start the swarm after this long even if not every robot is alive [s]",
    )  # fmt: skip
    p.add_argument(
        "--ready-timeout", type=positive_seconds, default=None, metavar="S",
        help="give each child this long to say it is ready [s] (default: router 30, world and monitor 60, "
        "agents 180)",
    )  # fmt: skip


def host_command(args: argparse.Namespace) -> int:
    try:
        inv = load_inventory(args.inventory)
        inv.host(args.name)
    except InventoryError as exc:
        print(f"host: error: {exc}", file=sys.stderr)
        return 2
    opts = HostOptions(
        out=(args.out or Path(f"host-{args.name}")).resolve(),
        agents=AgentOptions(period=args.period, timeout=args.timeout, repeat=args.repeat),
        max_wait=args.max_wait,
        start_timeout=args.start_timeout,
        ready_timeout=args.ready_timeout,
    )
    code = 1
    try:
        code = asyncio.run(run_host(inv, args.name, opts))
    except* ChildFailed as group:
        for failed in group.exceptions:
            print(f"host: {failed}", file=sys.stderr)
    except* InventoryError as group:
        for bad in group.exceptions:
            print(f"host: error: {bad}", file=sys.stderr)
        code = 2
    return code
