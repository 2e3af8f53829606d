"""An agent process: one or more robots, one asyncio event loop, one Zenoh session (or one per robot).

    python -m agent.run.process --ids 0-49 --connect tcp/127.0.0.1:7447 [--period S] [--timeout S]
        [--roster FILE --sign-key FILE] [--sensors ros --ros-connect ENDPOINT --scan TOPIC ...]

(`swarmpath agent --id I` runs this with one id.) The process asks the world service for the mission
and each robot's first reading, prints one line `ready <n>` on stdout once every robot's neighbours
are watched, and starts round 0 when the world says the swarm was started (or a neighbour's message
shows it already runs). Given a roster and its signing key, it speaks the signed wire (docs/security.md,
"Signed routing state"). It ends on SIGTERM/SIGINT, when stdin closes (with --stdin-eof-exit, which the
launchers use so that no agent outlives them), or when all its robots have left the world.

This module imports only asyncio, msgpack, zenoh and the agent package: it is what hundreds of
processes start, so it stays small.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import signal
import sys
from collections.abc import Callable, Coroutine
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import zenoh

from agent.core.models import model_of, model_part
from agent.core.synchronizer import SyncConfig
from agent.core.types import Mission
from agent.flags import MAX_ROBOTS, positive_seconds, seconds
from agent.interfaces import Sensors
from agent.lifecycle import (
    add_stdin_eof_exit_arg,
    run_event_loop,
    settle_garbage_collector,
    starting_garbage_collector,
    stop_event,
    unless_stopped,
)
from agent.protocol.keys import DEFAULT_SWARM, Keys, add_swarm_arg, id_spans
from agent.protocol.messages import MessageError, unpack_map
from agent.run.agent import Agent, AgentConfig, UnfitMission
from agent.run.replay import ReplaySensors, SensorLog, load_sensor_log
from agent.signing.args import add_signing_args, signing_from_args
from agent.zenoh.actuator import actuator_of, actuators_of
from agent.zenoh.config import add_zenoh_args, config_from_args
from agent.zenoh.hub import Hub
from agent.zenoh.mission import fetch_mission, follow_mission
from agent.zenoh.ros_sensors import BulkRosSensors, RosSensors, RosTopics, add_ros_sensor_args, ros_from_args
from agent.zenoh.statebus import StateBus
from agent.zenoh.transport import ZenohTransport
from agent.zenoh.world_sensors import BulkWorldSensors, WorldServiceSensors

if TYPE_CHECKING:  # agent.signing.material brings cryptography: loaded only in signed mode
    from agent.signing.signers import Signing


def parse_ids(spec: str) -> list[int]:
    """'0-3,7,9-10' -> [0, 1, 2, 3, 7, 9, 10]."""
    out: list[int] = []
    for part in spec.split(","):
        part = part.strip()
        if not part:
            continue
        lo, sep, hi = part.partition("-")
        if not lo.isdigit() or (sep and not hi.isdigit()):
            raise argparse.ArgumentTypeError(f"bad id list {spec!r} (expected e.g. 0-49,60)")
        a, b = int(lo), int(hi) if sep else int(lo)
        if b < a:
            raise argparse.ArgumentTypeError(f"bad id range {part!r}")
        if b >= MAX_ROBOTS:  # checked before the range is made: "0-999999999" must not fill the memory
            raise argparse.ArgumentTypeError(f"bad id range {part!r} (robot ids are < {MAX_ROBOTS})")
        out.extend(range(a, b + 1))
    if not out:
        raise argparse.ArgumentTypeError("no robot ids given")
    return sorted(set(out))


def id_spec(ids: list[int]) -> str:
    """[0, 1, 2, 5] -> '0-2,5' (what parse_ids reads)."""
    runs: list[list[int]] = []  # [first, last] of each run of consecutive ids
    for i in sorted(ids):
        if runs and i == runs[-1][1] + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    return ",".join(f"{a}-{b}" if b != a else f"{a}" for a, b in runs)


SECONDS_PER_PACKED_ROBOT = 0.01  # [s] of silence timeout per robot a process hosts, beyond the default


def packed_timeout(robots_per_process: int) -> float:
    """[s] the silence timeout launchers give a process of this many robots: one hosting hundreds needs
    longer for its first rounds than a lone robot."""
    return max(SyncConfig().timeout, SECONDS_PER_PACKED_ROBOT * robots_per_process)


@dataclass(frozen=True, kw_only=True)
class AgentOptions:
    """What a launcher chooses for the agent processes it starts: the flags of add_agent_args."""

    swarm: str = DEFAULT_SWARM
    period: float = SyncConfig().period  # [s] minimum round duration
    timeout: float | None = None  # [s] silence timeout; None: packed_timeout(robots per process)
    repeat: float = SyncConfig().repeat  # [s] re-publish interval while waiting
    nice: int = 0  # CPU priority steps below the launcher
    session_per_agent: bool = False

    def argv(self, ids: list[int], robots_per_process: int | None = None) -> list[str]:
        """The agent process's flags for robots `ids` (--ids first); the packed timeout counts
        robots_per_process robots (default: len(ids))."""
        per_process = len(ids) if robots_per_process is None else robots_per_process
        timeout = self.timeout if self.timeout is not None else packed_timeout(per_process)
        out = ["--ids", id_spec(ids), "--swarm", self.swarm, "--period", str(self.period)]
        out += ["--timeout", str(timeout), "--repeat", str(self.repeat)]
        if self.nice:
            out += ["--nice", str(self.nice)]
        if self.session_per_agent:
            out.append("--session-per-agent")
        return out


def agent_options(args: argparse.Namespace) -> AgentOptions:
    """The AgentOptions that add_agent_args's flags ask for."""
    return AgentOptions(
        swarm=args.swarm,
        period=args.period,
        timeout=args.timeout,
        repeat=args.repeat,
        nice=args.nice or 0,
        session_per_agent=args.session_per_agent,
    )


