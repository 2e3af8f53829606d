"""Fault injection over Zenoh: scenario events fired by the monitor, and `swarmpath inject` by hand.

World changes (doors, robots removed or added) go through the world service's admin requests; link
faults (message loss, extra delay) and kills go to the agents' control keys, where the process that
hosts the robot handles them (agent/runtime.py `_on_control`, agent/agent_process.py for `kill`).

    swarmpath inject --connect tcp/127.0.0.1:7447 door upper close
    swarmpath inject --connect ... kill 3 17          # SIGKILL of each robot's process (packed: its task)
    swarmpath inject --connect ... add 0.5 0.4 1.57   # a new robot joins (the world service adds it)
    swarmpath inject --connect ... loss 0.2 [--ids 0-9] [--seed 1]
    swarmpath inject --connect ... delay 50 [--ids ...]
"""

from __future__ import annotations

import argparse
import sys
import time

import msgpack
import zenoh

from agent.keys import Keys, add_swarm_arg, robot_id
from agent.messages import VERSION, pack, unpack_map

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


def control_payload(**fields) -> bytes:
    return msgpack.packb(fields)


async def _admin(hub, keys: Keys, op: str, args: dict) -> dict:
    for _key, ok, data in await hub.get(keys.admin(op), pack({"v": VERSION, **args}), timeout=10.0):
        m = unpack_map(data, "admin")
        if not ok:
            raise RuntimeError(f"{op}: {m.get('error', 'error reply')}")
        return m
    raise TimeoutError(f"no answer on {keys.admin(op)} (is the world service running?)")


async def fire_event(hub, keys: Keys, event: dict, live: list[int]) -> list[int]:
    """Apply one scenario event to a running swarm; returns the ids of robots it added.

    remove_robots: the world forgets them, their agents see their reading vanish and stop (the
    launcher's process ends once all the robots it hosts are gone). add_robots: the world adds them;
    the caller must start agents for the returned ids. set_loss: every live agent drops that share of
    its outgoing state messages (seeded per robot).
    """
    action = event["action"]
    if action in ("close_door", "open_door"):
        await _admin(hub, keys, "door", {"name": event["door"], "closed": action == "close_door"})
    elif action == "remove_robots":
        kill = control_payload(kill=True)
        for rid in event["ids"]:  # a crash first (SIGKILL of a one-robot process), then the world forgets
            if rid in live:
                hub.session.put(keys.control(rid), kill)
        for rid in event["ids"]:
            try:
                await _admin(hub, keys, "remove", {"id": int(rid)})
            except RuntimeError:  # already gone: removing twice is not an error of the run
                pass
    elif action == "add_robots":
        added = []
        for x, y, h in event["robots"]:
            added.append(int((await _admin(hub, keys, "add", {"x": x, "y": y, "heading": h}))["id"]))
        return added
    elif action == "set_loss":
        payload = control_payload(loss=float(event["probability"]))
        for rid in live:
            hub.session.put(keys.control(rid), payload)
    else:
        raise ValueError(f"unknown event action {action!r}")
    return []


# --- swarmpath inject ----------------------------------------------------------------------------------


class InjectError(RuntimeError):
    pass


def _alive_ids(session: zenoh.Session, keys: Keys, timeout: float = 3.0) -> set[int]:
    ids = set()
    for reply in session.liveliness().get(keys.alive_all, timeout=timeout):
        if reply.ok is not None:
            try:
                ids.add(robot_id(str(reply.ok.key_expr)))
            except ValueError:
                pass
    return ids


def _admin_blocking(session: zenoh.Session, keys: Keys, op: str, args: dict) -> dict:
    replies = list(session.get(keys.admin(op), payload=pack({"v": VERSION, **args}), timeout=10.0))
    for reply in replies:
        if reply.ok is not None:
            return unpack_map(reply.ok.payload.to_bytes(), "admin")
        raise InjectError(str(unpack_map(reply.err.payload.to_bytes(), "admin").get("error")))
    raise InjectError(f"no answer on {keys.admin(op)} (is the world service running?)")


