"""`swarmpath ros --live`: a running swarm's ROS 2 messages on the ROS side's Zenoh, as it changes.

An observer like the monitor and the web view (deploy/observe/view.py SwarmView over the swarm's
session: the world's truth, the robots' reports and liveliness), with the operator's credentials
under `--run DIR`. Two sessions: the swarm's (its router, its mTLS and access control) and the ROS
side's (rmw_zenohd's, deploy/ros/gateway.py), which share nothing, so no ROS 2 node ever reaches the
swarm's keys. A frame (deploy/ros/frames.py Framer) is put whenever the tree, the path, the doors or
the robots' liveliness changed, at most every MIN_INTERVAL, and again every REPEAT even if nothing
did, stamped now: a tool that subscribes late (RViz) gets the state within that, and tf stays fresh.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
from collections.abc import Callable
from typing import Any

MIN_INTERVAL = 0.25  # [s] between two frames: the timeline's pace
REPEAT = 1.0  # [s] an unchanged frame is put again after this; Ctrl-C ends the gateway within it
WORLD_WAIT = 30.0  # [s] for the swarm's world service to answer


def _same(a: Any, b: Any) -> bool:
    return (
        a is not None
        and a.robots == b.robots
        and a.path == b.path
        and dict(a.doors) == dict(b.doors)
        and a.poses.shape == b.poses.shape
        and bool((a.poses == b.poses).all())
    )


async def run_live(
    swarm_conf: Any, ros_conf: Any, args: argparse.Namespace, say: Callable[[str], None]
) -> int:
    import time

    import zenoh

    from agent.lifecycle import stop_event
    from agent.protocol.keys import Keys
    from agent.protocol.messages import MessageError
    from agent.zenoh.hub import Hub
    from deploy.observe.view import SwarmView, watch
    from deploy.ros.frames import Framer
    from deploy.ros.gateway import Gateway
    from deploy.ros.messages import Builder
    from sim_world import world_client
    from sim_world.world_client import WorldRefused

    loop = asyncio.get_running_loop()
    stop = stop_event()
    keys = Keys(args.swarm)
    frames = 0
    with zenoh.open(swarm_conf) as session, zenoh.open(ros_conf) as ros:
        hub = Hub(session, loop)
        try:
            await world_client.wait_world(hub, keys, WORLD_WAIT)
            view = SwarmView(await world_client.truth(hub, keys))
            wake, refresh = asyncio.Event(), asyncio.Event()

            def on_world_change(_payload: bytes) -> None:
                refresh.set()
                wake.set()

            watch(hub, keys, view, wake)
            hub.subscribe(keys.events, on_world_change)
            gw = Gateway(ros, domain=args.domain, humble=args.distro == "humble", node=args.node, block=False)
            framer, builder = Framer(view.world), Builder(view.scenario)
            say(f"ready ros: node {gw.node.name} on domain {args.domain}, swarm {args.swarm}")
            last, last_at = None, float("-inf")
            while not stop.is_set():
                if refresh.is_set():
                    refresh.clear()
                    with contextlib.suppress(TimeoutError, WorldRefused, MessageError):
                        view.set_truth(await world_client.truth(hub, keys, timeout=5.0))
                    if view.scenario is not builder.scenario:  # another world behind the same keys
                        framer, builder = Framer(view.world), Builder(view.scenario)
                world = view.world
                reports = view.plan_reports(set(world.robot_ids()))
                frame = framer.frame(world, reports, view.status()["round"], live=set(view.live()))
                now = loop.time()
                if frame.scans is not None or not _same(last, frame) or now - last_at >= REPEAT:
                    for m in builder.messages(frame, time.time_ns()):
                        gw.put(m.topic, m.msgtype, builder.serialize(m))
                    last, last_at = frame, now
                    frames += 1
                await asyncio.sleep(MIN_INTERVAL)
                wake.clear()
                with contextlib.suppress(TimeoutError):  # nothing new: the frame is put again
                    async with asyncio.timeout(REPEAT):
                        await wake.wait()
        finally:
            hub.close()
    say(f"ros: put {frames} frames")
    return 0


def live_command(args: argparse.Namespace, say: Callable[[str], None] = print) -> int:
    from agent.zenoh.config import config_from_args
    from deploy.ros.gateway import ros_config

    return asyncio.run(run_live(config_from_args(args), ros_config(args), args, say))