def add_agent_args(parser: argparse.ArgumentParser) -> None:
    """Flags shared by every command that starts agents (AgentOptions.argv writes them)."""
    add_swarm_arg(parser)
    add_round_args(parser)
    parser.add_argument(
        "--nice",
        type=nice_level,
        default=None,
        metavar="N",
        help="run the agent processes N steps lower in CPU priority (0-19; default 0, `swarmpath run` 5: on "
        "a host shared with the router and the observer, hundreds of agents must not starve them)",
    )
    parser.add_argument(
        "--session-per-agent", action="store_true", help="one session per robot, not per process"
    )


def add_round_args(parser: argparse.ArgumentParser, *, repeat: float | None = None) -> None:
    """The agents' round timing (SyncConfig): also given by `swarmpath host` for the agents it starts.
    `repeat` replaces the synchronizer's default re-publish interval where a launcher needs another."""
    d = SyncConfig(repeat=SyncConfig().repeat if repeat is None else repeat)
    parser.add_argument(
        "--period", type=seconds, default=d.period, metavar="S", help="minimum round duration [s] (default 0)"
    )
    parser.add_argument(
        "--timeout",
        type=seconds,
        default=None,
        metavar="S",
        help=f"drop a neighbour silent this long while waited for [s] (default {d.timeout:g}; launchers "
        f"give big packed processes {SECONDS_PER_PACKED_ROBOT:g} s per robot)",
    )
    parser.add_argument(
        "--repeat",
        type=seconds,
        default=d.repeat,
        metavar="S",
        help=f"re-publish the current state this often while waiting [s] (default {d.repeat:g})",
    )


def nice_level(text: str) -> int:
    if not text.isdigit() or int(text) > 19:
        raise argparse.ArgumentTypeError(f"{text!r} is not a niceness step within 0..19")
    return int(text)


def lower_priority(args: argparse.Namespace) -> None:
    if args.nice:
        os.nice(args.nice)


def agent_config(args: argparse.Namespace) -> AgentConfig:
    timeout = SyncConfig().timeout if args.timeout is None else args.timeout
    for name, value in (("period", args.period), ("timeout", timeout), ("repeat", args.repeat)):
        if value < 0:
            raise SystemExit(f"--{name} must be >= 0")
    return AgentConfig(sync=SyncConfig(timeout=timeout, period=args.period, repeat=max(args.repeat, 0.01)))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m agent.run.process", description=__doc__.split("\n\n")[0])
    p.add_argument("--ids", type=parse_ids, required=True, metavar="LIST", help="robot ids, e.g. 0-49,60")
    add_agent_args(p)
    add_stdin_eof_exit_arg(p)
    p.add_argument("--sensors-log", metavar="FILE", help="replay this sensor log, not the world service")
    p.add_argument(
        "--ready-timeout",
        type=positive_seconds,
        default=None,
        metavar="S",
        help="wait this long for the world service's mission and first readings [s] (default 30 and 120; "
        "launchers pass their --ready-timeout)",
    )
    add_signing_args(p)
    add_zenoh_args(p)
    add_ros_sensor_args(p)
    return p


def _started(payload: bytes) -> bool:
    try:
        return bool(unpack_map(payload, "start").get("started"))
    except MessageError:
        return False