def inject(conf: zenoh.Config, keys: Keys, args: argparse.Namespace, out=sys.stdout) -> int:
    with zenoh.open(conf) as session:
        what = args.what
        if what == "door":
            _admin_blocking(session, keys, "door", {"name": args.name, "closed": args.state == "close"})
            print(f"door {args.name} {'closed' if args.state == 'close' else 'open'}", file=out)
            return EXIT_OK
        if what == "add":
            m = _admin_blocking(session, keys, "add", {"x": args.x, "y": args.y, "heading": args.heading})
            print(f"added robot {m['id']} (start an agent for it: swarmpath agent --id {m['id']})", file=out)
            return EXIT_OK
        alive = _alive_ids(session, keys)
        if what == "kill":
            missing = [i for i in args.ids if i not in alive]
            if missing:
                raise InjectError(f"no live agent for robot(s) {missing}")
            for rid in args.ids:
                session.put(keys.control(rid), control_payload(kill=True))
            deadline = time.monotonic() + args.wait
            left = set(args.ids)
            while left and time.monotonic() < deadline:
                time.sleep(0.1)
                left &= _alive_ids(session, keys, timeout=1.0)
            if left:
                raise InjectError(f"robot(s) {sorted(left)} still alive after {args.wait:g} s")
            print(f"killed {len(args.ids)} robot(s): {' '.join(map(str, args.ids))}", file=out)
            return EXIT_OK
        ids = sorted(alive) if args.ids is None else args.ids
        if not ids:
            raise InjectError("no live agents to apply it to")
        if what == "loss":
            payload = control_payload(
                loss=args.probability, **({"seed": args.seed} if args.seed is not None else {})
            )
            text = f"message loss {args.probability:g}"
        else:
            payload = control_payload(delay=args.ms / 1000.0)
            text = f"extra delay {args.ms:g} ms"
        for rid in ids:
            session.put(keys.control(rid), payload)
        time.sleep(0.2)  # a put from a session about to close may be dropped
        print(f"{text} on {len(ids)} robot(s)", file=out)
        return EXIT_OK


def _probability(text: str) -> float:
    p = float(text)
    if not 0.0 <= p <= 1.0:
        raise argparse.ArgumentTypeError(f"a probability is in [0, 1], got {text}")
    return p


def _ms(text: str) -> float:
    v = float(text)
    if not 0.0 <= v < 3_600_000:
        raise argparse.ArgumentTypeError(f"a delay is >= 0 ms, got {text}")
    return v


def add_inject_parser(sub: argparse._SubParsersAction) -> None:
    from agent.agent_process import parse_ids
    from agent.zconfig import add_zenoh_args

    p = sub.add_parser(
        "inject",
        help="fault injection into a running swarm: doors, kills, new robots, message loss and delay",
        description="Change a running swarm: close or open a door, kill robots (SIGKILL of the robot's "
        "process; the agent task alone when several robots share a process), add a robot to the "
        "world, or set per-agent message loss and extra delay. Exit status 0 on success, 1 when the "
        "swarm refused or did not answer, 2 on bad arguments.",
    )
    add_swarm_arg(p)
    add_zenoh_args(p)
    what = p.add_subparsers(dest="what", required=True, metavar="FAULT")
    d = what.add_parser("door", help="close or open a door: door NAME close|open")
    d.add_argument("name")
    d.add_argument("state", choices=["close", "open"])
    k = what.add_parser("kill", help="SIGKILL robots: kill ID...")
    k.add_argument("ids", type=int, nargs="+", metavar="ID")
    k.add_argument("--wait", type=float, default=5.0, metavar="S", help="wait for their tokens to vanish")
    a = what.add_parser("add", help="a new robot joins: add X Y HEADING ([m], [m], [rad])")
    a.add_argument("x", type=float)
    a.add_argument("y", type=float)
    a.add_argument("heading", type=float)
    lo = what.add_parser("loss", help="per-agent probability of dropping an outgoing message: loss P")
    lo.add_argument("probability", type=_probability, metavar="P")
    lo.add_argument("--seed", type=int, default=None, help="re-seed each agent's loss draws (seed, id)")
    lo.add_argument("--ids", type=parse_ids, default=None, metavar="LIST", help="only these robots")
    de = what.add_parser("delay", help="extra delay before each round's message: delay MS")
    de.add_argument("ms", type=_ms, metavar="MS")
    de.add_argument("--ids", type=parse_ids, default=None, metavar="LIST", help="only these robots")
    p.set_defaults(func=inject_command)


