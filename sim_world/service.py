"""The world service: the only holder of ground truth, serving each robot its own-frame sensing.

    swarmpath world SCENARIO --connect tcp/127.0.0.1:7447

Queryables (docs/protocol.md has every payload):
    world/sense/<id>   that robot's SensorReading (msgpack; with its range scan when the scenario has
                       one); also pushed there whenever it changes
    world/sense_bulk/<lo>-<hi>  the readings of robots lo..hi in one payload (or a few); once asked,
                       the changed readings of lo..hi are pushed there too, one sample per change
    world/sense_versions/<lo>-<hi>  the version of each reading of lo..hi (agents check against it)
    world/mission      object, cost parameters, goal id; pushed there when the object is measured anew
    world/start        whether the swarm was started; pushed there when it starts
    world/truth        the scenario and every change applied since: for observers, never for agents
    world/admin/<op>   start, door, add, remove, move, object_size, loss, fired, object (msgpack arguments,
                       msgpack answer or an error reply)
After every change it publishes on world/events.
It takes robot id's move requests on actuator/<id> as its `move` op, journaled (docs/transport.md).

With --state DIR the service keeps a journal of every change it accepted (DIR/world.journal: doors,
removals, additions, object sizes, the start, the link-loss setting, the scenario events a monitor
fired), one JSON line each, written and fsync'd before the change is answered or pushed; a service
started on the same DIR replays it and carries on from the same world and the same versions. Every start
of the service has a new epoch, which every reading carries, so agents tell a restarted world from a
stale or forged push (agent/zenoh/world_sensors.py).
"""

from __future__ import annotations

import argparse
import asyncio
import bisect
import json
import os
import secrets
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from agent.lifecycle import stop_event
from agent.protocol.keys import Keys, id_span, robot_id
from agent.protocol.messages import (
    VERSION,
    MessageError,
    encode_mission,
    encode_reading,
    encode_readings,
    pack,
    unpack_map,
)
from agent.zenoh.config import config_from_args, make_config
from agent.zenoh.hub import Hub, open_unless_stopped
from sim_world.admin_args import AdminError, fired_args, loss_setting
from sim_world.modes import open_private, private_dir
from sim_world.pushes import push_changed, put, versions_of
from sim_world.reading_payloads import Body
from sim_world.reading_payloads import bodies as reading_bodies
from sim_world.reading_payloads import payload as reading_payload
from sim_world.resolution import refused
from sim_world.scenario import Scenario, load_scenario, parse_scenario
from sim_world.transport.record import object_record
from sim_world.transport.served import Moves, carried_of
from sim_world.world import World
from sim_world.world_ops import OPS, OpError, apply_op, op_record

__all__ = ["Journal", "JournalError", "WorldService", "apply_op", "run_world", "serve", "world_from_truth"]

JOURNAL_VERSION = 1
BULK_CHUNK = 2048  # readings per reply to a bulk query: a 10,000-robot process gets a few replies


class JournalError(ValueError):
    """A journal that cannot be replayed: another scenario's, or damaged before its last line."""


