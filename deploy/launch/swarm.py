"""A whole swarm on this host over Zenoh: router, world service, monitor and agent processes.

run_swarm() is what `swarmpath run --transport zenoh`, `swarmpath demo` and the benchmark use. It
starts, in order and each only once the previous one said `ready`: a router on a free loopback port,
the world service, the monitor, then every agent process at once. The monitor starts the swarm once
all robots are alive and exits when it has written result.json. Every process is ended on the way
out, whatever the way out is.
"""

from __future__ import annotations

import asyncio
import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from deploy.launch.supervisor import ChildFailed, Supervisor, ensure_bytecode, free_port, python_argv

RouterPortAttempts = 3


@dataclass(frozen=True)
class SwarmOptions:
    agents_per_process: int = 1
    period: float = 0.0  # [s]
    timeout: float | None = None  # [s] silence timeout; None: 2 s, longer for big packed processes
    repeat: float = 0.5  # [s]
    max_wait: float = 120.0  # [s] after the start, before the monitor gives up
    ready_timeout: float = 180.0  # [s] for all processes to be ready
    swarm: str = "default"
    session_per_agent: bool = False
    measure_pss: bool = False
    events: bool = True  # run the scenario's events (the monitor fires them; we start added robots)
    # Agents run this much lower in CPU priority than router, world and monitor on the same host: 300
    # one-robot processes on 2 cores otherwise starved the router and the monitor (converged 4.97 ->
    # 4.30 s, three interleaved pairs; no change for 4 packed processes).
    nice: int = 5


@dataclass
class SwarmRun:
    result: dict | None  # result.json as written by the monitor
    monitor: dict  # the monitor's closing line: converged, wall_s, message totals, files
    startup_s: float  # [s] from launch until every agent process was ready
    processes: int  # agent processes
    pss_kb: dict[str, int] = field(default_factory=dict)  # PSS per role at convergence [kB]
    exit_status: int = 0


def id_groups(ids: list[int], per_process: int) -> list[list[int]]:
    k = max(1, per_process)
    return [ids[i : i + k] for i in range(0, len(ids), k)]


def id_spec(ids: list[int]) -> str:
    """[0, 1, 2, 5] -> '0-2,5'."""
    parts, start, prev = [], None, None
    for i in ids:
        if start is None:
            start = prev = i
        elif i == prev + 1:
            prev = i
        else:
            parts.append(f"{start}-{prev}" if prev != start else f"{start}")
            start = prev = i
    if start is not None:
        parts.append(f"{start}-{prev}" if prev != start else f"{start}")
    return ",".join(parts)


