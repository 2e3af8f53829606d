"""`swarmpath ros SOURCE --connect ENDPOINT`: a run's ROS 2 messages put on Zenoh as rmw_zenoh puts them.

SOURCE is a recording (`run --mcap`, `export`) or a finished run's folder (read as `export` reads it,
stamped from now). The gateway is one ROS 2 node to the graph (a node token, one publisher token per
topic: `ros2 node list` and `ros2 topic list` show them) and puts every message's CDR on its topic's
data key with the 33-byte attachment (agent/ros/keys.py), paced at the recording's log times
(--speed). So RViz, `ros2 topic echo` or any node on rmw_zenoh_cpp connected to the same Zenoh router
(rmw_zenohd, tcp/127.0.0.1:7447 by default) sees the run as if a ROS 2 node published it.

Playback is paced by waiting on an Event until each message's time: that is the recording's clock,
not a wait for something to happen; Ctrl-C ends it at once.
"""

from __future__ import annotations

import argparse
import secrets
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agent.ros import keys

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"  # rmw_zenohd's port
# [s] for the router to take a playback's last puts: a slow subscriber holds it back (BLOCK)
DELIVERY_WAIT = 60.0


@dataclass(frozen=True)
class Item:
    log_ns: int
    topic: str
    msgtype: str
    cdr: bytes


def items_of(source: Path, round_s: float) -> tuple[dict[str, str], Iterator[Item]]:
    """(each topic's type, the messages in log-time order) of a recording or a run's folder;
    ValueError, with what is wrong, if it is neither."""
    if source.is_dir():
        return _folder_items(source, round_s)
    from rosbags.rosbag2.errors import ReaderError
    from rosbags.rosbag2.storage_mcap import McapReader

    reader = McapReader(source)
    try:
        reader.open()
    except ReaderError as exc:
        raise ValueError(f"{source}: not an MCAP recording: {exc}") from None
    topics = {c.topic: c.msgtype for c in reader.connections}

    def read() -> Iterator[Item]:
        try:
            for conn, t, data in reader.messages(reader.connections):
                yield Item(t, conn.topic, conn.msgtype, bytes(data))
        finally:
            reader.close()

    return topics, read()


def _folder_items(folder: Path, round_s: float) -> tuple[dict[str, str], Iterator[Item]]:
    from deploy.ros.frames import folder_frames
    from deploy.ros.messages import Builder

    world, frames = folder_frames(folder)
    builder = Builder(world.scenario)
    start = time.time_ns()
    out: list[Item] = []
    for frame in frames:
        stamp = start + frame.round * round(round_s * 1e9)
        out += [Item(stamp, m.topic, m.msgtype, builder.serialize(m)) for m in builder.messages(frame, stamp)]
    return {i.topic: i.msgtype for i in out}, iter(out)


