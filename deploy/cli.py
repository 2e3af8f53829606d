"""The `swarmpath` command: one sub-command per job, each a thin argparse layer over a module.

Modules are imported only by the sub-command that needs them: `swarmpath agent` starts in hundreds of
processes and must not pay for numpy, shapely or matplotlib.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from agent.flags import add_model_arg, integer, positive_int, positive_seconds, robot_id_arg
from agent.lifecycle import add_stdin_eof_exit_arg
from agent.protocol.keys import add_swarm_arg

EXIT_USAGE = 2  # bad input from the user: a message, no traceback


def _add_run(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from agent.core.models import CARRY_MODEL
    from agent.run.process import add_agent_args
    from deploy.launch.layout import READY_TIMEOUT, add_layout_args

    p = sub.add_parser(
        "run",
        help="plan on a scenario and write DIR/result.json and DIR/network.png",
        description="Plan a path on SCENARIO (a JSON file or the name of a shipped scenario) and write "
        "DIR/result.json and DIR/network.png. With the zenoh transport (the default) the robots run in agent "
        "processes (one per robot, or packed into one per core for a swarm bigger than this machine holds: "
        "--agents-per-process) talking over a Zenoh router on loopback, with a world service and a monitor; "
        "with --transport memory the robots run in lock-step in this process. With --verify the run is "
        "compared robot by robot with the centralized reference planner, and a mismatch makes the exit "
        "status 1.",
    )
    p.add_argument("scenario", help="scenario file, or a shipped name (see `swarmpath scenarios`)")
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    p.add_argument(
        "--transport", choices=["zenoh", "memory"], default="zenoh", help="how robots talk (default: zenoh)"
    )
    p.add_argument("--verify", action="store_true", help="compare every robot with the reference planner")
    add_model_arg(
        p,
        "the cost model to plan with, overriding the scenario's cost.model (either transport); with --carry "
        f"and neither naming one, {CARRY_MODEL}",
    )
    p.add_argument(
        "--view",
        action="store_true",
        help="zenoh: serve a live web view of the run (swarmpath view), pace rounds at --period or 0.05 s, "
        "and keep the swarm up after the result until Ctrl-C",
    )
    p.add_argument(
        "--max-rounds", type=positive_int, default=None, help="memory: give up after this many rounds"
    )
    p.add_argument(
        "--carry",
        action="store_true",
        help="once the tree settles (or at the scenario's transport.start_round), carry the object along it "
        "at transport.speed m per round (default a tenth of comm_range; over Zenoh the monitor carries it) "
        "and write result.json's `carried` block; exit 1 if it does not arrive (docs/transport.md). Where "
        f"neither --model nor the scenario names a cost model it plans with the {CARRY_MODEL} model (a line "
        "says so): the paper model's plan does not check the rectangle the box covers between two robots, "
        "and its object stops where that would touch; --model paper keeps the paper model. Robots keep "
        "each next hop 3 rounds while carrying (the paper's damping) unless the scenario's "
        "planner.next_hop_every says otherwise (1: none)",
    )
    add_layout_args(p, ready_timeout=READY_TIMEOUT)
    p.add_argument(
        "--max-wait",
        type=positive_seconds,
        default=120.0,
        metavar="S",
        help="zenoh: give up this long [s] after the start, the last event fired, or (--carry) the carried "
        "object's last progress (it moved, or the tree changed within S of its last move): a transport that "
        "keeps going is not cut off (default 120)",
    )
    add_agent_args(p)
    p.add_argument(
        "--insecure",
        action="store_true",
        help="zenoh: plain tcp, no certificates, nothing signed: ANY process on this machine can join the "
        "run, forge robots' states and change the world (default: per-run credentials in DIR/creds)",
    )
    p.add_argument(
        "--mcap",
        type=Path,
        default=None,
        metavar="FILE",
        help="also record the run as an MCAP file of ROS 2 messages (tree, path, footprints, tf, scans, "
        "per-robot diagnostics; docs/ros2.md) for Foxglove, RViz via `ros2 bag play`, PlotJuggler. "
        "memory: recorded round by round as it runs; zenoh: written from the run's timeline when it ends. "
        "Needs the extra `ros`",
    )
    p.add_argument(
        "--sensors",
        choices=["world", "ros"],
        default="world",
        help="zenoh: where the agents' readings come from: the world service (default), or ROS 2 topics the "
        "world service publishes as a simulator would, on a router of its own (docs/ros2.md)",
    )
    _add_allow_unresolvable(p)
    _add_round_time(p)
    p.set_defaults(func=_cmd_run)


def _add_round_time(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--round-time",
        type=positive_seconds,
        default=0.1,
        metavar="S",
        help="--mcap: log time of one simulated round (default 0.1 s): round r is logged at start + r*S",
    )


def _cmd_run(args: argparse.Namespace) -> int:
    from deploy.launch.run import run_command

    return run_command(args)


def _add_demo(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "demo",
        help="the embedded demo: a Fig. 6-like world, one Zenoh agent process per robot",
        description="Run the embedded demo scenario end to end over Zenoh on loopback (router, world "
        "service, monitor, one process per robot), verify it against the reference planner, and print "
        "rounds, psi, gamma, wall time and where network.png is.",
    )
    p.add_argument("--out", type=Path, default=Path("out/demo"), metavar="DIR", help="default out/demo")
    p.set_defaults(func=_cmd_demo)


def _cmd_demo(args: argparse.Namespace) -> int:
    from deploy.launch.run import demo_command

    return demo_command(args)


def _add_scenarios(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("scenarios", help="list the shipped scenarios")
    p.set_defaults(func=_cmd_scenarios)


def _cmd_scenarios(args: argparse.Namespace) -> int:
    from sim_world.fields import printable
    from sim_world.scenario import load_scenario, shipped_scenarios

    for name in shipped_scenarios():
        s = load_scenario(name)
        print(f"{name:28s} {len(s.robots):5d} robots  r={s.comm_range:g} m  {printable(s.name)}")
    return 0


def _add_router(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from deploy.launch.router import add_router_args

    p = sub.add_parser("router", help="a Zenoh router for agents, world and monitor")
    add_router_args(p)
    p.set_defaults(func=_cmd_router)


def _cmd_router(args: argparse.Namespace) -> int:
    from deploy.launch.router import run_router

    return run_router(args)


def _add_world(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from agent.zenoh.config import add_zenoh_args
    from deploy.launch import credentials

    p = sub.add_parser(
        "world",
        help="the world service: each robot's sensing over Zenoh, admin requests, ground truth",
        description="Serve SCENARIO's world over Zenoh (docs/protocol.md). With --listen and no --connect "
        "it opens in router mode, so agents may connect to it directly.",
    )
    p.add_argument("scenario", help="scenario file, or a shipped name (see `swarmpath scenarios`)")
    p.add_argument(
        "--state",
        type=Path,
        default=None,
        metavar="DIR",
        help="keep a journal of every change in DIR and replay it on start: a restart loses nothing",
    )
    p.add_argument(
        "--ros-publish",
        metavar="ENDPOINT",
        help="also publish each robot's sensing as ROS 2 topics (LaserScan, PoseArray and their ids, as "
        "rmw_zenoh puts them) on a Zenoh router of its own listening at ENDPOINT, as a simulator would "
        "(docs/ros2.md)",
    )
    _add_allow_unresolvable(p)
    add_swarm_arg(p)
    add_stdin_eof_exit_arg(p)
    add_zenoh_args(p)
    credentials.add_run_arg(p, credentials.WORLD)
    p.set_defaults(func=_cmd_world)


def _add_allow_unresolvable(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--allow-unresolvable",
        action="store_true",
        help="serve or plan on a world whose obstacles the robots' range scans cannot resolve for a model that "
        "plans from them (a tip sharper or a wall thinner than the beams see; sim_world/resolution.py), "
        "with a one-line warning instead of refusing it: its plans may then touch what the beams missed",
    )


def _cmd_world(args: argparse.Namespace) -> int:
    from sim_world.service import run_world

    return run_world(args)


def _add_agent(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from agent.run.process import add_agent_args, add_signing_args
    from agent.zenoh.config import add_zenoh_args
    from agent.zenoh.ros_sensors import add_ros_sensor_args

    p = sub.add_parser("agent", help="one robot: an asyncio agent over Zenoh")
    p.add_argument("--id", type=robot_id_arg, required=True, metavar="I", help="robot id")
    p.add_argument(
        "--sensors-log", metavar="FILE", help="replay this sensor log instead of the world service"
    )
    add_agent_args(p)
    add_signing_args(p)
    add_stdin_eof_exit_arg(p)
    add_zenoh_args(p)
    add_ros_sensor_args(p)
    p.set_defaults(func=_cmd_agent)


def _cmd_agent(args: argparse.Namespace) -> int:
    from agent.run.process import run_agents_from_args

    return run_agents_from_args(args, [args.id])


def _add_agents(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from agent.run.process import add_agent_args, parse_ids
    from agent.zenoh.config import add_zenoh_args
    from deploy.launch import credentials
    from deploy.launch.layout import READY_TIMEOUT, add_layout_args

    p = sub.add_parser(
        "agents",
        help="start many robots on this host: one process each, K per process, or as this machine holds",
        description="Start the robots --ids on this host as agent processes connected to ENDPOINT, wait "
        "until all are ready (then print `ready`), and end them all on Ctrl-C or SIGTERM.",
    )
    p.add_argument("--ids", type=parse_ids, required=True, metavar="LIST", help="robot ids, e.g. 0-49,60")
    add_layout_args(p, ready_timeout=READY_TIMEOUT)
    add_agent_args(p)
    add_stdin_eof_exit_arg(p)
    add_zenoh_args(p)
    credentials.add_run_arg(p, None)  # the identities of the run's processes that host --ids
    p.set_defaults(func=_cmd_agents)


def _cmd_agents(args: argparse.Namespace) -> int:
    from deploy.launch.swarm import agents_command

    return agents_command(args)


def _add_monitor(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from deploy.launch import credentials
    from deploy.observe.monitor import add_monitor_args

    p = sub.add_parser(
        "monitor",
        help="observe a swarm, start it, decide convergence, write result.json and network.png",
    )
    add_monitor_args(p)
    credentials.add_run_arg(p, credentials.MONITOR)
    p.set_defaults(func=_cmd_monitor)


def _cmd_monitor(args: argparse.Namespace) -> int:
    from deploy.observe.monitor import run_monitor

    return run_monitor(args)


def _add_certs(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "certs",
        help="make the CA and one certificate per router, robot, world and monitor of an inventory",
        description="Write DIR/ca.crt, DIR/ca.key and DIR/<name>.crt/.key for every identity of the "
        "inventory (router-<host>, robot-<id>, agents-<host>-<k>, world, monitor). Existing files that "
        "still match are kept and missing ones issued; a mismatch is an error unless --force, which "
        "re-creates everything, the CA included. See deploy/README.md.",
    )
    p.add_argument("--inventory", type=Path, required=True, metavar="FILE", help="inventory TOML file")
    p.add_argument("--out", type=Path, metavar="DIR", help="output directory (default: security.cert_dir)")
    p.add_argument("--force", action="store_true", help="re-create the CA and every certificate")
    p.add_argument(
        "--days", type=integer(1, 36_500), default=825, help="validity of the certificates (default: 825)"
    )
    p.set_defaults(func=_cmd_certs)


def _cmd_certs(args: argparse.Namespace) -> int:
    from deploy.hosts.certs import certs_command

    return certs_command(args)


def _add_host(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from deploy.hosts.host import add_host_args

    p = sub.add_parser(
        "host",
        help="start what an inventory assigns to this machine (router, world, agents, monitor), supervised",
        description="Start, on this machine, exactly what the inventory assigns to host NAME: its router, "
        "the world service, its agent processes and the monitor, in that order, each with its Zenoh "
        "config from the inventory (mTLS, endpoints). Restarts a child that dies; ends all on SIGTERM.",
    )
    add_host_args(p)
    p.set_defaults(func=_cmd_host)


def _cmd_host(args: argparse.Namespace) -> int:
    from deploy.hosts.host import host_command

    return host_command(args)


def _add_record(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from deploy.observe.record import add_record_args

    p = sub.add_parser(
        "record",
        help="record every robot's sensing from a running world service into a sensor log",
        description="Write a sensor log (agent/run/replay.py) from the world service reached through the "
        "connection flags: every robot's current reading, then (with --duration) each pushed change.",
    )
    add_record_args(p)
    p.set_defaults(func=_cmd_record)


def _cmd_record(args: argparse.Namespace) -> int:
    from deploy.observe.record import record_command

    return record_command(args)


def _add_export(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "export",
        help="write a finished run's folder as an MCAP recording of ROS 2 messages",
        description="Write DIR (a `swarmpath run --out` folder of a Zenoh run: its timeline.msgpack and "
        "result.json) as an MCAP file (profile ros2, schemas ros2msg, messages cdr) that Foxglove, "
        "Lichtblick, PlotJuggler and `ros2 bag play` open: the tree, the path, the object's footprints, "
        "obstacles and doors, tf, the robots' scans and diagnostics, in the `world` frame (docs/ros2.md). "
        "A memory run keeps no timeline: record it with `swarmpath run --transport memory --mcap FILE`. "
        "Needs the extra `ros`.",
    )
    p.add_argument("dir", type=Path, metavar="DIR", help="the run's folder (its --out)")
    p.add_argument("--mcap", type=Path, required=True, metavar="FILE", help="the recording to write")
    _add_round_time(p)
    p.set_defaults(func=_cmd_export)


def _cmd_export(args: argparse.Namespace) -> int:
    from deploy.ros.mcap import export_command

    return export_command(args)


def _add_ros(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from deploy.ros.gateway import add_ros_args

    p = sub.add_parser(
        "ros",
        help="play a recording or a run's folder to ROS 2 nodes on rmw_zenoh (a gateway)",
        description="Put SOURCE's ROS 2 messages (a `--mcap` recording or a run's folder) on Zenoh as "
        "rmw_zenoh_cpp does: each topic's data key with its type hash, every sample with rmw_zenoh's "
        "attachment, the node's and the publishers' liveliness tokens, so that `ros2 topic list`, "
        "`ros2 topic echo` and RViz on rmw_zenoh see a node publishing the run (docs/ros2.md). With --live "
        "instead of SOURCE: a running swarm (--run DIR, or --connect/--cfg), as it changes. The ROS side "
        "is rmw_zenohd at tcp/127.0.0.1:7447 unless --ros-connect says otherwise. Needs the extra `ros`.",
    )
    add_ros_args(p)
    p.set_defaults(func=_cmd_ros)


def _cmd_ros(args: argparse.Namespace) -> int:
    from deploy.ros.gateway import ros_command

    return ros_command(args)


def _add_sweep(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """`swarmpath sweep alpha|degree`: the paper's experiments (arguments and logic: deploy.experiments.sweep_args)."""
    from deploy.experiments.sweep_args import add_sweep_parser

    add_sweep_parser(sub)