def pss_kb(pid: int) -> int:
    """Proportional set size of one process [kB] (0 if it is gone)."""
    try:
        with open(f"/proc/{pid}/smaps_rollup") as f:
            for line in f:
                if line.startswith("Pss:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


async def run_swarm(
    scenario: str,
    robot_ids: list[int],
    out_dir: Path,
    opts: SwarmOptions = SwarmOptions(),
    *,
    on_progress: Callable[[str, dict], None] | None = None,
) -> SwarmRun:
    """Run the scenario (a file or shipped name) to convergence; out_dir gets result.json and logs/."""
    out_dir.mkdir(parents=True, exist_ok=True)
    ensure_bytecode()
    note = on_progress or (lambda kind, data: None)
    t_launch = time.perf_counter()
    # A process hosting hundreds of robots needs longer for its first rounds than a lone robot.
    timeout = opts.timeout if opts.timeout is not None else max(2.0, 0.01 * opts.agents_per_process)
    agent_flags = [
        "--swarm",
        opts.swarm,
        "--period",
        str(opts.period),
        "--timeout",
        str(timeout),
        "--repeat",
        str(opts.repeat),
        "--nice",
        str(opts.nice),
        "--stdin-eof-exit",
    ]
    if opts.session_per_agent:
        agent_flags.append("--session-per-agent")

    def on_line(child, line: str) -> None:
        if child.name == "monitor":
            kind, _, data = line.partition(" ")
            if kind in ("progress", "started", "result", "converged", "gave_up"):
                note(kind, json.loads(data))

    async with Supervisor(out_dir / "logs", on_line=on_line) as sup:
        for attempt in range(RouterPortAttempts):
            endpoint = f"tcp/127.0.0.1:{free_port()}"
            try:
                await sup.start(
                    f"router-{attempt}" if attempt else "router",
                    python_argv("deploy.cli", "router", "--listen", endpoint, "--stdin-eof-exit"),
                    timeout=30,
                )
                break
            except ChildFailed:  # the port was taken in between: try another one
                if attempt == RouterPortAttempts - 1:
                    raise
        conn = ["--connect", endpoint]
        note("phase", {"text": "starting the world service"})
        await sup.start(
            "world",
            python_argv("deploy.cli", "world", scenario, "--swarm", opts.swarm, "--stdin-eof-exit", *conn),
            timeout=60,
        )
        monitor = await sup.start(
            "monitor",
            python_argv(
                "deploy.cli",
                "monitor",
                "--out",
                str(out_dir),
                "--swarm",
                opts.swarm,
                "--progress",
                "json",
                "--max-wait",
                str(opts.max_wait),
                "--start-timeout",
                str(opts.ready_timeout),
                "--stdin-eof-exit",
                *(["--events"] if opts.events else []),
                *conn,
            ),
            timeout=60,
        )
        groups = id_groups(robot_ids, opts.agents_per_process)
        note("phase", {"text": f"starting {len(robot_ids)} agents in {len(groups)} processes"})
        agents = [
            await sup.spawn(
                f"agents-{k}", python_argv("agent.agent_process", "--ids", id_spec(g), *agent_flags, *conn)
            )
            for k, g in enumerate(groups)
        ]
        ready = 0

        async def one_ready(child) -> None:
            nonlocal ready
            await sup.wait_ready(child, opts.ready_timeout)
            ready += 1
            note("agents_ready", {"ready": ready, "processes": len(agents)})

        async with asyncio.TaskGroup() as tg:
            for child in agents:
                tg.create_task(one_ready(child))
        startup_s = time.perf_counter() - t_launch
        note("phase", {"text": f"all {len(agents)} agent processes ready after {startup_s:.1f} s"})

        closing: dict = {}
        pss: dict[str, int] = {}
        joining: list[asyncio.Task] = []
        while (line := await monitor.lines.get()) is not None:
            kind, _, data = line.partition(" ")
            if kind == "spawn":  # robots added by an event: their agents join the running swarm
                new_ids = json.loads(data)["ids"]
                for g in id_groups(new_ids, opts.agents_per_process):
                    child = await sup.spawn(
                        f"agents-{len(agents)}",
                        python_argv("agent.agent_process", "--ids", id_spec(g), *agent_flags, *conn),
                    )
                    agents.append(child)
                    joining.append(asyncio.create_task(sup.wait_ready(child, opts.ready_timeout)))
            if kind in ("converged", "gave_up"):
                if opts.measure_pss:
                    pss["agents"] = sum(pss_kb(c.pid) for c in agents)
                    for c in sup.children:
                        if c.name in ("router", "world"):
                            pss[c.name] = pss_kb(c.pid)
                await sup.stop(agents)  # the monitor has every report it needs: free the CPU
            if kind == "result":
                closing = json.loads(data)
                break
        status = await monitor.proc.wait()
        for t in joining:
            t.cancel()
        await asyncio.gather(*joining, return_exceptions=True)
    result_path = out_dir / "result.json"
    result = json.loads(result_path.read_text()) if closing and result_path.exists() else None
    return SwarmRun(result, closing, startup_s, len(agents), pss, status)


def agents_command(args) -> int:
    """`swarmpath agents`: start robots on this host, print `ready` when all are, end them on a stop."""
    from agent.lifecycle import stop_event
    from agent.zconfig import zenoh_argv

    if args.agents_per_process < 1:
        raise SystemExit("--agents-per-process must be >= 1")
    flags = [
        "--swarm",
        args.swarm,
        "--period",
        str(args.period),
        "--timeout",
        str(args.timeout if args.timeout is not None else max(2.0, 0.01 * args.agents_per_process)),
        "--repeat",
        str(args.repeat),
        "--nice",
        str(args.nice or 0),
        "--stdin-eof-exit",
        *zenoh_argv(args),
    ]
    if args.session_per_agent:
        flags.append("--session-per-agent")

    async def main() -> int:
        stop = stop_event(stdin_eof_exit=args.stdin_eof_exit)
        groups = id_groups(args.ids, args.agents_per_process)
        ensure_bytecode()
        async with Supervisor(None) as sup:
            children = [
                await sup.spawn(
                    f"agents-{k}", python_argv("agent.agent_process", "--ids", id_spec(g), *flags)
                )
                for k, g in enumerate(groups)
            ]
            async with asyncio.TaskGroup() as tg:
                for c in children:
                    tg.create_task(sup.wait_ready(c, 300.0))
            print(f"ready {len(args.ids)} agents in {len(children)} processes", flush=True)
            exits = [asyncio.ensure_future(c.proc.wait()) for c in children]
            stopper = asyncio.ensure_future(stop.wait())
            await asyncio.wait([stopper, *exits], return_when=asyncio.FIRST_COMPLETED)
            stopper.cancel()
            for e in exits:
                e.cancel()
        return 0

    try:
        return asyncio.run(main())
    except ChildFailed as exc:
        print(f"agents: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
