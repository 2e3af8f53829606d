"""A whole swarm on this host over Zenoh: router, world service, monitor and agent processes.

run_swarm() is what `swarmpath run --transport zenoh`, `swarmpath demo` and the benchmark use. It
makes the run's credentials (deploy/launch/credentials.py: a CA of its own, a certificate and a Zenoh
config per process, the agents' signing keys) and starts a router on a free loopback port, tls with
mTLS and the access control (plain tcp, nothing signed, with `insecure`); once it is ready, the world
service and every agent process at once (the agents wait for the world); once the world is ready, the
monitor. The monitor starts the swarm once all robots are alive and exits when it has written
result.json. Every process is ended on the way out, whatever the way out is.
"""

from __future__ import annotations

import argparse
import asyncio
import concurrent.futures
import contextlib
import json
import shutil
import sys
import time
from collections.abc import AsyncIterator, Callable, Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import orjson

from agent.core.models import plan_model, rogue_refusal
from agent.run.process import AgentOptions, agent_options
from agent.zenoh.config import dialling_flags
from deploy.launch import credentials
from deploy.launch.credentials import MONITOR, ROUTER, WORLD, RunCredentials, agent_cn
from deploy.launch.forks import ForkServer, available, start_agents
from deploy.launch.layout import READY_TIMEOUT, choose_layout, this_machine
from deploy.launch.rogue import UNSIGNED, Rogues, apart, rogue_ids
from deploy.launch.supervisor import (
    Child,
    ChildFailed,
    LaunchError,
    RestartBudget,
    Supervisor,
    ensure_bytecode,
    free_port,
    python_argv,
)
from sim_world.events import AddRobots, Event

if TYPE_CHECKING:
    from sim_world.scenario import Scenario

RouterPortAttempts = 3
STARTUP_TICK = 10.0  # [s] between start-up progress lines


@dataclass(frozen=True)
class SwarmOptions(AgentOptions):
    """How run_swarm launches a swarm: the agents' options (AgentOptions, keyword-only) and the rest."""

    agents_per_process: int | None = None  # robots per process; None: auto (deploy/launch/layout.py)
    force: bool = False  # start as many processes as asked, even more than this machine holds
    max_wait: float = 120.0  # [s] after the start, before the monitor gives up
    ready_timeout: float = READY_TIMEOUT  # [s] each process has to say it is ready
    events: bool = True  # run the scenario's events (the monitor fires them; we start added robots)
    view: bool = False  # start the live web view (deploy/web) beside the monitor
    keep_up: bool = False  # after the result, keep the swarm running until SIGINT/SIGTERM (for the view)
    # Agents run this much lower in CPU priority than router, world and monitor on the same host: on 2
    # cores, hundreds of one-robot processes otherwise starved the router and the monitor.
    nice: int = field(default=5, kw_only=True)
    # Plain tcp, no certificates, nothing signed: any process on this machine may join the run.
    insecure: bool = field(default=False, kw_only=True)
    # "ros": the world service publishes each robot's sensing as ROS 2 topics on a router of its own and
    # the agents read them there (docs/ros2.md, "A robot's sensors from ROS 2")
    sensors: str = field(default="world", kw_only=True)
    carry: bool = field(default=False, kw_only=True)  # the monitor carries the object (docs/transport.md)
    # One-robot agent processes forked from one that imported the agent code once
    # (agent/run/forkserver.py), not a fresh interpreter each: their start-up was most of a 300-robot
    # run's. Linux only; elsewhere, and with False, every process is exec'd.
    fork_server: bool = field(default=True, kw_only=True)


@dataclass
class SwarmRun:
    # result.json as written by the monitor. Not in the repr: asyncio.run's clean-up asks signal for the
    # SIGINT handler it set, whose partial holds the main task, and building the error it handles
    # there repr()s the task, so its result: twice a 40 MB repr at 100,000 robots.
    result: dict[str, Any] | None = field(repr=False)
    monitor: dict[str, Any]  # the monitor's closing line: converged, wall_s, message totals, files
    startup_s: float  # [s] from launch until every agent process was ready
    processes: int  # agent processes
    exit_status: int = 0
    # [s] of the phases it saw (deploy/launch/phases.py): "world up" from launch until the world
    # service was ready, "ready" then until every agent process was, "converged" then until the monitor
    # said the swarm settled (or gave up)
    phases: dict[str, float] = field(default_factory=dict)
    result_text: bytes | None = field(default=None, repr=False)  # result.json's text, `result` parsed