def _add_inject(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from deploy.launch import credentials
    from deploy.launch.rogue import add_inject_rogue
    from deploy.observe.inject import add_inject_parser

    add_inject_rogue(add_inject_parser(sub))
    credentials.add_run_arg(sub.choices["inject"], credentials.OPERATOR)


def _add_view(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from deploy.launch import credentials
    from deploy.web.cli import add_view_parser

    add_view_parser(sub)
    credentials.add_run_arg(sub.choices["view"], credentials.OPERATOR)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="swarmpath",
        description="Distributed path planning for collective transport: a robot swarm builds a "
        "shortest-path tree toward a goal robot.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_demo(sub)
    _add_run(sub)
    _add_scenarios(sub)
    _add_router(sub)
    _add_world(sub)
    _add_agent(sub)
    _add_agents(sub)
    _add_monitor(sub)

    _add_certs(sub)
    _add_host(sub)
    _add_record(sub)
    _add_export(sub)
    _add_ros(sub)

    _add_inject(sub)
    _add_view(sub)
    _add_sweep(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "run", None) is not None and args.run_as is not None:
        from deploy.launch import credentials

        try:
            credentials.apply_run(args)  # --run DIR: the connection flags of its identity in that run
        except credentials.RunError as exc:
            print(f"swarmpath: {exc}", file=sys.stderr)
            return EXIT_USAGE
    try:
        code: int = args.func(args)
        return code
    except KeyboardInterrupt:
        print("swarmpath: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        # ScenarioError can only have been raised if the scenario module was loaded
        scenario = sys.modules.get("sim_world.scenario")
        if scenario is not None and isinstance(exc, scenario.ScenarioError):
            print(f"swarmpath: error: {exc}", file=sys.stderr)
            return EXIT_USAGE
        raise


if __name__ == "__main__":
    from agent.lifecycle import exit_now

    exit_now(main())