def inject_command(args: argparse.Namespace) -> int:
    from agent.zconfig import config_from_args

    try:
        keys = Keys(args.swarm)
    except ValueError as exc:
        print(f"inject: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if not getattr(args, "connect", None):
        print("inject: --connect ENDPOINT is required", file=sys.stderr)
        return EXIT_USAGE
    try:
        return inject(config_from_args(args, "client"), keys, args)
    except (InjectError, zenoh.ZError) as exc:
        print(f"inject: {exc}", file=sys.stderr)
        return EXIT_FAILED


class EventRunner:
    """The monitor's side of scenario events: fire each once the swarm settled after the previous one
    (and its "round", if given, is reached), and record when it fired and when the swarm settled again."""

    def __init__(self, events: list[dict], *, alive_wait: float = 60.0) -> None:
        self.pending = list(events)
        self.records: list[dict] = []
        self.current: dict | None = None
        self.floor = 0  # convergence counts only rounds after the last event fired
        self.alive_wait = alive_wait  # [s] for the agents of added robots to come up
        self._need_alive_until: float | None = None
        self.loss: float | None = None

    @property
    def done(self) -> bool:
        return self.current is None and not self.pending

    def settled_ok(self, view, now: float) -> bool:
        """Extra conditions for "settled" after an event: the added robots' agents are alive."""
        if self._need_alive_until is None:
            return True
        if len(view.live()) == len(view.world.robot_ids()) or now > self._need_alive_until:
            self._need_alive_until = None
            return True
        return False

    def close_current(self, view, converged: bool, out=None) -> None:
        if self.current is None:
            return
        from sim_world.result import follow_path

        scn = view.world.scenario
        live = set(view.live())
        hops = {i: r.node.next_hop for i, r in view.reports.items() if i in live}
        path = follow_path(hops, scn.start, scn.goal) if scn.start in live else []
        cost = view.reports[scn.start].node.cost if path else None
        fired = self.current["fired_round"]
        rec = {
            **self.current,
            "reconverged_round": max(view.last_change(), fired),
            "converged": converged,
            "path": path,
            "path_cost": cost,
        }
        self.records.append(rec)
        self.current = None
        if out is not None:
            snapshot(view, out, f"event-{len(self.records) - 1}", converged)

    def due(self, view) -> bool:
        """May the next event fire now (the swarm has settled)?"""
        if not self.pending:
            return False
        at = self.pending[0].get("round")
        return at is None or view.status()["round"] + 1 >= at

    async def fire_next(self, hub, keys: Keys, view, now: float, out=None) -> list[int]:
        if out is not None and not self.records:
            snapshot(view, out, "before", True)
        event = self.pending.pop(0)
        fired = view.status()["round"] + 1
        added = await fire_event(hub, keys, event, view.live())
        if event["action"] == "set_loss":
            self.loss = float(event["probability"])
        if added:
            self._need_alive_until = now + self.alive_wait
        self.current = {**event, "fired_round": fired}
        if added:
            self.current["added_ids"] = added
        self.floor = fired
        return added


def snapshot(view, out, name: str, converged: bool) -> None:
    """OUT/events/NAME.json: the whole result at this moment (before the first event, after each)."""
    import json

    d = out / "events"
    d.mkdir(parents=True, exist_ok=True)
    result = view.result(converged=converged, wall_s=0.0)
    (d / f"{name}.json").write_text(json.dumps(result, indent=1))