def id_groups(ids: list[int], per_process: int) -> list[list[int]]:
    k = max(1, per_process)
    return [ids[i : i + k] for i in range(0, len(ids), k)]


def added_ids(events: Sequence[Event], first: int) -> list[list[int]]:
    """The ids each add event gives its robots, in order (they continue from first, never reused)."""
    out = []
    for ev in events:
        if isinstance(ev, AddRobots):
            out.append(list(range(first, first + len(ev.robots))))
            first += len(ev.robots)
    return out


@dataclass
class ProcessPlan:
    """The agent processes of a run, the later ones (robots that events add) named up front, so that
    their credentials exist before the router starts."""

    first: list[tuple[str, list[int]]]  # (identity, ids) started at launch
    later: list[tuple[str, list[int]]]  # started when the monitor says their robots were added

    @classmethod
    def of(
        cls, ids: list[int], added: Sequence[list[int]], per_process: int, alone: Collection[int] = ()
    ) -> ProcessPlan:
        """`alone`: robots that get a process of their own (rogues: deploy/launch/rogue.py)."""
        first = apart(id_groups(ids, per_process), alone)
        later = [g for new in added for g in apart(id_groups(new, per_process), alone)]
        named = [(agent_cn(k, g), g) for k, g in enumerate(first + later)]
        return cls(named[: len(first)], named[len(first) :])

    def take(self, new_ids: list[int]) -> tuple[list[tuple[str, list[int]]], list[int]]:
        """The planned processes of robots new_ids (no longer pending), and the ids none was planned for."""
        new = set(new_ids)
        due = [p for p in self.later if set(p[1]) <= new]
        self.later = [p for p in self.later if p not in due]
        planned = {i for _, g in due for i in g}
        return due, sorted(new - planned)


def agent_process_argv(
    opts: AgentOptions, ids: list[int], per_process: int, conn: list[str], ready_timeout: float
) -> list[str]:
    """The command line of one agent process of a launcher (ended when the launcher's pipe closes; it
    waits for the world as long as the launcher waits for it)."""
    waits = ["--ready-timeout", str(ready_timeout)]
    return python_argv("agent.run.process", *opts.argv(ids, per_process), *waits, "--stdin-eof-exit", *conn)


@contextlib.asynccontextmanager
async def _ticking(
    note: Callable[[str, dict[str, Any]], None], t_launch: float, ready: list[int], processes: int
) -> AsyncIterator[None]:
    """A line every STARTUP_TICK seconds while agent processes start: a packed process says nothing
    until all its robots are ready, and a big swarm's start-up would otherwise be minutes of silence."""

    async def tick() -> None:
        while True:
            await asyncio.sleep(STARTUP_TICK)
            waited = time.perf_counter() - t_launch
            text = f"waiting for agent processes: {ready[0]}/{processes} ready after {waited:.0f} s"
            note("phase", {"text": text})

    ticker = asyncio.create_task(tick())
    try:
        yield
    finally:
        ticker.cancel()
        # waited for, not awaited: a CancelledError out of `await ticker`, suppressed, could be this
        # task's own (Ctrl-C just then), and the launcher went on with the run
        await asyncio.wait([ticker])