class Gateway:
    """One node's liveliness token on an open Zenoh session, and a publisher (its token, its data key,
    its attachments) per topic, made when first asked for."""

    def __init__(self, session: Any, *, domain: int, humble: bool, node: str, block: bool = True) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.session = session
        self.domain = domain
        self.humble = humble
        self.block = block  # a playback loses nothing; a live feed must not stall its observer
        self._ts = get_typestore(Stores.ROS2_HUMBLE)
        self.node = keys.Node(domain=domain, zid=str(session.zid()), nid=0, name=node)
        self.matched = threading.Event()
        self._held: list[Any] = [session.liveliness().declare_token(self.node.token())]
        self._pubs: dict[str, tuple[Any, keys.Attachments]] = {}

    def publisher(self, topic: str, msgtype: str) -> tuple[Any, keys.Attachments]:
        found = self._pubs.get(topic)
        if found is not None:
            return found
        import zenoh

        type_hash = keys.NO_TYPE_HASH if self.humble else self._ts.hash_rihs01(msgtype)
        eid = len(self._pubs) + 1  # the node is entity 0
        self._held.append(
            self.session.liveliness().declare_token(self.node.publisher_token(eid, topic, msgtype, type_hash))
        )
        pub = self.session.declare_publisher(
            keys.data_key(self.domain, topic, msgtype, type_hash),
            congestion_control=zenoh.CongestionControl.BLOCK if self.block else zenoh.CongestionControl.DROP,
            reliability=zenoh.Reliability.RELIABLE,
            priority=zenoh.Priority.DATA,
        )
        self._held.append(pub.declare_matching_listener(self._on_matching))
        made = self._pubs[topic] = pub, keys.Attachments(secrets.token_bytes(keys.GID_SIZE))
        return made

    def _on_matching(self, status: Any) -> None:
        if status.matching:
            self.matched.set()

    def delivered(self, timeout: float, stop: threading.Event) -> bool:
        """Whether the router has taken every message put so far, within `timeout` seconds. A session
        closed while its puts still queue loses them (../shared/ZENOH_NOTES.md). A query on the puts'
        priority lane leaves behind them, and the router answers it only after routing all of them, so
        its answer is the receipt: the key's verbatim chunk `@swarmpath` is one that no wildcard
        queryable matches, so the router answers it alone, at once. A session without a router finishes
        the query itself, with no route: no receipt either."""
        import zenoh

        if not self.session.info.routers_zid():
            return False
        done = threading.Event()
        self.session.get(
            f"@swarmpath/delivered/{self.session.zid()}",
            zenoh.handlers.Callback(lambda _reply: None, done.set),
            timeout=timeout + 1.0,  # the deadline is ours: an answer after it is no receipt
            priority=zenoh.Priority.DATA,
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        deadline = time.monotonic() + timeout
        while not done.wait(min(0.2, max(deadline - time.monotonic(), 0.0))):  # Ctrl-C between waits
            if stop.is_set() or time.monotonic() >= deadline:
                return False
        return bool(self.session.info.routers_zid())

    def put(self, topic: str, msgtype: str, cdr: bytes) -> None:
        pub, attachments = self.publisher(topic, msgtype)
        pub.put(cdr, attachment=attachments.next(time.time_ns()))

    def play(self, items: Iterator[Item], speed: float, stop: threading.Event) -> int:
        """Put every message, at its log time divided by `speed` after the first (0: at once);
        returns how many were put."""
        count = 0
        first: int | None = None
        t0 = time.monotonic()
        for item in items:
            if first is None:
                first = item.log_ns
            if speed > 0:
                due = t0 + (item.log_ns - first) / 1e9 / speed
                if stop.wait(max(due - time.monotonic(), 0.0)):
                    break
            elif stop.is_set():
                break
            self.put(item.topic, item.msgtype, item.cdr)
            count += 1
        return count


def ros_config(args: argparse.Namespace) -> Any:
    """The Zenoh config of the ROS side: --ros-connect (rmw_zenohd's port by default), --ros-cfg."""
    from agent.zenoh.config import make_config

    return make_config("client", connect=args.ros_connect or [DEFAULT_ROUTER], cfg_file=args.ros_cfg)


def ros_command(args: argparse.Namespace, say: Callable[[str], None] = print) -> int:
    if args.live == (args.source is not None):
        print(
            "swarmpath ros: give a SOURCE to play, or --live for a running swarm (one of them)",
            file=sys.stderr,
        )
        return 2
    if not args.live and (args.connect or args.cfg or args.listen or args.cfg_set):
        print(
            "swarmpath ros: --connect/--cfg reach a running swarm (--live); the ROS side is --ros-connect",
            file=sys.stderr,
        )
        return 2
    try:
        import rosbags  # noqa: F401
    except ImportError:
        from deploy.ros.mcap import INSTALL_HINT

        print(f"swarmpath ros: {INSTALL_HINT}", file=sys.stderr)
        return 2
    if args.live:
        from deploy.ros.live import live_command

        return live_command(args, say)
    return _play_command(args, say)


def _play_command(args: argparse.Namespace, say: Callable[[str], None]) -> int:
    import zenoh

    try:
        topics, items = items_of(args.source, args.round_time)
    except (FileNotFoundError, ValueError) as exc:
        print(f"swarmpath ros: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    with zenoh.open(ros_config(args)) as session:
        gw = Gateway(session, domain=args.domain, humble=args.distro == "humble", node=args.node)
        for topic, msgtype in sorted(topics.items()):
            gw.publisher(topic, msgtype)
        say(f"ros: node {gw.node.name} on domain {args.domain}, {len(topics)} topics")
        if args.wait_subscribers and not gw.matched.wait(args.wait_subscribers):
            print(
                f"swarmpath ros: no subscriber within {args.wait_subscribers:g} s; playing anyway",
                file=sys.stderr,
            )
        try:
            count = gw.play(items, args.speed, stop)
            delivered = gw.delivered(DELIVERY_WAIT, stop)
        except KeyboardInterrupt:
            stop.set()
            raise
    if not delivered:
        print(
            f"swarmpath ros: put {count} messages, but no router confirmed taking them all (within "
            f"{DELIVERY_WAIT:g} s, or the router was gone): the last ones may be lost",
            file=sys.stderr,
        )
        return 1
    say(f"ros: put {count} messages")
    return 0


def add_ros_args(p: argparse.ArgumentParser) -> None:
    from agent.flags import integer, positive_seconds, real, seconds
    from agent.protocol.keys import add_swarm_arg
    from agent.zenoh.config import add_zenoh_args
    from deploy.launch import credentials

    p.add_argument(
        "source", type=Path, nargs="?", metavar="SOURCE", help="a recording (.mcap) or a run's --out folder"
    )
    p.add_argument(
        "--live",
        action="store_true",
        help="instead of a SOURCE: the swarm running behind --run DIR or --connect/--cfg, as it changes",
    )
    p.add_argument(
        "--ros-connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help=f"the Zenoh router of the ROS 2 nodes (default {DEFAULT_ROUTER}, rmw_zenohd's)",
    )
    p.add_argument(
        "--ros-cfg", metavar="FILE", default=None, help="a JSON5 Zenoh configuration for the ROS side"
    )
    p.add_argument(
        "--domain", type=integer(0, 232), default=0, help="the ROS domain id (ROS_DOMAIN_ID), default 0"
    )
    p.add_argument(
        "--distro",
        choices=["humble", "jazzy"],
        default="jazzy",
        help="jazzy (and later): keys and tokens carry the RIHS01 type hash; humble: TypeHashNotSupported",
    )
    p.add_argument("--node", default="swarmpath", help="the node name ROS 2 tools list (default swarmpath)")
    p.add_argument(
        "--speed",
        type=real(0.0, 1e6),
        default=1.0,
        metavar="X",
        help="play at X times the recording's pace (default 1); 0: every message at once",
    )
    p.add_argument(
        "--wait-subscribers",
        type=seconds,
        default=0.0,
        metavar="S",
        help="before playing, wait up to S seconds for a subscriber of any topic (e.g. RViz starting)",
    )
    p.add_argument(
        "--round-time",
        type=positive_seconds,
        default=0.1,
        metavar="S",
        help="a run folder: log time of one round (default 0.1 s)",
    )
    add_zenoh_args(p)  # --live: the swarm's connection
    add_swarm_arg(p)
    credentials.add_run_arg(p, credentials.OPERATOR)