def kill_self() -> None:
    """inject kill: a robot alone in its process dies like a crash."""
    os.kill(os.getpid(), signal.SIGKILL)


class _Robots(Protocol):
    """The robots of this process: one Agent each, or one PackedAgents for them all."""

    def start(self) -> None: ...

    def stop(self) -> None: ...

    async def wait_ready(self) -> None: ...

    def runs(self) -> list[Coroutine[Any, Any, str]]: ...

    def set_mission(self, mission: Mission) -> None: ...

    def close(self) -> None: ...


class _EachAlone:
    """One Agent (scalar node, own synchronizer) per robot: alone, a session each, or a sensor-log replay."""

    def __init__(
        self,
        ids: list[int],
        mission: Mission,
        hubs: list[Hub],
        keys: Keys,
        config: AgentConfig,
        waits: dict[str, float],
        replay: SensorLog | None,
        signing: Signing | None,
        make_agent: Callable[..., Agent] = Agent,
        ros: tuple[Hub, RosTopics] | None = None,
    ) -> None:
        share = [ids[k :: len(hubs)] for k in range(len(hubs))]  # the robots of each session
        model = mission.cost.model
        self.buses = [StateBus(hub, keys, own, signing, mission.goal, model) for hub, own in zip(hubs, share)]
        self.agents: list[Agent] = []
        # the model's kind of signer, in signed mode only (agent.signing brings cryptography)
        kind: Any = None if signing is None else model_part(model_of(mission), lambda p: p.lone_signer)
        for k, rid in enumerate(ids):
            bus = self.buses[k % len(hubs)]
            sensors: Sensors = (
                ReplaySensors(replay, rid)
                if replay
                else RosSensors(ros[0], ros[1], rid, **waits)
                if ros
                else WorldServiceSensors(bus.hub, keys, rid, **waits)
            )
            signer = None if signing is None else signing.lone(rid, mission.goal, kind)
            transport = ZenohTransport(bus, rid)
            a = actuator_of(bus.hub, keys, sensors, rid)  # None: a replay's or ROS topics' robot
            self.agents.append(
                make_agent(rid, mission, transport, sensors, config, signer=signer, actuator=a)
            )
        if len(self.agents) == 1:
            self.agents[0].on_kill = kill_self

    def start(self) -> None:
        for a in self.agents:
            a.start()

    def stop(self) -> None:
        for a in self.agents:
            a.stop()

    async def wait_ready(self) -> None:
        for a in self.agents:
            await a.ready.wait()

    def runs(self) -> list[Coroutine[Any, Any, str]]:
        return [self._run_one(a) for a in self.agents]

    def set_mission(self, mission: Mission) -> None:
        for a in self.agents:
            a.set_mission(mission)

    @staticmethod
    async def _run_one(a: Agent) -> str:
        try:
            return await a.run()
        finally:
            a.transport.close()
            a.sensors.close()

    def close(self) -> None:
        for bus in self.buses:
            bus.close()


class _Packed:
    """All the robots of the process stepped as one batch (agent/run/packed/loop.py)."""

    def __init__(
        self,
        ids: list[int],
        mission: Mission,
        hub: Hub,
        keys: Keys,
        config: AgentConfig,
        waits: dict[str, float],
        signing: Signing | None,
        ros: tuple[Hub, RosTopics] | None = None,
    ) -> None:
        # Imported here: numpy comes with it, which a one-robot process (hundreds of them start at once)
        # has no use for.
        from agent.run.packed.loop import packed_kind
        from agent.signing.batches import batch_signer
        from agent.zenoh.batches import ZenohBatchTransport

        net = ZenohBatchTransport(hub, keys, id_spans(ids))
        signer = None if signing is None else batch_signer(signing, mission.goal)
        sensors = (
            BulkRosSensors(ros[0], ros[1], ids, **waits) if ros else BulkWorldSensors(hub, keys, ids, **waits)
        )
        act = actuators_of(hub, keys, sensors)
        self.agents = packed_kind(mission)(ids, mission, net, sensors, config, signer=signer, actuator=act)

    def start(self) -> None:
        self.agents.start()

    def stop(self) -> None:
        self.agents.stop()

    async def wait_ready(self) -> None:
        await self.agents.ready.wait()

    def runs(self) -> list[Coroutine[Any, Any, str]]:
        return [self.agents.run()]

    def set_mission(self, mission: Mission) -> None:
        self.agents.set_mission(mission)

    def close(self) -> None:
        self.agents.close()