async def run_swarm(
    scenario: str,
    robot_ids: list[int],
    out_dir: Path,
    opts: SwarmOptions = SwarmOptions(),
    *,
    added: Sequence[list[int]] | None = None,
    rogues: Collection[int] = (),
    on_progress: Callable[[str, dict[str, Any]], None] | None = None,
    parsed: Scenario | None = None,
) -> SwarmRun:
    """Run the scenario (a file or shipped name) to convergence; out_dir gets result.json and logs/.
    `added`: the ids of the robots each of its add events brings (None: read from the scenario, and
    `rogues` with them), `rogues` the robots its rogue events turn; `parsed`: the scenario as the caller
    read it from that file already (100,000 robots take half a second to read again).
    Raises LaunchError (deploy/launch/supervisor.py) if it cannot: too many processes asked for, or a
    process that exited or did not get ready within opts.ready_timeout."""
    from sim_world.scenario import load_scenario

    scn = parsed or load_scenario(scenario)  # what the world service will serve: its model, its events
    model = scn.cost.model
    layout = choose_layout(len(robot_ids), opts.agents_per_process, this_machine(), force=opts.force)
    out_dir.mkdir(parents=True, exist_ok=True)
    state = out_dir / "state"  # the world's journal: a new run starts a new world
    shutil.rmtree(state, ignore_errors=True)
    credentials.forget_run(out_dir)  # run.json is written again once the router listens
    ensure_bytecode()
    note = on_progress or (lambda kind, data: None)
    t_launch = time.perf_counter()
    if added is None:
        added, rogues = added_ids(scn.events, max(robot_ids, default=-1) + 1), rogue_ids(scn.events)
    if rogues and opts.insecure:
        raise LaunchError(UNSIGNED)
    refusal = rogue_refusal(plan_model(model)) if rogues else None
    if refusal is not None:
        raise LaunchError(refusal)
    plan = ProcessPlan.of(robot_ids, added, layout.per_process, rogues)
    creds: RunCredentials | None = None
    if not opts.insecure:
        note("phase", {"text": "making the run's credentials"})
        batched = not opts.session_per_agent  # agent/run/process.py: then a process's robots are a batch
        creds = credentials.make_credentials(out_dir, opts.swarm, plan.first + plan.later, batched=batched)

    ros_side: list[str] = []  # the world's flags and the agents' when their sensing is on ROS 2 topics
    ros_agents: list[str] = []
    if opts.sensors == "ros":
        ros_endpoint = f"tcp/{credentials.HOST}:{free_port()}"
        ros_side = ["--ros-publish", ros_endpoint]
        noise = scn.scan.noise if scn.scan is not None else 0.0
        ros_agents = ["--sensors", "ros", "--ros-connect", ros_endpoint, "--scan-noise", repr(noise)]

    def agents_argv(cn: str, ids: list[int]) -> list[str]:
        conn = [*_conn(creds, endpoint, cn, agent=True), *ros_agents]
        return agent_process_argv(opts, ids, layout.per_process, conn, opts.ready_timeout)

    def on_line(child: Child, line: str) -> None:
        if child.name == "monitor":
            kind, _, data = line.partition(" ")
            if kind in ("progress", "started", "result", "converged", "gave_up"):
                note(kind, json.loads(data))

    # result.json is read in a thread from the monitor's "result" line on (it wrote the file before the
    # line), while the monitor, the world service and the router end: 40 MB at 100,000 robots
    reader = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="result")
    reading: concurrent.futures.Future[tuple[bytes, Any] | None] | None = None
    with reader:
        async with Supervisor(out_dir / "logs", on_line=on_line) as sup:
            liars = Rogues(sup, agents_argv, opts.ready_timeout)
            forks = None  # its imports run while the router starts
            if opts.fork_server and layout.per_process == 1 and available():
                forks = await ForkServer.spawn(sup, "forks")
            for attempt in range(RouterPortAttempts):
                endpoint = f"{'tcp' if creds is None else 'tls'}/{credentials.HOST}:{free_port()}"
                router = ["--listen", endpoint, "--stdin-eof-exit"]
                if creds is not None:
                    creds.write_configs(endpoint)
                    router += creds.client_argv(ROUTER)
                else:
                    groups = [g for _, g in plan.first + plan.later]
                    router += ["--cfg", str(credentials.write_rate_limits(out_dir, opts.swarm, groups))]
                router_child = await sup.spawn(
                    f"router-{attempt}" if attempt else "router", python_argv("deploy.cli", "router", *router)
                )
                # The world service beside it: its imports and its world's readings (seconds at 100,000
                # robots) while the router starts; its session dials the router until it listens.
                note("phase", {"text": "starting the world service"})
                world_argv = python_argv(
                    "deploy.cli", "world", scenario, "--swarm", opts.swarm, "--stdin-eof-exit",
                    *_conn(creds, endpoint, WORLD), *(f"--cfg-set={kv}" for kv in dialling_flags()),
                    "--state", str(state), *ros_side,
                    "--allow-unresolvable",  # the launcher judged the world already (deploy/launch/run.py)
                )  # fmt: skip
                world = await sup.spawn(f"world-{attempt}" if attempt else "world", world_argv)
                try:
                    await sup.wait_ready(router_child, opts.ready_timeout)
                    break
                except ChildFailed:  # the port was taken in between: try another one, a new world with it
                    await sup.stop([world])
                    shutil.rmtree(state, ignore_errors=True)
                    if attempt == RouterPortAttempts - 1:
                        raise
            credentials.write_run_file(out_dir, endpoint, opts.swarm, insecure=creds is None)
            # its ready line read as it comes: forking hundreds of one-robot agents takes seconds
            world_up = sup.ready_soon(world, opts.ready_timeout)

            async def keep_world() -> None:
                """Start the world service again from its journal whenever it exits: agents and monitor
                wait for it and go on (as `swarmpath host` does). LaunchError once it keeps exiting."""
                nonlocal world
                budget = RestartBudget()
                while True:
                    status = await world.proc.wait()
                    if not budget.spend(time.monotonic()):
                        raise ChildFailed(world, f"exited {budget}: the run gives up")
                    text = f"the world service exited with status {status}: started again from its journal"
                    note("phase", {"text": f"{text} (log: {world.log})"})
                    world = await sup.spawn(f"world.{budget.total}", world_argv)
                    sup.watch_ready(world, opts.ready_timeout)

            # The agents start at once: their interpreters, imports and sessions come up while the world
            # loads the scenario, and they wait for its liveliness token as long as we wait for them.
            note("phase", {"text": layout.describe(len(robot_ids))})
            argvs = [(f"agents-{k}", agents_argv(cn, g)) for k, (cn, g) in enumerate(plan.first)]
            agents = await start_agents(sup, argvs, forks, opts.ready_timeout)
            monitor_argv = python_argv(
                "deploy.cli", "monitor", "--out", str(out_dir), "--swarm", opts.swarm, "--progress", "json",
                "--max-wait", str(opts.max_wait), "--start-timeout", str(opts.ready_timeout),
                "--world-wait", str(opts.ready_timeout), "--stdin-eof-exit",
                *(["--events"] if opts.events else []), *(["--carry"] if opts.carry else []),
                *_conn(creds, endpoint, MONITOR), *([] if creds is None else ["--roster", str(creds.roster)]),
            )  # fmt: skip
            # The monitor too: it imports while the world loads and asks it for the truth once it is up. A
            # live view is up before it, so that it sees the swarm start.
            monitor = None if opts.view else await sup.spawn("monitor", monitor_argv)
            ready = [0]

            def on_ready(k: int) -> None:
                ready[0] = k
                note("agents_ready", {"ready": k, "processes": len(agents)})

            try:
                # the world's keeper runs from the world's first ready line to the end of the run
                async with asyncio.TaskGroup() as owned:
                    async with _ticking(note, t_launch, ready, len(agents)):
                        world_s = await world_up - t_launch
                        keeper = owned.create_task(keep_world())
                        if (
                            opts.view
                        ):  # a client like the monitor, as the operator; its ready line holds the page's URL
                            conn = _conn(creds, endpoint, credentials.OPERATOR)
                            argv = python_argv(
                                "deploy.cli", "view", "--swarm", opts.swarm, "--stdin-eof-exit", *conn
                            )
                            viewer = await sup.start("view", argv, timeout=opts.ready_timeout)
                            note("phase", {"text": f"live view: {viewer.ready_line.split()[2]}"})
                            monitor = await sup.spawn("monitor", monitor_argv)
                        assert monitor is not None
                        await sup.wait_ready(monitor, opts.ready_timeout)
                        await sup.wait_all_ready(agents, opts.ready_timeout, on_ready)
                    startup_s = time.perf_counter() - t_launch
                    note(
                        "phase", {"text": f"all {len(agents)} agent processes ready after {startup_s:.1f} s"}
                    )
                    phases = {"world up": world_s, "ready": startup_s - world_s}

                    closing: dict[str, Any] = {}
                    while (line := await monitor.lines.get()) is not None:
                        kind, _, data = line.partition(" ")
                        if await liars.on_line(kind, data):
                            continue
                        if kind == "spawn":  # robots added by an event: their agents join the running swarm
                            due, unplanned = plan.take(json.loads(data)["ids"])
                            if unplanned and creds is None:
                                due += [
                                    (agent_cn(len(agents), g), g)
                                    for g in id_groups(unplanned, layout.per_process)
                                ]
                            elif unplanned:
                                text = (
                                    f"robots {unplanned} were added, but this run has no credentials for them"
                                )
                                note("phase", {"text": text})
                            for cn, g in due:
                                child = await sup.spawn(
                                    f"agents-{len(agents)}", agents_argv(cn, g), via=forks
                                )
                                agents.append(child)
                                sup.watch_ready(child, opts.ready_timeout)
                        if kind in ("converged", "gave_up") and "converged" not in phases:
                            phases["converged"] = time.perf_counter() - t_launch - startup_s
                        if kind in ("converged", "gave_up") and not opts.keep_up:
                            # the monitor has every report it needs: free the CPU
                            await sup.stop(agents + liars.children())
                        if kind == "result":
                            closing = json.loads(data)
                            reading = reader.submit(_read_result, out_dir / "result.json")
                            break
                    status = await monitor.proc.wait()
                    if opts.keep_up:
                        note("phase", {"text": "the swarm stays up for the view: Ctrl-C ends it"})
                        from agent.lifecycle import stop_event

                        await stop_event().wait()
                    keeper.cancel()
            except* LaunchError as failed:
                raise failed.exceptions[0] from None
    written, result = (reading.result() if reading is not None else None) or (None, None)
    return SwarmRun(result, closing, startup_s, len(agents), status, phases, written)


