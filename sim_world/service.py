"""The world service: the only holder of ground truth, serving each robot its own-frame sensing.

    swarmpath world SCENARIO --connect tcp/127.0.0.1:7447

Queryables (docs/protocol.md has every payload):
    world/sense/<id>   that robot's SensorReading (msgpack); also pushed there whenever it changes
    world/mission      object, cost parameters, goal id
    world/start        whether the swarm was started; pushed there when it starts
    world/truth        the scenario and every change applied since: for observers, never for agents
    world/admin/<op>   start, door, add, remove (msgpack arguments, msgpack answer or an error reply)
After every change it publishes on world/events.
"""

from __future__ import annotations

import argparse
import asyncio
from typing import Any

import zenoh

from agent.core.types import SensorReading
from agent.hub import Hub
from agent.keys import Keys, robot_id
from agent.lifecycle import stop_event
from agent.messages import VERSION, MessageError, encode_mission, encode_reading, pack, unpack_map
from agent.zconfig import config_from_args
from sim_world.events import OPS, OpError, apply_op, op_record
from sim_world.scenario import Scenario, load_scenario, parse_scenario
from sim_world.world import World

__all__ = ["WorldService", "apply_op", "run_world", "serve", "world_from_truth"]


class AdminError(ValueError):
    """A world/admin request the service refuses (its message goes back in the error reply)."""


def world_from_truth(truth: dict[str, Any]) -> World:
    """Rebuild the service's world from a world/truth payload."""
    world = World(parse_scenario(truth["scenario"]))
    for op in truth["ops"]:
        apply_op(world, op)
    return world


class WorldService:
    def __init__(self, scenario: Scenario, hub: Hub, keys: Keys) -> None:
        self.scenario = scenario
        self.world = World(scenario)
        self.hub = hub
        self.keys = keys
        self.ops: list[dict[str, Any]] = []  # the op records applied, in order (sim_world/events.py)
        self.started = False
        self.sense_version: dict[int, int] = {}  # per robot: world version at which its reading last changed
        self._readings: dict[int, SensorReading] = {}
        self._payloads: dict[int, bytes] = {}
        self._mission = encode_mission(scenario.mission)
        self._refresh(push=False)

    def declare(self) -> None:
        h, k = self.hub, self.keys
        h.declare_queryable(k.sense_all, self._on_sense)
        h.declare_queryable(k.mission, lambda q: self._reply(q, k.mission, self._mission))
        h.declare_queryable(k.start, lambda q: self._reply(q, k.start, self._start_payload()))
        h.declare_queryable(k.truth, lambda q: self._reply(q, k.truth, pack(self.truth())))
        h.declare_queryable(k.admin_all, self._on_admin)

    # --- state ---------------------------------------------------------------------------------------

    def truth(self) -> dict[str, Any]:
        return {
            "v": VERSION,
            "scenario": self.scenario.to_json(),
            "ops": list(self.ops),
            "version": self.world.version,
            "sv": dict(self.sense_version),
            "started": self.started,
        }

    def _start_payload(self) -> bytes:
        return pack({"v": VERSION, "started": self.started})

    def _refresh(self, push: bool) -> None:
        readings = self.world.sense_all()
        version = self.world.version
        for rid in [r for r in self._readings if r not in readings]:  # removed robots hear it once
            del self._readings[rid], self._payloads[rid]
            self.sense_version.pop(rid, None)
            if push:
                self.hub.session.put(self.keys.sense(rid), encode_reading(None, version))
        for rid, reading in readings.items():
            if self._readings.get(rid) != reading:
                self._readings[rid] = reading
                self.sense_version[rid] = version
                self._payloads[rid] = encode_reading(reading, version)
                if push:
                    self.hub.session.put(self.keys.sense(rid), self._payloads[rid])

    def _changed(self, op: dict[str, Any]) -> None:
        self._refresh(push=True)
        self.hub.session.put(self.keys.events, pack({"v": VERSION, "version": self.world.version, "op": op}))

    # --- queries -------------------------------------------------------------------------------------

    @staticmethod
    def _reply(query: zenoh.Query, key: str, payload: bytes) -> None:
        try:
            query.reply(key, payload)
        finally:
            query.drop()  # type: ignore[no-untyped-call]  # zenoh's stubs leave it untyped

    def _on_sense(self, query: zenoh.Query) -> None:
        try:
            key = str(query.key_expr)
            try:
                rids = [robot_id(key)]
            except ValueError:  # a wildcard: every robot it matches
                ke = query.key_expr
                rids = [r for r in self._payloads if ke.intersects(zenoh.KeyExpr(self.keys.sense(r)))]
            for rid in rids:
                payload = self._payloads.get(rid)
                if payload is None:
                    query.reply(self.keys.sense(rid), encode_reading(None, self.world.version))
                else:
                    query.reply(self.keys.sense(rid), payload)
        finally:
            query.drop()  # type: ignore[no-untyped-call]  # zenoh's stubs leave it untyped

    def _on_admin(self, query: zenoh.Query) -> None:
        try:
            key = str(query.key_expr)
            op = key.rsplit("/", 1)[-1]
            try:
                args = unpack_map(query.payload.to_bytes(), "admin") if query.payload is not None else {}
                answer = self.admin(op, args)
            except (AdminError, OpError, MessageError) as exc:
                query.reply_err(pack({"v": VERSION, "error": str(exc)}))
            else:
                query.reply(key, pack({"v": VERSION, "ok": True, **answer}))
        finally:
            query.drop()  # type: ignore[no-untyped-call]  # zenoh's stubs leave it untyped

    def admin(self, op: str, args: dict[str, Any]) -> dict[str, Any]:
        if op == "start":
            if not self.started:
                self.started = True
                self.hub.session.put(self.keys.start, self._start_payload())
                self.hub.session.put(
                    self.keys.events,
                    pack({"v": VERSION, "version": self.world.version, "op": {"op": "start"}}),
                )
            return {}
        if op not in OPS:
            raise AdminError(f"unknown admin operation {op!r} (start, {', '.join(OPS)})")
        record = op_record(op, args)
        answer = apply_op(self.world, record)
        if op == "add":
            record["id"] = answer["id"]
        self.ops.append(record)
        self._changed(record)
        return answer


async def serve(scenario: Scenario, conf: zenoh.Config, keys: Keys, *, stdin_eof_exit: bool = False) -> int:
    loop = asyncio.get_running_loop()
    stop = stop_event(stdin_eof_exit=stdin_eof_exit)
    with zenoh.open(conf) as session:
        hub = Hub(session, loop)
        try:
            service = WorldService(scenario, hub, keys)
            service.declare()
            token = session.liveliness().declare_token(keys.world_alive)  # every queryable is up
            print(f"ready world {scenario.name!r}: {len(service.world.robot_ids())} robots", flush=True)
            await stop.wait()
            token.undeclare()  # type: ignore[no-untyped-call]  # zenoh's stubs leave it untyped
        finally:
            hub.close()
    return 0


def run_world(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)  # ScenarioError -> message, exit 2 (deploy.cli)
    mode = "router" if args.listen and not args.connect else "client"  # listening alone: be the router
    try:
        return asyncio.run(
            serve(
                scenario, config_from_args(args, mode), Keys(args.swarm), stdin_eof_exit=args.stdin_eof_exit
            )
        )
    except KeyboardInterrupt:
        return 130