async def run_host(
    ids: list[int],
    conf: zenoh.Config,
    keys: Keys,
    config: AgentConfig,
    *,
    session_per_agent: bool = False,
    stdin_eof_exit: bool = False,
    sensors_log: str | None = None,
    ready_timeout: float | None = None,
    signing: Signing | None = None,
    make_agent: Callable[..., Agent] = Agent,  # a robot alone: the liar (agent/run/liar.py) makes its own
    ros: tuple[RosTopics, zenoh.Config] | None = None,  # sensing from ROS 2 topics, on their own session
) -> int:
    starting_garbage_collector()  # until ready: start-up builds a node per robot
    loop = asyncio.get_running_loop()
    waits = {} if ready_timeout is None else {"timeout": ready_timeout}  # else each wait's own default
    stop = stop_event(stdin_eof_exit=stdin_eof_exit)
    with contextlib.ExitStack() as stack:
        n_sessions = len(ids) if session_per_agent else 1
        hubs = [Hub(stack.enter_context(zenoh.open(conf)), loop) for _ in range(n_sessions)]
        for hub in hubs:
            stack.callback(hub.close)
        # sensing from a recorded log instead of the world (agent/run/replay.py), or from ROS 2
        replay = None if sensors_log is None else load_sensor_log(sensors_log)
        ros_side = None
        if ros is not None:
            ros_side = (Hub(stack.enter_context(zenoh.open(ros[1])), loop), ros[0])
            stack.callback(ros_side[0].close)
        mission = (
            replay.mission if replay else await unless_stopped(fetch_mission(hubs[0], keys, **waits), stop)
        )
        if mission is None:
            return 0
        if len(ids) > 1 and n_sessions == 1 and replay is None:
            swarm: _Robots = _Packed(ids, mission, hubs[0], keys, config, waits, signing, ros_side)
        else:
            swarm = _EachAlone(ids, mission, hubs, keys, config, waits, replay, signing, make_agent, ros_side)
        stack.callback(swarm.close)

        def on_start(payload: bytes) -> None:
            if _started(payload):
                swarm.start()

        hubs[0].subscribe(keys.start, on_start)
        if replay is None:  # the object measured anew: every robot plans with the new size
            follow_mission(hubs[0], keys, mission, swarm.set_mission)

        async def announce() -> None:
            await swarm.wait_ready()
            settle_garbage_collector()
            print(f"ready {len(ids)}", flush=True)
            if replay is not None:  # no world to start the swarm: the log is the world
                swarm.start()
            for _key, ok, payload in await hubs[0].get(keys.start, timeout=5.0):
                if ok:
                    on_start(payload)

        async with asyncio.TaskGroup() as tg:
            runs = [tg.create_task(run) for run in swarm.runs()]
            announcer = tg.create_task(announce())
            stopper = tg.create_task(stop.wait())
            running = set(runs)
            while running and not stop.is_set():  # until a stop, or every robot has left the world
                await asyncio.wait([stopper, *running], return_when=asyncio.FIRST_COMPLETED)
                running = {t for t in running if not t.done()}
            stopper.cancel()
            announcer.cancel()
            swarm.stop()
            # A robot still starting up (waiting for the world, or for its neighbours' sources) does
            # not look at its stop flag: end it.
            for task in runs:
                task.cancel()
    return 0


def run_agents_from_args(
    args: argparse.Namespace, ids: list[int], make_agent: Callable[..., Agent] = Agent
) -> int:
    try:
        keys = Keys(args.swarm)
    except ValueError as exc:
        print(f"agent: {exc}", file=sys.stderr)
        return 2
    try:
        signing = signing_from_args(args, ids)
        ros = ros_from_args(args, ids)
    except ValueError as exc:
        print(f"agent: {exc}", file=sys.stderr)
        return 2
    conf = config_from_args(args, "client")
    lower_priority(args)
    code = 1
    try:
        code = run_event_loop(
            run_host(
                ids,
                conf,
                keys,
                agent_config(args),
                session_per_agent=args.session_per_agent,
                stdin_eof_exit=args.stdin_eof_exit,
                sensors_log=getattr(args, "sensors_log", None),
                ready_timeout=getattr(args, "ready_timeout", None),
                signing=signing,
                make_agent=make_agent,
                ros=ros,
            )
        )
    except* (TimeoutError, UnfitMission) as group:
        for err in group.exceptions:
            print(f"agent: {err}", file=sys.stderr)
        code = 2 if group.subgroup(UnfitMission) else 1
    except* KeyboardInterrupt:
        code = 130
    return code


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_agents_from_args(args, args.ids)


if __name__ == "__main__":
    from agent.lifecycle import exit_now

    exit_now(main())
