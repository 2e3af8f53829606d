"""The world service as a robot simulator on ROS 2 (`swarmpath world --ros-publish ENDPOINT`, which
`swarmpath run --sensors ros` gives it): each robot's sensing as the topics a ROS 2 driver publishes
(agent/ros/readings.py reads them; docs/ros2.md, "A robot's sensors from ROS 2"), on a Zenoh router of
its own at ENDPOINT as rmw_zenoh puts them: data key, attachment, node and publisher tokens
(agent/ros/keys.py). It publishes on every change of the world, before the service answers or
pushes anything of it, and every REPUBLISH_S seconds the same again, as a driver publishes at its
rate, so an agent that subscribes late gets its sensing. Its clock is the world's versions: robot i's
messages are stamped (sec, 0) with the version at which i's sensing last changed, as the world
service's own readings are numbered, so the monitor tells the robots that have taken a change from
those that have not (agent/ros/readings.py takes the stamp as the reading's version).

The scan: without a scan in the scenario, BEAMS beams of which the first points at the world's nearest
obstacle point and reads its distance (the world's exact d_min and bearing, up to float32), the others
cast against the obstacles, closed doors and walls; with one (sensing.scan), the scan the robots sense,
beam k at 2 pi k / B, whose nearest beam is then the obstacle the agents see (within the scan's
resolution of the world's nearest point).
"""

from __future__ import annotations

import asyncio
import math
import os
from collections.abc import Mapping
from typing import Any

import numpy as np
import zenoh

from agent.ros import cdr, keys
from sim_world.world import World

BEAMS = 90  # a scan's beams when the scenario has none: one every 4 degrees
REPUBLISH_S = 1.0  # [s]


class RosTopicsPublisher:
    """One ROS 2 node on a Zenoh session, publishing every robot's three topics."""

    def __init__(self, session: zenoh.Session, *, domain: int = 0, node: str = "swarmpath_world") -> None:
        self.session = session
        self.domain = domain
        self.node = keys.Node(domain, str(session.zid()), 0, node)
        self._held: list[Any] = [session.liveliness().declare_token(self.node.token())]
        self._pubs: dict[str, tuple[Any, keys.Attachments]] = {}

    def _put(self, topic: str, msgtype: str, payload: bytes, stamp_ns: int) -> None:
        pub = self._pubs.get(topic)
        if pub is None:
            type_hash = cdr.TYPE_HASH[msgtype]
            eid = len(self._pubs) + 1
            self._held.append(
                self.session.liveliness().declare_token(
                    self.node.publisher_token(eid, topic, msgtype, type_hash)
                )
            )
            declared = self.session.declare_publisher(
                keys.data_key(self.domain, topic, msgtype, type_hash), reliability=zenoh.Reliability.RELIABLE
            )
            pub = self._pubs[topic] = (declared, keys.Attachments(os.urandom(keys.GID_SIZE)))
        declared, attachments = pub
        declared.put(payload, attachment=attachments.next(stamp_ns))

    def publish(self, world: World, versions: Mapping[int, int]) -> None:
        """Every robot's sensing, robot i's stamped with versions[i] (the world service's
        sense_version)."""
        readings = world.sense_all()
        ids = world.robot_ids()
        spec = world.scan
        if spec is None:
            first = np.array([[float(np.float32(readings[i].obstacle_bearing))] for i in ids]).reshape(-1, 1)
            bearings = first + 2.0 * math.pi * np.arange(BEAMS) / BEAMS
            beams = world.cast(bearings) if ids else np.zeros((0, BEAMS))
        for k, rid in enumerate(ids):
            r = readings[rid]
            stamp = versions.get(rid, world.version) * 1_000_000_000
            frame = f"robot_{rid}"
            if spec is None:
                a0 = float(bearings[k, 0])
                row = np.maximum(beams[k], r.obstacle_range)  # none nearer than the nearest point
                row[0] = r.obstacle_range
                scan = cdr.encode_laser_scan(
                    stamp, frame, a0, 2 * math.pi / BEAMS, float(row.max()), row.tolist()
                )
            else:
                step = 2 * math.pi / spec.beams
                scan = cdr.encode_laser_scan(stamp, frame, 0.0, step, spec.max_range, r.scan)
            poses = [
                (n.range * math.cos(n.bearing), n.range * math.sin(n.bearing), 0.0,
                 0.0, 0.0, math.sin(n.rel_heading / 2), math.cos(n.rel_heading / 2))
                for n in r.neighbors
            ]  # fmt: skip
            self._put(f"/robot_{rid}/scan", cdr.LASER_SCAN, scan, stamp)
            self._put(f"/robot_{rid}/neighbour_ids", cdr.UINT32_ARRAY,
                      cdr.encode_uint32_array([n.id for n in r.neighbors]), stamp)  # fmt: skip
            self._put(
                f"/robot_{rid}/neighbours", cdr.POSE_ARRAY, cdr.encode_pose_array(stamp, frame, poses), stamp
            )

    async def repeat(self, world: World, versions: Mapping[int, int]) -> None:
        """The same again every REPUBLISH_S seconds; until cancelled."""
        while True:
            await asyncio.sleep(REPUBLISH_S)
            self.publish(world, versions)

    def close(self) -> None:
        for declared, _att in self._pubs.values():
            declared.undeclare()
        for token in reversed(self._held):
            token.undeclare()