class Journal:
    """The service's changes, one JSON line each: a header {"journal": 1, "scenario": name}, then the
    op records (sim_world/events.py), {"op": "start"}, {"op": "loss", "probability": p, ...} and
    {"op": "fired", "index": k, "round": r, "ops": n}.
    Each line is fsync'd before the change it records is answered: a change the world confirmed is on
    disk. A crash while writing can leave a last line cut short: replay ignores it and says so."""

    def __init__(self, path: Path, scenario: str) -> None:
        self.path = path
        self.records: list[dict[str, Any]] = []
        self.warning: str | None = None  # what replay had to ignore
        good = 0  # bytes of whole, valid lines
        if path.exists():
            data = path.read_bytes()
            lines = data.split(b"\n")
            for k, line in enumerate(lines):
                last = k == len(lines) - 1
                if not line and last:
                    break
                try:
                    record = json.loads(line)
                except ValueError:
                    record = None
                if not isinstance(record, dict):
                    if last:  # no newline after it: the write was cut short
                        self.warning = f"{path}: ignored a cut-short last line ({len(line)} bytes)"
                        break
                    raise JournalError(f"{path}: line {k + 1} is not a JSON object") from None
                if k == 0:
                    if record != {"journal": JOURNAL_VERSION, "scenario": scenario}:
                        raise JournalError(f"{path}: not a journal of scenario {scenario!r}: {record}")
                else:
                    self.records.append(record)
                good += len(line) + 1
        private_dir(path.parent)
        self._file = open_private(path, append=True)  # for the service's lifetime, closed by close()
        self._file.truncate(good)  # a cut-short line would spoil the next one appended after it
        if good == 0:
            self.append({"journal": JOURNAL_VERSION, "scenario": scenario})

    def append(self, record: dict[str, Any]) -> None:
        self._file.write(json.dumps(record, separators=(",", ":")).encode() + b"\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        self._file.close()


def world_from_truth(truth: dict[str, Any]) -> World:
    """Rebuild the service's world from a world/truth payload."""
    world = World(parse_scenario(truth["scenario"]), epoch=truth.get("epoch", 0))  # its scans' noise too
    for op in truth["ops"]:
        apply_op(world, op)
    return world


class WorldService:
    def __init__(self, scenario: Scenario, hub: Hub, keys: Keys, journal: Journal | None = None) -> None:
        self.scenario = scenario
        self.epoch = 1 + secrets.randbelow(2**63 - 1)  # this start's; a v1 reading counts as epoch 0
        self.world = World(scenario, epoch=self.epoch)  # a new start draws the scans' noise anew
        self.hub = hub
        self.keys = keys
        self.journal = journal
        self.ops: list[dict[str, Any]] = []  # the op records applied, in order (sim_world/events.py)
        self.started = False
        self.loss: dict[str, Any] | None = None  # the swarm's link-loss setting {"probability", "seed"?}
        # The scenario's events a monitor fired, in order: {"round": r, "ops": n}, the round it fired at
        # and how many changes the world had then. A monitor that starts again resumes the event list
        # after them, and finishes the last one's changes (deploy/observe/faults.py EventRunner).
        self.fired: list[dict[str, int]] = []
        self.object: dict[str, Any] | None = None  # the carried object's latest pose and state, if any
        self.moves = Moves()  # the robots' actuator requests (sim_world/transport/served.py)
        self.sense_version: dict[int, int] = {}  # per robot: world version at which its reading last changed
        self._bodies: dict[int, Body] = {}  # each robot's reading as its payload's body (reading_payloads.py)
        self._payloads: dict[int, bytes] = {}
        self._ids: list[int] = []  # the robots of the world, ascending: the keys of _payloads
        # The runs lo..hi a bulk query asked about: after a change, each gets its changed readings in
        # one push. A restarted service learns them again from the queries its agents make then.
        self._spans: set[tuple[int, int]] = set()
        # called after each change's readings are made, before any is pushed (sim_world/ros_topics.py)
        self.on_change: list[Callable[[], None]] = []
        self._refresh(push=False)
        for record in journal.records if journal is not None else ():
            self._replay(record)

    def _replay(self, record: dict[str, Any]) -> None:
        """One journal record, as it was applied (each change refreshes the readings, so every robot
        keeps the version at which its reading last changed)."""
        op = record.get("op")
        if op == "start":
            self.started = True
        elif op == "loss":
            self.loss = {k: v for k, v in record.items() if k != "op"}
        elif op == "fired":
            self.fired.append({"round": record["round"], "ops": record["ops"]})
        elif op == "object":
            self.object = record
            self.world.set_carried(carried_of(self.world, record))
            self._refresh(push=False)
        else:
            try:
                apply_op(self.world, record)
            except OpError as exc:
                raise JournalError(f"journal record {record}: {exc}") from None
            self.ops.append(record)
            self._refresh(push=False)

    def push_all(self) -> None:
        """Every robot's reading, and the start, once: agents of a previous start of the service
        follow this one (its epoch is new) without waiting for a change."""
        for rid, payload in self._payloads.items():
            put(self.hub, self.keys.sense(rid), payload)
        for rid in self._removed_ids():
            put(self.hub, self.keys.sense(rid), encode_reading(None, self.world.version, self.epoch))
        if self.started:
            put(self.hub, self.keys.start, self._start_payload())
        put(self.hub, self.keys.mission, self._mission)  # an object measured anew, to all

    def _removed_ids(self) -> list[int]:
        return sorted({op["id"] for op in self.ops if op["op"] == "remove"})

    def declare(self) -> None:
        h, k = self.hub, self.keys
        h.declare_queryable(k.sense_all, _finishing(self._on_sense))
        h.declare_queryable(k.sense_bulk_all, _finishing(self._on_sense_bulk))
        h.declare_queryable(k.sense_versions_all, _finishing(self._on_sense_versions))
        h.declare_queryable(k.mission, _finishing(lambda q: q.reply(k.mission, self._mission)))
        h.declare_queryable(k.start, _finishing(lambda q: q.reply(k.start, self._start_payload())))
        h.declare_queryable(k.truth, _finishing(lambda q: q.reply(k.truth, pack(self.truth()))))
        h.declare_queryable(k.admin_all, _finishing(self._on_admin))
        h.subscribe_samples(k.actuator_all, self._on_actuator)

    # --- state ---------------------------------------------------------------------------------------

    def truth(self) -> dict[str, Any]:
        return {
            "v": VERSION,
            "scenario": self.scenario.to_json(),
            "ops": list(self.ops),
            "version": self.world.version,
            "sv": dict(self.sense_version),
            "started": self.started,
            "epoch": self.epoch,
            "loss": self.loss,
            "fired": [dict(f) for f in self.fired],
            "object": self.object,
        }

    def _start_payload(self) -> bytes:
        return pack({"v": VERSION, "started": self.started})

    def _refresh(self, push: bool) -> None:
        self._mission = encode_mission(self.world.scenario.mission)  # its object follows object_size
        bodies = reading_bodies(self.world)  # a reading changed exactly when its body's bytes did
        version = self.world.version
        changed: dict[int, bytes] = {}  # what robots hear: their new reading, or that they left
        joined_or_left = False
        for rid in [r for r in self._bodies if r not in bodies]:  # removed robots hear it once
            del self._bodies[rid], self._payloads[rid]
            self.sense_version.pop(rid, None)
            changed[rid] = encode_reading(None, version, self.epoch)
            joined_or_left = True
        for rid, body in bodies.items():
            if self._bodies.get(rid) != body:
                joined_or_left = joined_or_left or rid not in self._bodies
                self._bodies[rid] = body
                self.sense_version[rid] = version
                changed[rid] = self._payloads[rid] = reading_payload(body, version, self.epoch)
        if joined_or_left:
            self._ids = sorted(self._payloads)
        if push:
            for hook in self.on_change:
                hook()
            self._push(changed)
        self.changed_now = changed  # the readings this refresh changed (pushed, with push), by robot

    def _push(self, changed: dict[int, bytes]) -> None:
        push_changed(self.hub, self.keys, self._spans, self.epoch, self.world.version, changed)

    def _bulk_answer(self, lo: int, hi: int) -> list[bytes]:
        """The readings of lo..hi, BULK_CHUNK a payload; together they cover lo..hi, and a robot of it
        without an entry is not in the world."""
        ids = self._ids
        i, j = bisect.bisect_left(ids, lo), bisect.bisect_right(ids, hi)
        out = []
        start = lo
        for k in range(i, max(j, i + 1), BULK_CHUNK):
            part = ids[k : min(k + BULK_CHUNK, j)]
            end = hi if k + BULK_CHUNK >= j else part[-1]
            flat: list[int | bytes] = []
            for rid in part:
                flat += (rid, self._payloads[rid])
            out.append(encode_readings(self.epoch, self.world.version, start, end, flat))
            start = end + 1
        return out

    def _changed(self, op: dict[str, Any]) -> None:
        self._refresh(push=True)
        self._announce(op)

    def _announce(self, op: dict[str, Any], sv: list[int] | None = None) -> None:
        """Tell observers on world/events (agents do not listen there); sv: [id, version, ...] of the
        robots whose readings changed without an op of the world's (the carried object's)."""
        news = {"v": VERSION, "version": self.world.version, "op": op}
        put(self.hub, self.keys.events, pack(news | ({"sv": sv} if sv else {})))

    # --- queries -------------------------------------------------------------------------------------

    def _on_sense(self, query: zenoh.Query) -> None:
        key = str(query.key_expr)
        try:
            rids = [robot_id(key)]
        except ValueError:  # a wildcard: every robot it matches
            ke = query.key_expr
            if key == self.keys.sense_all:
                rids = list(self._payloads)
            else:
                rids = [r for r in self._payloads if ke.intersects(zenoh.KeyExpr(self.keys.sense(r)))]
        for rid in rids:
            payload = self._payloads.get(rid)
            if payload is None:
                query.reply(self.keys.sense(rid), encode_reading(None, self.world.version, self.epoch))
            else:
                query.reply(self.keys.sense(rid), payload)

    def _on_sense_bulk(self, query: zenoh.Query) -> None:
        key = str(query.key_expr)
        try:
            lo, hi = id_span(key)
        except ValueError as exc:  # a wildcard, or no range: bulk readings are asked run by run
            query.reply_err(pack({"v": VERSION, "error": str(exc)}))
            return
        self._spans.add((lo, hi))
        for payload in self._bulk_answer(lo, hi):
            query.reply(key, payload)

    def _on_sense_versions(self, query: zenoh.Query) -> None:
        key = str(query.key_expr)
        try:
            lo, hi = id_span(key)
        except ValueError as exc:
            query.reply_err(pack({"v": VERSION, "error": str(exc)}))
            return
        query.reply(key, versions_of(self.epoch, self._ids, self.sense_version, lo, hi))

    def _on_admin(self, query: zenoh.Query) -> None:
        key = str(query.key_expr)
        op = key.rsplit("/", 1)[-1]
        try:
            args = unpack_map(query.payload.to_bytes(), "admin") if query.payload is not None else {}
            answer = self.admin(op, args)
        except (AdminError, OpError, MessageError) as exc:
            query.reply_err(pack({"v": VERSION, "error": str(exc)}))
        else:
            query.reply(key, pack({"v": VERSION, "ok": True, **answer}))

    def admin(self, op: str, args: dict[str, Any]) -> dict[str, Any]:
        if op == "start":
            if not self.started:
                self._journal({"op": "start"})
                self.started = True
                put(self.hub, self.keys.start, self._start_payload())
                self._announce({"op": "start"})
            return {}
        if op == "loss":
            self.loss = loss_setting(args)
            self._journal({"op": "loss", **self.loss})
            self._announce({"op": "loss"})
            return {}
        if op == "fired":
            index, rnd = fired_args(args, len(self.fired))
            self._journal({"op": "fired", "index": index, "round": rnd, "ops": len(self.ops)})
            self.fired.append({"round": rnd, "ops": len(self.ops)})
            self._announce({"op": "fired"})
            return {}
        if op == "object":  # the carried object's pose (docs/transport.md): kept, journaled, in the
            self.object = object_record(args)  # readings near it, and the whole record announced,
            self._journal(self.object)  # so that a view needs no truth
            self.world.set_carried(carried_of(self.world, self.object))
            self._refresh(push=True)
            changed = self.changed_now
            self._announce(
                self.object, [v for r in sorted(changed) for v in (r, self.sense_version.get(r, -1))]
            )
            return {}
        if op not in OPS:
            raise AdminError(f"unknown admin operation {op!r} (start, loss, fired, object, {', '.join(OPS)})")
        record = op_record(op, args)
        answer = apply_op(self.world, record)
        if op == "add":
            record["id"] = answer["id"]
        self._journal(record)
        self.ops.append(record)
        self._changed(record)
        if op == "object_size":  # the agents follow the mission (agent/zenoh/mission.py)
            put(self.hub, self.keys.mission, self._mission)
        return answer

    def _on_actuator(self, item: tuple[str, bytes]) -> None:
        """A robot's actuator request (sim_world/transport/served.py): its `move`, or counted refused."""
        args = self.moves.request(*item, self.world.version)
        try:
            if args is not None:
                self.admin("move", args)
                self.moves.made(args["id"], self.world.version)
        except OpError:  # gone, or the goal outside the arena
            self.moves.refused["world"] += 1

    def _journal(self, record: dict[str, Any]) -> None:
        if self.journal is not None:
            self.journal.append(record)


def _finishing(handler: Callable[[zenoh.Query], object]) -> Callable[[zenoh.Query], None]:
    """handler, then the query finished whatever happened: with the default consolidation, a query
    left open keeps its asker waiting until its timeout."""

    def answer(query: zenoh.Query) -> None:
        try:
            handler(query)
        finally:
            query.drop()  # type: ignore[no-untyped-call]  # zenoh's stubs leave it untyped

    return answer


async def serve(
    scenario: Scenario,
    conf: zenoh.Config,
    keys: Keys,
    *,
    stdin_eof_exit: bool = False,
    state: Path | None = None,
    ros_publish: str | None = None,
) -> int:
    loop = asyncio.get_running_loop()
    stop = stop_event(stdin_eof_exit=stdin_eof_exit)
    journal = Journal(state / JOURNAL_FILE, scenario.name) if state is not None else None
    if journal is not None and journal.warning:
        print(f"world: {journal.warning}", file=sys.stderr, flush=True)
    opened = await open_unless_stopped(conf, stop)  # a launcher starts it beside its router
    if opened is None:
        if journal is not None:
            journal.close()
        return 0
    with opened as session:
        hub = Hub(session, loop)
        try:
            service = WorldService(scenario, hub, keys, journal)
            service.declare()
            token = session.liveliness().declare_token(keys.world_alive)  # every queryable is up
            if service.ops or service.started:  # agents of the previous start may be waiting
                service.push_all()
            epoch = {"v": VERSION, "version": service.world.version, "op": {"op": "epoch"}}
            put(hub, keys.events, pack(epoch))
            ros = None if ros_publish is None else _ros_side(ros_publish, service)
            replayed = f", {len(journal.records)} changes replayed" if journal is not None else ""
            print(
                f"ready world {scenario.name!r}: {len(service.world.robot_ids())} robots{replayed}",
                flush=True,
            )
            await stop.wait()
            token.undeclare()  # type: ignore[no-untyped-call]  # zenoh's stubs leave it untyped
            if ros is not None:
                ros()
        finally:
            hub.close()
            if journal is not None:
                journal.close()
    return 0


def _ros_side(endpoint: str, service: WorldService) -> Callable[[], None]:
    """Publish the robots' sensing as ROS 2 topics on a router of its own at `endpoint` (the ROS side's
    rmw_zenohd, sim_world/ros_topics.py): now, on every change, and again at its rate; the function
    that ends it."""
    from sim_world.ros_topics import RosTopicsPublisher

    session = zenoh.open(make_config("router", listen=[endpoint]))
    publisher = RosTopicsPublisher(session)

    def publish() -> None:
        publisher.publish(service.world, service.sense_version)

    publish()
    service.on_change.append(publish)
    task = asyncio.get_running_loop().create_task(publisher.repeat(service.world, service.sense_version))

    def end() -> None:
        service.on_change.remove(publish)
        task.cancel()
        publisher.close()
        session.close()  # type: ignore[no-untyped-call]

    return end


JOURNAL_FILE = "world.journal"


def run_world(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)  # ScenarioError -> message, exit 2 (deploy.cli)
    if refused(World(scenario), getattr(args, "allow_unresolvable", False), "world"):
        return 2
    mode = "router" if args.listen and not args.connect else "client"  # listening alone: be the router
    try:
        return asyncio.run(
            serve(
                scenario,
                config_from_args(args, mode),
                Keys(args.swarm),
                stdin_eof_exit=args.stdin_eof_exit,
                state=getattr(args, "state", None),
                ros_publish=getattr(args, "ros_publish", None),
            )
        )
    except JournalError as exc:
        print(f"world: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