def _read_result(path: Path) -> tuple[bytes, Any] | None:
    """result.json's text and its value; None where there is none."""
    try:
        text = path.read_bytes()
    except FileNotFoundError:
        return None
    return text, orjson.loads(text)


def _conn(creds: RunCredentials | None, endpoint: str, cn: str, *, agent: bool = False) -> list[str]:
    """A child's connection flags: its identity's config (and an agent's signing material), or, in an
    insecure run, the router's plain endpoint."""
    if creds is None:
        return ["--connect", endpoint]
    return creds.agent_argv(cn) if agent else creds.client_argv(cn)


def agents_command(args: argparse.Namespace) -> int:
    """`swarmpath agents`: start robots on this host, print `ready` when all are, end them on a stop.
    With --run DIR, one process per agent identity of that run that hosts the robots asked for."""
    from agent.lifecycle import stop_event

    try:
        procs = _agent_processes(args)
    except credentials.RunError as exc:
        print(f"agents: {exc}", file=sys.stderr)
        return 2
    except LaunchError as exc:
        print(f"agents: {exc}", file=sys.stderr)
        return exc.exit_status
    opts = agent_options(args)
    per_process = max(len(ids) for ids, _ in procs)

    async def main() -> int:
        stop = stop_event(stdin_eof_exit=args.stdin_eof_exit)
        ensure_bytecode()
        async with Supervisor(None) as sup:
            forks = await ForkServer.spawn(sup, "forks") if per_process == 1 and available() else None
            argvs = [
                (f"agents-{k}", agent_process_argv(opts, g, per_process, conn, args.ready_timeout))
                for k, (g, conn) in enumerate(procs)
            ]
            children = await start_agents(sup, argvs, forks, args.ready_timeout)
            await sup.wait_all_ready(children, args.ready_timeout)
            print(f"ready {len(args.ids)} agents in {len(children)} processes", flush=True)
            async with asyncio.TaskGroup() as tg:  # until a stop, or the first child's exit
                waits = [tg.create_task(stop.wait()), *(tg.create_task(c.proc.wait()) for c in children)]
                await asyncio.wait(waits, return_when=asyncio.FIRST_COMPLETED)
                for t in waits:
                    t.cancel()
        return 0

    try:
        return asyncio.run(main())
    except LaunchError as exc:
        print(f"agents: {exc}", file=sys.stderr)
        return exc.exit_status
    except KeyboardInterrupt:
        return 130


def _agent_processes(args: argparse.Namespace) -> list[tuple[list[int], list[str]]]:
    """The processes `swarmpath agents` starts: (robot ids, connection flags) each."""
    from agent.zenoh.config import zenoh_argv

    conn = zenoh_argv(args)
    if args.run is not None:
        run = credentials.run_of(args)
        if run.creds is not None:
            return credentials.hosting(run, args.ids)
        conn = ["--connect", run.endpoint]
    layout = choose_layout(len(args.ids), args.agents_per_process, this_machine(), force=args.force)
    print(f"agents: {layout.describe(len(args.ids))}", file=sys.stderr, flush=True)
    return [(g, conn) for g in id_groups(args.ids, layout.per_process)]
